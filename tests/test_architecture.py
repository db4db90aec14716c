"""The package's architecture: imports point one way, and no module keeps a cache.

The import graph is read from the syntax tree of every module of ``diffik/`` (no import
is executed). Every import statement counts: module level, inside functions, and inside
``if TYPE_CHECKING:`` blocks (a type-only import that points back up is still an arrow
the wrong way). ``from P import n`` is an arrow to the module ``P.n`` when that module
exists, else to ``P`` (the name is taken from ``P`` itself); importing ``P.m`` is not
also counted as an import of the package ``P``'s ``__init__``.

The stages (folders) of the data flow must be imported in one direction only:
:data:`ORDER` lists them from the bottom (imported by everything) to the top.
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import diffik

PACKAGE = Path(diffik.__file__).resolve().parent

#: The stages, from the bottom of the data flow to the top: a module may import only
#: modules of its own stage or of stages before it. ``diffik`` itself (``__init__``) is
#: the public surface, above the library stages and below ``cli``.
ORDER = (
    "exceptions",
    "validate",
    "tasks",
    "scenes",
    "robots",
    "hqp",
    "solve",
    "seed",
    "loop",
    "viz",
    "bench",
    "diffik",
    "cli",
)
#: Module-level names that are mutable on purpose (not caches): the backend registry and
#: its option checks, filled once at import by each backend module's ``register`` call.
REGISTRIES = {("diffik.solve.registry", "_BACKENDS"), ("diffik.solve.registry", "_OPTION_CHECKS")}
#: Memoized functions kept on purpose: the robot benchmark's Menagerie models (a compile
#: of a humanoid takes a large part of a second; the benchmark reads them, the library
#: never calls it). Everything else keeps its state in the object that reuses it.
MEMOIZED = {("diffik.bench.robots", "_load")}
#: Per-object memos (``setattr(obj, NAME, ...)``): the box layout a limit's plan and a list
#: of limits' stack, kept on the limit objects themselves, checked against the model
#: (:mod:`diffik.hqp.box_limits`). Any other ``setattr`` in the package fails the test.
PER_OBJECT = {
    ("diffik.hqp.box_limits", "PLAN_ATTR"),
    ("diffik.hqp.box_limits", "STACK_ATTR"),
    ("diffik.hqp.build", "BUILDER_ATTR"),
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The modules of diffik that module ``name`` imports (every statement, see above)."""
    is_package = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = name.split(".") if is_package else name.split(".")[:-1]
            if node.level:
                base = base[: len(base) - node.level + 1]
                prefix = ".".join(base + ([node.module] if node.module else []))
            else:
                prefix = node.module or ""
            targets = [
                f"{prefix}.{a.name}" if f"{prefix}.{a.name}" in MODULES else prefix
                for a in node.names
            ]
        else:
            continue
        out.update(t for t in targets if t in MODULES and t != name)
    return out


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _stage(module: str) -> str:
    parts = module.split(".")
    return "diffik" if len(parts) == 1 else parts[1]


