"""The engine's layering (docs/architecture.md, engine/): which of its modules may import which,
read from the source with ast (nothing is imported here). No cycle; the description layer (scene,
columns, presets, results, uncertainty) reaches no Numba, so the web process can validate scenes
and read results without compiling kernels; nothing in engine/ imports the service, the CLI or a
web framework."""
from __future__ import annotations

import ast
from pathlib import Path

ENGINE = Path(__file__).resolve().parents[2] / "engine"


def module_name(path: Path) -> str:
    parts = path.relative_to(ENGINE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path, top_level_only: bool = False) -> set[str]:
    """Modules a file imports (absolute names), every import or only those run when it is imported
    (module level, outside `if TYPE_CHECKING:`)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(path.read_text())
    nodes: list[ast.AST] = []
    if top_level_only:
        nodes = [n for n in tree.body if not (isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test))]
        nodes = [m for n in nodes for m in ast.walk(n) if not isinstance(n, (ast.FunctionDef, ast.ClassDef))]
    else:
        nodes = list(ast.walk(tree))
    out = set()
    for n in nodes:
        if isinstance(n, ast.Import):
            out |= {a.name for a in n.names}
        elif isinstance(n, ast.ImportFrom):
            if n.level:
                base = package.split(".")
                base = base[:len(base) - (n.level - 1)]
                mod = ".".join(base + ([n.module] if n.module else []))
            else:
                mod = n.module or ""
            out.add(mod)
            out |= {f"{mod}.{a.name}" for a in n.names}  # `from . import x` imports the module x
    return out


def graph(top_level_only: bool = False) -> dict[str, set[str]]:
    files = {module_name(p): p for p in ENGINE.rglob("*.py")}
    return {m: {i for i in imports(p, top_level_only) if i in files and i != m} for m, p in files.items()}


def cycle(g: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for d in sorted(g[m]):
            if state.get(d) == 1:
                return stack[stack.index(d):] + [d]
            if d not in state and (found := visit(d)):
                return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(g):
        if m not in state and (found := visit(m)):
            return found
    return None


def reach(g: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = set(), [start]
    while todo:
        m = todo.pop()
        if m not in seen:
            seen.add(m)
            todo += g[m]
    return seen


def test_the_engine_has_no_import_cycle():
    g = graph()  # every import, those inside functions too
    assert len(g) > 25
    assert cycle(g) is None, cycle(g)


def test_the_description_layer_reaches_no_numba():
    g = graph(top_level_only=True)
    numba_users = {m for m, p in ((m, ENGINE.parent / (m.replace(".", "/") + ".py")) for m in g) if p.exists()
                   and any(i.split(".")[0] == "numba" for i in imports(p, top_level_only=True))}
    assert "engine.solver.forces" in numba_users and "engine.model" in numba_users  # the check sees them
    for light in ("engine", "engine.scene", "engine.columns", "engine.presets", "engine.result", "engine.uncertainty",
                  "engine.ensemble", "engine.io.hdf5", "engine.io.xdmf", "engine.solver.stop_rule"):
        assert not reach(g, light) & numba_users, (light, reach(g, light) & numba_users)


def test_the_layers_import_only_below_themselves():
    g = graph()
    lowest = {"engine.version", "engine.errors", "engine.columns"}
    for m, deps in g.items():
        if m in lowest or m.startswith("engine.physics"):  # physics: formulas of numbers, no scene or lattice
            assert deps <= {d for d in g if d.startswith("engine.physics")} | lowest, (m, deps)
        if m.startswith("engine.discretization"):  # the lattice from numbers: no scene, no solver
            assert all(d.startswith(("engine.discretization", "engine.physics")) for d in deps), (m, deps)
        if m == "engine.scene":  # the description: nothing of the numerics
            assert deps <= lowest, deps
        if m in ("engine.solver.state", "engine.solver.forces", "engine.solver.integrate", "engine.solver.contact",
                 "engine.solver.ledger"):  # kernels and the ledger take named bundles, not a Model or a Scene
            assert not deps & {"engine.model", "engine.scene", "engine.result"}, (m, deps)
        if not m.startswith("engine.solver") and m not in ("engine", "engine.ensemble", "engine.ensemble_pool"):
            # only the package face and the ensemble runners enter the time loop (lazily)
            assert not {d for d in deps if d.startswith("engine.solver")} - {"engine.solver.stop_rule"}, (m, deps)


def test_the_engine_imports_no_service_cli_or_web_framework():
    for p in ENGINE.rglob("*.py"):
        roots = {i.split(".")[0] for i in imports(p)}
        assert not roots & {"service", "pdimpact", "fastapi", "starlette", "uvicorn", "httpx"}, p
