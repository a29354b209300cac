"""Settings: defaults that work on a fresh machine, env vars, flags over env vars, bad values."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from service.config import MAX_DEFAULT_WORKERS, Settings, usable_cores
from service.http.server import serve


def test_defaults_are_loopback_port_8000_and_a_local_data_folder():
    s = Settings.from_env({})
    assert (s.host, s.port) == ("127.0.0.1", 8000)
    assert s.data == (Path.cwd() / "data").resolve() and s.db_path.name == "jobs.sqlite"


def test_default_workers_take_one_usable_core_each_with_one_thread():
    cores = usable_cores()
    s = Settings.from_env({})
    assert s.workers == min(cores, MAX_DEFAULT_WORKERS)
    assert s.threads == max(1, cores // s.workers)  # one thread each up to MAX_DEFAULT_WORKERS cores
    assert s.workers * s.threads <= cores
    assert s.worker_nice == 0  # a niced worker starves beside other work (docs/service.md)
    one = Settings.from_env({"PDIMPACT_WORKERS": "1"})  # one worker: every core's thread, as before
    assert one.threads == cores


def test_env_vars_and_flags_over_them(tmp_path):
    env = {"PDIMPACT_DATA": str(tmp_path / "d"), "PDIMPACT_WORKERS": "2", "PDIMPACT_THREADS": "3",
           "PDIMPACT_MAX_POINTS": "1000", "PDIMPACT_WARM": "false", "PDIMPACT_PORT": "9001"}
    s = Settings.from_env(env)
    assert (s.data, s.workers, s.threads, s.max_points, s.warm, s.port) == (tmp_path / "d", 2, 3, 1000, False, 9001)
    s = Settings.from_env(env, workers=1, port=None, data=str(tmp_path / "e"))
    assert (s.workers, s.port, s.data) == (1, 9001, tmp_path / "e")


@pytest.mark.parametrize("env, words", [({"PDIMPACT_PORT": "http"}, "PDIMPACT_PORT"),
                                        ({"PDIMPACT_WARM": "maybe"}, "PDIMPACT_WARM"),
                                        ({"PDIMPACT_WORKERS": "-1"}, "workers"),
                                        ({"PDIMPACT_LEASE_S": "0.5"}, "lease_s")])
def test_bad_values_name_the_setting(env, words):
    with pytest.raises(ValueError, match=words):
        Settings.from_env(env)


def test_serve_refuses_a_bad_setting_with_exit_code_2(monkeypatch, capsys):
    monkeypatch.setenv("PDIMPACT_PORT", "not-a-port")
    assert serve() == 2
    assert "PDIMPACT_PORT" in capsys.readouterr().err


def test_admission_access_variables(tmp_path):
    s = Settings.from_env({})
    assert (s.max_queued, s.max_queued_per_client, s.token, s.allowed_hosts) == (100, 20, None, ())
    assert s.hosts == {"localhost", "127.0.0.1", "::1"}
    env = {"PDIMPACT_MAX_QUEUED": "7", "PDIMPACT_MAX_QUEUED_PER_CLIENT": "3", "PDIMPACT_TOKEN": " tok-12345678\n",
           "PDIMPACT_ALLOWED_HOSTS": "Lab.Example, 10.0.0.5,,", "PDIMPACT_HOST": "0.0.0.0"}
    s = Settings.from_env(env)
    assert (s.max_queued, s.max_queued_per_client, s.token) == (7, 3, "tok-12345678")
    assert s.hosts == {"lab.example", "10.0.0.5"}  # a list replaces the defaults
    assert "tok-12345678" not in repr(s) and s.to_dict()["token"] == "set"
    assert Settings.from_env({"PDIMPACT_HOST": "lab.example"}).hosts == {"localhost", "127.0.0.1", "::1", "lab.example"}
    assert Settings.from_env({"PDIMPACT_HOST": "::1", "PDIMPACT_ALLOWED_HOSTS": "*"}).hosts == {"*"}
    assert (s.worker_nice, Settings.from_env({"PDIMPACT_WORKER_NICE": "10"}).worker_nice) == (0, 10)


@pytest.mark.parametrize("env, words", [({"PDIMPACT_MAX_QUEUED": "0"}, "max_queued"),
                                        ({"PDIMPACT_MAX_QUEUED_PER_CLIENT": "many"}, "PDIMPACT_MAX_QUEUED_PER_CLIENT"),
                                        ({"PDIMPACT_TOKEN": "short"}, "token"),
                                        ({"PDIMPACT_TOKEN": "has a space in it"}, "token"),
                                        ({"PDIMPACT_WORKER_NICE": "20"}, "worker_nice"),
                                        ({"PDIMPACT_WORKER_NICE": "-1"}, "worker_nice")])
def test_bad_admission_and_access_values(env, words):
    with pytest.raises(ValueError, match=words):
        Settings.from_env(env)


def test_serve_flags_default_to_the_environment():
    from pdimpact.cli import build_parser

    args = build_parser().parse_args(["serve"])
    assert (args.host, args.port) == (None, None)  # so PDIMPACT_HOST/PORT apply; flags win when given
    args = build_parser().parse_args(["serve", "--host", "0.0.0.0", "--port", "9"])
    assert (args.host, args.port) == ("0.0.0.0", 9)


def test_executor_variable_and_flag():
    from pdimpact.cli import build_parser

    assert Settings.from_env({}).executor == "local" and Settings.from_env({}).dask_address is None
    s = Settings.from_env({"PDIMPACT_EXECUTOR": "dask://scheduler:8786"})
    assert (s.executor, s.dask_address) == ("dask://scheduler:8786", "tcp://scheduler:8786")
    assert Settings.from_env({"PDIMPACT_EXECUTOR": "dask://[::1]:8786"}).dask_address == "tcp://[::1]:8786"
    # the flag wins over the variable
    s = Settings.from_env({"PDIMPACT_EXECUTOR": "dask://a:1"}, executor="local")
    assert s.executor == "local"
    assert build_parser().parse_args(["serve"]).executor is None
    assert build_parser().parse_args(["serve", "--executor", "dask://h:9"]).executor == "dask://h:9"


@pytest.mark.parametrize("value", ["dask", "tcp://127.0.0.1:8786", "dask://127.0.0.1", "dask://:8786",
                                   "dask://h:0", "dask://h:70000", "dask://h:port", "dask://h:8786/path", "Local"])
def test_bad_executor_names_the_variable_and_the_forms(value):
    with pytest.raises(ValueError) as e:
        Settings.from_env({"PDIMPACT_EXECUTOR": value})
    msg = str(e.value)
    assert "PDIMPACT_EXECUTOR" in msg and "'local'" in msg and "dask://HOST:PORT" in msg and repr(value) in msg


@pytest.mark.parametrize("how", ["flag", "variable"])
def test_serve_refuses_a_bad_executor_in_one_line_with_exit_code_2(tmp_path, how):
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(root)}
    cmd = [sys.executable, "-m", "pdimpact.cli", "serve", "--data", str(tmp_path / "d"), "--port", "0"]
    if how == "flag":
        cmd += ["--executor", "tcp://127.0.0.1:8786"]
    else:
        env["PDIMPACT_EXECUTOR"] = "tcp://127.0.0.1:8786"
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "PDIMPACT_EXECUTOR (--executor) 'tcp://127.0.0.1:8786'" in lines[0], out.stderr
    assert "dask://HOST:PORT" in lines[0] and not (tmp_path / "d").exists()  # refused before anything started


def test_a_dask_executor_without_distributed_installed_is_refused_by_name():
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    # -S: no site-packages, so no distributed; service.config needs only the standard library
    code = (f"import sys; sys.path.insert(0, {str(root)!r}); from service.config import Settings\n"
            "try:\n    Settings.from_env({'PDIMPACT_EXECUTOR': 'dask://127.0.0.1:8786'})\n"
            "except ValueError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-S", "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ("PDIMPACT_EXECUTOR (--executor) 'dask://127.0.0.1:8786' needs Dask distributed: "
                                  "pip install 'pdimpact[dask]'")


def test_serve_on_a_port_in_use_says_so_in_one_line_and_exits_2(tmp_path):
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        root = Path(__file__).resolve().parents[2]
        p = subprocess.run([sys.executable, "-m", "pdimpact.cli", "serve", "--port", str(port), "--data",
                            str(tmp_path / "d")], cwd=root, capture_output=True, text=True, timeout=120,
                           env={**os.environ, "PYTHONPATH": str(root)})
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, p.stderr
    assert len(lines) == 1 and f"port {port}" in lines[0] and "in use" in lines[0], lines
    assert "--port" in lines[0] and "PDIMPACT_PORT" in lines[0]
    assert not (tmp_path / "d" / "jobs.sqlite").exists()  # refused before anything started
