"""Where Numba keeps the compiled kernels: a folder named for the engine's own source.

Numba's cache (cache=True) checks only the file of the function it caches: a kernel that calls a
kernel of another file (run_steps calls forces, contact, fill_ghosts) keeps its compiled code when
only the callee's file changed, and runs the old callee silently (seen on this project: a checkout
that pulled a new force pass went on running the old one). So every kernel is cached under
`<base>/kernels-<digest>`, the digest a hash of every engine source file: a change to any of them
compiles afresh, and two versions never share a compiled kernel.

<base> is NUMBA_CACHE_DIR where it is set, else the engine's own __pycache__. configure() sets
NUMBA_CACHE_DIR to the folder (and numba.config, where Numba has loaded already), so child processes
inherit it; a NUMBA_CACHE_DIR that is itself a kernels-* folder (set so by a parent) counts as its
parent folder, so another engine tree in a child (a benchmark's baseline) gets its own digest, not
a nested folder. Older kernels-* folders beside the current one are removed, all but the newest few.
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import sys
from pathlib import Path

ENGINE = Path(__file__).resolve().parent
_DERIVED = re.compile(r"kernels-[0-9a-f]{16}")
KEEP = 3  # kernels-* folders kept beside the current one (other checkouts' versions, a rollback)


def source_digest(root: Path = ENGINE) -> str:
    """sha256 over the engine's .py files (relative path and bytes, in sorted order), 16 hex digits."""
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


def cache_base() -> Path:
    """NUMBA_CACHE_DIR (the folder above it where a parent process derived it), else __pycache__."""
    given = os.environ.get("NUMBA_CACHE_DIR")
    if not given:
        return ENGINE / "__pycache__"
    path = Path(given)
    return path.parent if _DERIVED.fullmatch(path.name) else path


def cache_dir() -> Path:
    """The folder this engine's kernels are cached in."""
    return cache_base() / f"kernels-{source_digest()}"


def _prune(folder: Path) -> None:
    """Remove kernels-* folders beside `folder` but the KEEP newest others (best effort: another
    process may be using or removing one)."""
    try:
        others = sorted((p for p in folder.parent.glob("kernels-*") if p != folder and p.is_dir()),
                        key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return
    for old in others[KEEP:]:
        shutil.rmtree(old, ignore_errors=True)


def configure() -> Path:
    """Point Numba's cache at cache_dir() before any kernel is defined; returns the folder."""
    folder = cache_dir()
    os.environ["NUMBA_CACHE_DIR"] = str(folder)  # read by Numba when it loads, here and in children
    if "numba" in sys.modules:  # loaded already: its config was read from the environment before
        import numba

        numba.config.CACHE_DIR = str(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:  # not writable: Numba falls back to its own locations (and compiles if it must)
        return folder
    _prune(folder)
    return folder
