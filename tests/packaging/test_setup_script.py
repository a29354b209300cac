"""scripts/setup.sh decides what to install from its stamp, never installs twice for nothing, keeps the
extras a test set-up added, and lets two set-ups started at once take turns.

The real script runs in a copy of the project's files whose `.venv/bin/python` is a stand-in that
records each `pip install` it is asked for (and how many run at once) instead of installing."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

if shutil.which("bash") is None or shutil.which("flock") is None:  # pragma: no cover - Linux has both
    pytest.skip("needs bash and flock (util-linux)", allow_module_level=True)

# the stand-in python: `-c CODE` (the script's version check) passes; `-m pip ...` is logged, and a
# pip that starts while another is still running logs OVERLAP
FAKE_PYTHON = """#!/usr/bin/env bash
if [ "$1" = "-c" ]; then exit 0; fi
if [ -e "$FAKE_BUSY" ]; then echo OVERLAP >>"$FAKE_LOG"; fi
touch "$FAKE_BUSY"
echo "$*" >>"$FAKE_LOG"
sleep "${FAKE_SLEEP:-0}"
rm -f "$FAKE_BUSY"
"""


@pytest.fixture
def project(tmp_path):
    for name in ("pyproject.toml", "constraints.txt"):
        shutil.copy(ROOT / name, tmp_path / name)
    (tmp_path / "scripts").mkdir()
    shutil.copy(ROOT / "scripts" / "setup.sh", tmp_path / "scripts" / "setup.sh")
    bin_ = tmp_path / ".venv" / "bin"
    bin_.mkdir(parents=True)
    (bin_ / "python").write_text(FAKE_PYTHON)
    (bin_ / "python").chmod(0o755)
    return tmp_path


def setup(project: Path, *args: str, sleep: float = 0.0, wait: bool = True):
    env = {**os.environ, "FAKE_LOG": str(project / "pip.log"), "FAKE_BUSY": str(project / "busy"),
           "FAKE_SLEEP": str(sleep), "PYTHON": sys.executable}
    cmd = ["bash", str(project / "scripts" / "setup.sh"), *args]
    if not wait:
        return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=60)


def installs(project: Path) -> list[str]:
    log = project / "pip.log"
    return log.read_text().splitlines() if log.exists() else []


def test_serve_installs_the_base_once_and_test_adds_its_extras(project):
    assert setup(project, "serve", "--check").stdout.strip() == "would install: ."
    first = setup(project, "serve")
    assert first.returncode == 0, first.stderr
    assert "installing ." in first.stderr  # it says what it is doing
    assert len(installs(project)) == 1 and installs(project)[0].endswith("-e .")
    assert "-c constraints.txt" in installs(project)[0]

    again = setup(project, "serve")
    assert again.returncode == 0 and "up to date" in again.stderr
    assert setup(project, "serve", "--check").returncode == 0
    assert len(installs(project)) == 1  # nothing changed: no pip at all

    assert setup(project, "test", "--check").stdout.strip() == "would install: .[browser,dask,test]"
    assert setup(project, "test").returncode == 0
    assert installs(project)[-1].endswith("-e .[browser,dask,test]")
    # a serve after the test set-up keeps the extras and installs nothing
    n = len(installs(project))
    assert setup(project, "serve").returncode == 0 and len(installs(project)) == n
    assert setup(project, "serve", "--check").stdout.strip() == "up to date: .[browser,dask,test]"


def test_a_changed_constraints_file_reinstalls_what_was_there(project):
    assert setup(project, "test").returncode == 0
    with open(project / "constraints.txt", "a") as f:
        f.write("numpy==1.26.4\n")
    check = setup(project, "serve", "--check")
    assert check.returncode == 1 and check.stdout.strip() == "would install: .[browser,dask,test]"
    assert setup(project, "serve").returncode == 0
    assert installs(project)[-1].endswith("-e .[browser,dask,test]") and len(installs(project)) == 2


def test_a_failed_install_is_retried(project):
    (project / ".venv" / "bin" / "python").write_text('#!/usr/bin/env bash\n[ "$1" = "-c" ] && exit 0\nexit 1\n')
    assert setup(project, "serve").returncode != 0
    assert not (project / ".venv" / ".pdimpact-setup").exists()
    assert setup(project, "serve", "--check").returncode == 1


def test_two_setups_at_once_take_turns(project):
    a = setup(project, "serve", sleep=1.5, wait=False)
    b = setup(project, "test", sleep=1.5, wait=False)
    out = [p.communicate(timeout=60)[0] for p in (a, b)]
    assert a.returncode == 0 and b.returncode == 0, out
    log = installs(project)
    assert "OVERLAP" not in log, log
    assert "waiting" in "".join(out)  # the second says why it waits
    assert setup(project, "test", "--check").returncode == 0  # both wishes are installed
    assert len(log) <= 2


def test_bad_arguments_exit_2(project):
    done = setup(project, "servee")
    assert done.returncode == 2 and "unknown argument 'servee'" in done.stderr


def test_serve_sets_up_without_the_test_extras_and_ci_runs_the_readme_test_command():
    serve = (ROOT / "scripts" / "serve.sh").read_text()
    test = (ROOT / "scripts" / "test.sh").read_text()
    assert "bash scripts/setup.sh serve" in serve and "setup.sh test" not in serve
    assert "bash scripts/setup.sh test" in test
    readme = (ROOT / "README.md").read_text()
    quick = readme[readme.index("## Quick start"):]
    blocks = [b.strip() for b in quick.split("```bash\n")[1:3]]
    commands = [b.split("```")[0].strip() for b in blocks]
    assert commands == ["bash scripts/serve.sh", "bash scripts/test.sh"], commands  # two blocks, one each
    ci = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert commands[1] in ci


def test_the_quick_start_says_how_long_the_first_answer_takes_and_who_the_second_command_is_for():
    """One line on the first answer's time, the second command marked for developers; the measured
    timings live in docs/service.md, not in the quick start."""
    readme = (ROOT / "README.md").read_text()
    quick = readme[readme.index("## Quick start"):readme.index("## Submitting a job")]
    first = [line for line in quick.splitlines() if line.startswith("First answer:")]
    assert len(first) == 1 and "min" in first[0], first
    assert "The second command is for developers" in quick
    assert "82 s" not in quick and "First start" in quick
    assert "## First start" in (ROOT / "docs" / "service.md").read_text()
