"""The import rule: rsv_engine's subpackages import one way, down the layers, and no module imports itself
back through others. Lazy imports inside functions count too (they are the ones that hide circles); only
imports under `if TYPE_CHECKING:` are left out, as they never run."""

from __future__ import annotations

import ast
from pathlib import Path

ENGINE = Path(__file__).resolve().parents[2] / "rsv_engine"
SERVER = ENGINE.parent / "server"

# Lowest first. A module may import its own package and any package before it; `_`-prefixed top-level modules
# (shared numerics, numba set-up) sit below everything, rsv_engine/__init__ (the curated API) above everything.
LAYERS = ("mission", "plant", "world", "control", "coverage", "sim", "log", "sweep", "cli")
# Edges that break the rule today, each with the change that removes it. The tests fail on any edge not listed
# here, and on a listed edge that is gone (so the list only shrinks).
KNOWN = {
    # compiled reads Simulation's constants and builds one for its warm-up; simulation creates the stepper.
    ("rsv_engine.sim.compiled", "rsv_engine.sim.simulation"),
    # jsonscene's vehicle program reads foxglove's template; foxglove calls jsonscene's kernels.
    ("rsv_engine.log.jsonscene", "rsv_engine.log.foxglove"),
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ENGINE.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Absolute names of the rsv_engine modules (or packages) that `path` imports, at any depth."""
    tree = ast.parse(path.read_text(), str(path))
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.update(id(n) for b in node.body for n in ast.walk(b))
    me = _module_name(path).split(".")
    out: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == "rsv_engine")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = me if path.name == "__init__.py" else me[:-1]
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "rsv_engine":
                continue
            for a in node.names:  # `from rsv_engine.log import recorder` imports the module rsv_engine.log.recorder
                sub = f"{mod}.{a.name}"
                out.add(sub if _exists(sub) else mod)
    return out


def _exists(name: str) -> bool:
    p = ENGINE.parent / Path(*name.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _graph(*, with_known: bool = False) -> dict[str, set[str]]:
    graph = {_module_name(p): _imports(p) for p in ENGINE.rglob("*.py")}
    if not with_known:
        for a, b in KNOWN:
            graph.get(a, set()).discard(b)
    return graph


def _layer(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:
        return len(LAYERS)  # rsv_engine itself: the curated API imports from everywhere
    top = parts[1]
    if top in LAYERS:
        return LAYERS.index(top)
    if top.startswith("_"):
        return -1
    return len(LAYERS)  # top-level entry modules (e.g. the warm-up) sit above every package


def test_engine_packages_import_only_downwards():
    wrong = []
    for mod, deps in _graph().items():
        for dep in deps:
            if dep == "rsv_engine" and mod != "rsv_engine":
                wrong.append(f"{mod} imports rsv_engine's curated API (import the module that defines it)")
            elif _layer(dep) > _layer(mod):
                wrong.append(f"{mod} -> {dep}")
    assert not wrong, "imports against the layers " + repr(LAYERS) + ":\n" + "\n".join(sorted(wrong))


def test_engine_modules_have_no_import_circles():
    graph = {m: {d for d in deps if d != m} for m, deps in _graph().items()}
    cycles: list[list[str]] = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if d.startswith(m + "."):
                continue  # a package's __init__ re-exporting its own modules
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "import circles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_known_exceptions_still_exist():
    graph = _graph(with_known=True)
    gone = sorted(f"{a} -> {b}" for a, b in KNOWN if b not in graph.get(a, ()))
    assert not gone, "remove these from KNOWN: " + ", ".join(gone)


def test_the_engine_never_imports_the_server():
    offenders = [m for m, deps in _graph().items() for d in deps if d.split(".")[0] == "server"]
    assert not offenders
    # and the rule is not vacuous: the server does import the engine
    assert any("rsv_engine" in p.read_text() for p in SERVER.rglob("*.py"))
