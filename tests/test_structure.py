"""The house rules that no linter checks: no import cycle between modules, no source module
over 600 lines unless its docstring says why, and the one exception tree."""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("eha_common", "firmware_py", "plant_sim", "hil", "tools")
MAX_LINES = 600


def source_modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            out[".".join(parts)] = path
    return out


def imported_modules(path: Path, modules: dict[str, Path]) -> set[str]:
    """The project modules `path` imports, at any depth (a lazy import inside a function is
    still an edge: it runs the other module's top level)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        for name in names:
            # the longest module prefix of the name that is ours
            parts = name.split(".")
            for k in range(len(parts), 0, -1):
                cand = ".".join(parts[:k])
                if cand in modules:
                    found.add(cand)
                    break
    return found


def test_no_import_cycle_between_modules():
    modules = source_modules()
    graph = {m: imported_modules(p, modules) - {m} for m, p in modules.items()}
    # a package's __init__ that re-exports its own modules is not a cycle of ideas: drop the
    # edges from a package to its children and from a child to its parent package's __init__
    for m, deps in graph.items():
        graph[m] = {d for d in deps if not d.startswith(m + ".") and not m.startswith(d + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_cycle_check_sees_a_cycle(tmp_path):
    (tmp_path / "a.py").write_text("from b import x\n")
    (tmp_path / "b.py").write_text("def f():\n    from a import y\n")
    mods = {"a": tmp_path / "a.py", "b": tmp_path / "b.py"}
    assert imported_modules(mods["a"], mods) == {"b"} and imported_modules(mods["b"], mods) == {"a"}


def _is_entry_point(path: Path) -> bool:
    """A module that only hands on: a docstring, imports, at most one two-line `main`, and the
    `if __name__ == "__main__":` block."""
    body = ast.parse(path.read_text(encoding="utf-8")).body
    for node in body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and isinstance(node.value.value, str):
            continue
        if isinstance(node, ast.If) and "__main__" in ast.unparse(node.test):
            continue
        if isinstance(node, ast.FunctionDef) and node.name == "main" and len(node.body) == 1:
            continue
        return False
    return True


def test_tools_top_level_holds_the_cli_its_helpers_the_executor_and_entry_points_only():
    allowed = {"__init__.py", "cli.py", "cliargs.py", "executor.py"}
    stray = [p.name for p in sorted((REPO / "tools").glob("*.py")) if p.name not in allowed and not _is_entry_point(p)]
    assert not stray, f"modules at the top level of tools/ that belong in a wing: {stray}"
    # the rule sees a module with code of its own, and passes a one-line entry point
    assert not _is_entry_point(REPO / "tools" / "executor.py")
    assert _is_entry_point(REPO / "tools" / "discrepancy" / "__main__.py")


def test_no_module_over_600_lines_unless_its_docstring_says_why():
    long = []
    for name, path in source_modules().items():
        n = len(path.read_text(encoding="utf-8").splitlines())
        if n <= MAX_LINES or path.name == "constants.py":   # generated, one constant a line
            continue
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
        if not re.search(r"\bover 600 lines\b", doc, re.I):
            long.append(f"{name}: {n} lines")
    assert not long, long


def _project_exceptions() -> list[type]:
    seen: dict[str, type] = {}
    for pkg in PACKAGES:
        root = importlib.import_module(pkg)
        names = [pkg] + [m.name for m in pkgutil.walk_packages(root.__path__, pkg + ".")
                         if not m.name.endswith("__main__")]
        for name in names:
            mod = importlib.import_module(name)
            for _, obj in inspect.getmembers(mod, inspect.isclass):
                if issubclass(obj, BaseException) and obj.__module__.split(".")[0] in PACKAGES:
                    seen[f"{obj.__module__}.{obj.__qualname__}"] = obj
    return list(seen.values())


def test_one_exception_tree_with_error_names_drawn_in_its_docstring():
    from eha_common import errors
    drawing = errors.__doc__
    classes = _project_exceptions()
    assert len(classes) >= 30
    for cls in classes:
        assert issubclass(cls, errors.EhaError), f"{cls.__module__}.{cls.__name__} is outside the tree"
        assert cls.__name__.endswith("Error"), f"{cls.__module__}.{cls.__name__}: *Error names throughout"
        assert re.search(rf"\b{cls.__name__}\b", drawing), f"{cls.__name__} is not drawn in eha_common.errors"
    # the old names stay importable for code that catches them
    from plant_sim.eha import SimulationDiverged
    assert SimulationDiverged is errors.SimulationDivergedError
    assert issubclass(errors.TransportClosedError, errors.TransportError)
    assert not issubclass(errors.TransportError, errors.InputError)
