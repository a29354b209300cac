"""The house's rules on imports (docs/architecture.md), read from the source with ast: every import,
at module level or inside a function, of engine/, service/ and pdimpact/. No cycle anywhere; each
service folder imports only the folders below it; only service.execution runs a simulation."""
from __future__ import annotations

import ast
from pathlib import Path

from svc_helpers import ROOT

TOPS = ("engine", "service", "pdimpact")
BASE = ("service.config", "service.problems", "service.faults", "service.lifeline")
# each folder of service/ and the folders it may import (besides itself and BASE)
MAY_IMPORT = {
    "service.jobs": (),
    "service.results": ("service.jobs",),
    "service.intake": ("service.jobs", "service.results"),
    "service.execution": ("service.jobs", "service.results"),
    "service.http": ("service.jobs", "service.results", "service.intake", "service.execution"),
}
SIMULATES = ("service.execution.run", "service.execution.warm")  # the only callers of engine.simulate


def _modules() -> dict[str, Path]:
    out = {}
    for top in TOPS:
        for p in (ROOT / top).rglob("*.py"):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str) -> list[tuple[str, str]]:
    """(imported module of ours, the name as written) for every import in module."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            target = _resolve(name)
            if target is not None and target != module:
                out.append((target, name))
    return out


GRAPH = {m: {t for t, _ in _imports(m)} for m in MODULES}


def _folder(module: str) -> str:
    return ".".join(module.split(".")[:2])


def test_no_import_cycle():
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in GRAPH:
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_each_folder_imports_only_the_folders_below_it():
    wrong = []
    for m, targets in GRAPH.items():
        if m.startswith("engine"):
            wrong += [(m, t) for t in targets if not t.startswith("engine")]  # the engine imports nothing of ours
        elif m.startswith("service"):
            allowed = (_folder(m), "service", *BASE, *MAY_IMPORT.get(_folder(m), ()))
            if _folder(m) in BASE:
                allowed = BASE
            wrong += [(m, t) for t in targets
                      if t.split(".")[0] == "pdimpact" or (t.startswith("service") and _folder(t) not in allowed)]
    assert not wrong, wrong


def test_only_the_execution_folder_runs_a_simulation():
    callers = sorted({m for m in MODULES if m.startswith("service") for t, name in _imports(m)
                      if name in ("engine.simulate", "engine.solver.timeloop.simulate", "engine.solver.timeloop")})
    assert callers and set(callers) <= set(SIMULATES), callers
