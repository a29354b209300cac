"""Worker processes import no web framework (the problem format they record is web-free)."""
from __future__ import annotations

import os
import subprocess
import sys

from svc_helpers import ROOT

CHECK = ("import service.execution.worker, sys; "
         "print(any(m.split('.')[0] in ('fastapi','starlette','uvicorn') for m in sys.modules))")


def test_worker_imports_no_web_framework():
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", CHECK], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
