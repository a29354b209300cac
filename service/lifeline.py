"""Helper processes die with the service: worker processes, the warm-up, the render pool (and so
the multiprocessing resource tracker, which ends once every process holding its pipe is gone).

A SIGKILLed service runs no clean-up, so each helper watches its parent itself:

- Linux's parent-death signal (prctl PR_SET_PDEATHSIG), where the process was started from a
  thread that lives as long as the service (the pool's supervisor: workers, the warm-up). The
  kernel sends it when that *thread* ends, so it is not used for the render pool, whose
  processes are started from request threads that come and go.
- A watch thread in every helper that compares getppid() with the service's pid every
  WATCH_S: a changed parent (re-parented to init or a subreaper) means the service is gone.
"""
from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading

WATCH_S = 0.5
_PR_SET_PDEATHSIG = 1


def _pdeathsig(sig: int) -> bool:
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def tie_to_parent(parent_pid: int, sig: int = signal.SIGTERM, kernel: bool = True) -> None:
    """End this process with sig once parent_pid is no longer its parent (kernel=True also asks
    Linux to send sig at the parent's death; only for processes started from a long-lived thread)."""
    if kernel:
        _pdeathsig(sig)
    if os.getppid() != parent_pid:  # the parent died before we got here
        os.kill(os.getpid(), sig)
        return

    def watch() -> None:
        ev = threading.Event()
        while not ev.wait(WATCH_S):
            if os.getppid() != parent_pid:
                os.kill(os.getpid(), sig)
                ev.wait(10 * WATCH_S)  # a handler that only sets a flag: then leave for good
                os._exit(1)

    threading.Thread(target=watch, name="pdimpact-lifeline", daemon=True).start()


def tie_from_env(sig: int = signal.SIGTERM) -> None:
    """For a subprocess started with PDIMPACT_PARENT_PID in its environment (the warm-up)."""
    pid = os.environ.get("PDIMPACT_PARENT_PID", "")
    if pid.isdigit():
        tie_to_parent(int(pid), sig)
