"""Fixtures for the service tests: a TestClient with a real worker, one without, live servers."""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from svc_helpers import WRITE_HEADERS, LiveServer, make_settings, wait_workers

from service.http.app import create_app


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    """TestClient over the app with one real worker process."""
    data = tmp_path_factory.mktemp("api") / "data"
    app = create_app(make_settings(data, workers=1))
    with TestClient(app, raise_server_exceptions=False, headers=WRITE_HEADERS) as client:
        wait_workers(client)
        yield client


@pytest.fixture(scope="module")
def bare(tmp_path_factory):
    """TestClient over the app without workers: validation and routing only (jobs stay queued)."""
    data = tmp_path_factory.mktemp("bare") / "data"
    with TestClient(create_app(make_settings(data, workers=0), start_executor=False),
                    raise_server_exceptions=False, headers=WRITE_HEADERS) as client:
        yield client


@pytest.fixture
def live(tmp_path):
    """Factory of live servers, all stopped at the end of the test (SIGKILL if SIGTERM hangs)."""
    servers = []

    def make(workers: int = 1, data: Path | None = None, **kw) -> LiveServer:
        s = LiveServer(data or tmp_path / "data", workers, tmp_path / f"server-{len(servers)}.log", **kw)
        servers.append(s)
        return s.start()

    yield make
    for s in servers:
        s.shutdown()


@pytest.fixture
def small_disk(tmp_path):
    """A 16 MiB tmpfs mounted as the data folder (needs root and mount rights: skipped otherwise)."""
    data = tmp_path / "data"
    data.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(data)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode(errors='replace').strip()}")
    yield data
    subprocess.run(["umount", "-l", str(data)], capture_output=True)
