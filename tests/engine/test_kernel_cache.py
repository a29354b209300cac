"""The compiled kernels are cached per engine source: a change to a callee's file recompiles its
callers (Numba's own cache checks only the caller's file and would run the old callee)."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import engine
from engine import kernel_cache

ROOT = Path(engine.__file__).resolve().parent

CALLER = '''from numba import njit
from ._probe_callee import value

@njit(cache=True)
def outer():
    return value() + 0.5
'''
CALLEE = '''from numba import njit

@njit(cache=True)
def value():
    return {v}
'''


def _copy_engine(tmp_path: Path) -> Path:
    dst = tmp_path / "tree" / "engine"
    shutil.copytree(ROOT, dst, ignore=shutil.ignore_patterns("__pycache__"))
    return dst


def _outer(tree: Path, env: dict) -> tuple[float, str]:
    code = ("import engine, numba; from engine._probe_caller import outer; "
            "print(outer(), '|', numba.config.CACHE_DIR)")
    out = subprocess.run([sys.executable, "-c", code], cwd=tree.parent, env={**env, "PYTHONPATH": str(tree.parent)},
                         capture_output=True, text=True, timeout=300, check=True)
    value, folder = out.stdout.split("|")
    return float(value), folder.strip()


def test_a_changed_callee_file_recompiles_its_caller(tmp_path):
    tree = _copy_engine(tmp_path)
    (tree / "_probe_caller.py").write_text(CALLER)
    (tree / "_probe_callee.py").write_text(CALLEE.format(v=1.0))
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    first, folder1 = _outer(tree, env)
    again, folder1b = _outer(tree, env)  # from the cache: the same folder, the same answer
    (tree / "_probe_callee.py").write_text(CALLEE.format(v=2.0))  # only the callee's file changes
    second, folder2 = _outer(tree, env)
    assert (first, again) == (1.5, 1.5) and folder1 == folder1b
    assert second == 2.5  # Numba's in-tree cache alone answers 1.5 here: the stale caller
    assert folder2 != folder1 and Path(folder2).parent == tree / "__pycache__"


def test_the_digest_follows_every_source_file(tmp_path):
    tree = _copy_engine(tmp_path)
    before = kernel_cache.source_digest(tree)
    assert kernel_cache.source_digest(tree) == before  # deterministic
    target = tree / "solver" / "forces.py"
    target.write_text(target.read_text() + "\n# a comment is a change of the source too\n")
    assert kernel_cache.source_digest(tree) != before


def test_a_folder_set_by_a_parent_counts_as_its_base(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "kernels-0123456789abcdef"))
    assert kernel_cache.cache_base() == tmp_path  # a child with another tree: a sibling, not nested
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "mine"))
    assert kernel_cache.cache_base() == tmp_path / "mine"  # one a user gives is the base
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    assert kernel_cache.cache_base() == ROOT / "__pycache__"


def test_old_folders_are_pruned_to_the_newest_few(tmp_path):
    old = []
    for k in range(kernel_cache.KEEP + 3):
        d = tmp_path / f"kernels-{k:016x}"
        d.mkdir()
        os.utime(d, (1_000_000 + k, 1_000_000 + k))
        old.append(d)
    current = tmp_path / "kernels-ffffffffffffffff"
    current.mkdir()
    kernel_cache._prune(current)
    kept = sorted(p.name for p in tmp_path.iterdir())
    assert current.name in kept
    assert kept == sorted([current.name] + [d.name for d in old[-kernel_cache.KEEP:]])