def _cycle() -> list[str] | None:
    """One import cycle of :data:`GRAPH` (a list of modules, the first repeated last)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for dep in sorted(GRAPH[node]):
            if state.get(dep) == 1:
                return [*path[path.index(dep) :], dep]
            if dep not in state:
                found = visit(dep)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for module in sorted(GRAPH):
        if module not in state:
            found = visit(module)
            if found:
                return found
    return None


def test_the_walker_sees_the_package() -> None:
    # The walker must be able to fail: it finds the modules and the known arrows.
    assert len(MODULES) > 50
    assert "diffik.solve.registry" in GRAPH["diffik.solve.backends.hdaqp"]
    assert "diffik.hqp.problem" in GRAPH["diffik.solve.api"]
    assert "diffik.solve.backends" in GRAPH["diffik.solve"]


def test_no_import_cycle() -> None:
    assert _cycle() is None, f"import cycle: {' -> '.join(_cycle() or [])}"


def test_every_module_is_in_a_stage() -> None:
    assert {_stage(m) for m in MODULES} <= set(ORDER)


def test_imports_point_down_the_stages() -> None:
    rank = {stage: i for i, stage in enumerate(ORDER)}
    wrong = sorted(
        f"{module} -> {dep}"
        for module, deps in GRAPH.items()
        for dep in deps
        if rank[_stage(dep)] > rank[_stage(module)]
    )
    assert not wrong, "imports up the stages: " + "; ".join(wrong)


def test_the_registry_imports_no_backend() -> None:
    assert not {m for m in GRAPH["diffik.solve.registry"] if m.startswith("diffik.solve.")}


def _mutable_globals(path: Path) -> list[str]:
    """Module-level names bound to an empty mutable container (a cache's usual start):
    ``{}``, ``[]``, ``[None]``, ``set()``, ``dict()``, ``list()``, ``defaultdict(...)``."""
    out = []
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Assign):
            targets, value = node.targets, node.value
        elif isinstance(node, ast.AnnAssign) and node.value is not None:
            targets, value = [node.target], node.value
        else:
            continue
        empty = (
            (isinstance(value, ast.Dict) and not value.keys)
            or (
                isinstance(value, ast.List)
                and all(isinstance(e, ast.Constant) and e.value is None for e in value.elts)
            )
            or (
                isinstance(value, ast.Call)
                and isinstance(value.func, ast.Name)
                and value.func.id in ("dict", "list", "set", "defaultdict", "OrderedDict")
                and not value.args[1:]
            )
        )
        if empty:
            out += [t.id for t in targets if isinstance(t, ast.Name)]
    return out


def _cached_functions(path: Path) -> list[str]:
    """Functions decorated with a memoizing cache (``functools.cache``/``lru_cache``)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for dec in node.decorator_list:
                target = dec.func if isinstance(dec, ast.Call) else dec
                name = target.attr if isinstance(target, ast.Attribute) else ""
                name = target.id if isinstance(target, ast.Name) else name
                if name in ("cache", "lru_cache", "cached_property"):
                    out.append(node.name)
    return out


def test_no_module_level_cache() -> None:
    found = {(module, name) for module, path in MODULES.items() for name in _mutable_globals(path)}
    assert found == REGISTRIES, f"module-level mutable state: {sorted(found - REGISTRIES)}"
    cached = {(m, f) for m, path in MODULES.items() for f in _cached_functions(path)}
    assert cached == MEMOIZED, f"memoized functions (a module-level cache): {sorted(cached)}"


def _setattr_names(path: Path) -> list[str]:
    """The attribute argument of every ``setattr(obj, name, value)`` call (its source)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id == "setattr"
        ):
            out.append(ast.unparse(node.args[1]) if len(node.args) > 1 else "")
    return out


def test_memos_are_per_object() -> None:
    """The only memos are attributes of the objects reused (limits), named by a module-level
    string constant, never a container at module level."""
    found = {(m, name) for m, path in MODULES.items() for name in _setattr_names(path)}
    assert found == PER_OBJECT, f"setattr outside the per-object memos: {sorted(found)}"
    for module, name in PER_OBJECT:
        value = getattr(importlib.import_module(module), name)
        assert isinstance(value, str) and value.startswith("_diffik_"), (module, name, value)


def test_the_setattr_check_can_fail(tmp_path: Path) -> None:
    source = tmp_path / "m.py"
    source.write_text("CACHE = 'x'\ndef f(o):\n    setattr(o, CACHE, 1)\n")
    assert _setattr_names(source) == ["CACHE"]


def test_the_cache_check_can_fail(tmp_path: Path) -> None:
    source = tmp_path / "m.py"
    source.write_text("_A: dict[int, int] = {}\n_B = [None]\nC = (1, 2)\n_D = dict()\n")
    assert _mutable_globals(source) == ["_A", "_B", "_D"]
    source.write_text("import functools\n@functools.cache\ndef f(x):\n    return x\n")
    assert _cached_functions(source) == ["f"]
