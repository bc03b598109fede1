"""The package's architecture as README.md's "What is here" states it: each module imports only from
its own layer or the layers below, there are no import cycles, and no function is over 60 lines."""
import ast
import functools
import shutil
import textwrap
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "python" / "reflearn"
# README.md's table of the package, from the bottom layer up
LAYERS = [{"roles", "axes", "per_axis", "results", "outputs", "metrics", "trajectories", "scans", "waves", "signals",
           "profile"},
          {"fmi"}, {"ident"}, {"learn"}, {"dnn"},
          {"registry", "scenario", "checkpoint", "wiring", "run_folder", "transfer", "experience", "loop", "continuous",
           "master", "report"},
          {"export", "tools", "trial", "api", "cli"}]
RANK = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _modules(pkg=PKG):
    """(path, path parts under the package without .py, syntax tree) of every module of the package in `pkg`."""
    for path in sorted(pkg.rglob("*.py")):
        rel = path.relative_to(pkg).with_suffix("").parts
        yield path, rel, _parse(path.read_text())


@functools.lru_cache(maxsize=None)
def _parse(source: str) -> ast.Module:
    """A module's tree, parsed once per text (a planted copy of the package parses only the files it changed)."""
    return ast.parse(source)


def _name(rel) -> tuple:
    """A module's dotted name under the package as a tuple: a package is its folder (`fmi`, not `fmi.__init__`)."""
    return rel[:-1] if rel[-1] == "__init__" else rel


def _is_module(pkg, parts) -> bool:
    return (pkg.joinpath(*parts).with_suffix(".py").is_file() if parts else False) or \
        pkg.joinpath(*parts, "__init__.py").is_file()


def _import_nodes(tree):
    """Every import statement of a module with whether it is deferred: in a function body (runs when the function
    is called) or under `if TYPE_CHECKING:` (never runs); class bodies, if / try / with blocks run at import time."""
    stack = [(tree, False)]
    while stack:
        node, deferred = stack.pop()
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                yield child, deferred
            elif isinstance(child, (ast.stmt, ast.excepthandler, ast.match_case)):   # expressions hold no statements
                later = isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) or (
                    isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test))
                stack.append((child, deferred or later))


def _targets(pkg, rel, node):
    """The package's own modules (names as _name's tuples; () is the package itself) one import statement imports:
    `import reflearn.x.y [as z]`, `from reflearn import x`, `from reflearn.x import y`, `from . import x`,
    `from .. import x`, `from .x import y` (a name that is a submodule is that module, any other name its module's)."""
    if isinstance(node, ast.Import):
        for alias in node.names:
            parts = alias.name.split(".")
            if parts[0] == pkg.name:
                yield tuple(parts[1:])
        return
    if node.level:
        here = rel[:-1]                         # the package the module is in (an __init__'s: its own)
        if node.level - 1 > len(here):
            return                              # beyond the top: an ImportError at run time, no edge
        base = here[:len(here) - (node.level - 1)] + tuple((node.module or "").split(".") if node.module else ())
    elif node.module and node.module.split(".")[0] == pkg.name:
        base = tuple(node.module.split(".")[1:])
    else:
        return
    for alias in node.names:
        yield base + (alias.name,) if _is_module(pkg, base + (alias.name,)) else base


def imports(pkg=PKG):
    """{module: [(imported module, line, deferred), ...]} for every module of the package in `pkg`."""
    return {_name(rel): list(dict.fromkeys((t, node.lineno, deferred) for node, deferred in _import_nodes(tree)
                                           for t in _targets(pkg, rel, node)))
            for _, rel, tree in _modules(pkg)}


def layering_errors(pkg=PKG) -> list[str]:
    """A module outside every layer, and every import (at module level or deferred in a function: a lazy import
    is a dependency all the same) of a layer above the module's own."""
    wrong = []
    for module, targets in imports(pkg).items():
        if not module:
            continue                            # the package's __init__ (its __version__) is below every layer
        if module[0] not in RANK:
            wrong.append(f"{'.'.join(module)}: {module[0]} is in no layer of README.md's table")
            continue
        wrong += [f"{'.'.join(module)}:{line} ({module[0]}) imports {'.'.join(t)} ({t[0]})"
                  for t, line, _ in targets if t and t[0] in RANK and RANK[t[0]] > RANK[module[0]]]
    return wrong


def import_cycles(pkg=PKG) -> list[str]:
    """Every cycle of module-level imports between the package's modules, as `a -> b -> a` (one per strongly
    connected group of modules). Deferred imports are left out on purpose: an import in a function body runs when
    the function is called, after every module involved has finished executing, so it cannot meet a half-initialised
    module (the failure a cycle causes), and it is how a module may reach a sibling of its own layer that imports it
    at module level; layering_errors still counts them, so they never point upwards."""
    graph = {m: sorted({t for t, _, deferred in targets if not deferred and t != m})
             for m, targets in imports(pkg).items()}
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def connect(v):                             # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                connect(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = set()
            while v not in group:
                group.add(stack.pop())
            on_stack.difference_update(group)
            if len(group) > 1:
                cycles.append(_cycle_through(graph, group))

    for v in sorted(graph):
        if v not in index:
            connect(v)
    return cycles


def _cycle_through(graph, group) -> str:
    """One cycle in a strongly connected group of modules, from its first module back to it."""
    start = min(group)
    paths, seen = {start: [start]}, {start}
    while True:                                 # breadth first inside the group until an edge closes on start
        for v, path in list(paths.items()):
            for w in graph[v]:
                if w == start:
                    return " -> ".join(".".join(m) for m in path + [start])
                if w in group and w not in seen:
                    seen.add(w)
                    paths[w] = path + [w]


def test_every_module_is_in_a_layer_and_imports_only_downwards():
    assert not layering_errors(), layering_errors()


def test_no_import_cycles():
    assert not import_cycles(), import_cycles()


def _copy(tmp_path) -> Path:
    """The package's modules (only its .py files) in a temporary folder, to plant violations in."""
    copy = tmp_path / PKG.name
    for path in PKG.rglob("*.py"):
        (copy / path.relative_to(PKG)).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, copy / path.relative_to(PKG))
    return copy


def _plant(copy, module: str, code: str) -> None:
    path = copy / module
    path.write_text(path.read_text() + "\n" + textwrap.dedent(code))


@pytest.mark.parametrize("module, code", [
    ("metrics.py", "import reflearn.cli"),
    ("metrics.py", "import reflearn.cli as c"),
    ("metrics.py", "from reflearn import cli"),
    ("metrics.py", "from reflearn.cli import main"),
    ("metrics.py", "from . import cli"),
    ("metrics.py", "from .cli import main"),
    ("metrics.py", "from .tools import validate"),
    ("fmi/archive.py", "from .. import cli"),
    ("fmi/archive.py", "from ..cli import main"),
    ("fmi/archive.py", "import reflearn.tools.validate as v"),
    ("metrics.py", "def later():\n    import reflearn.cli\n    return reflearn.cli"),
    ("metrics.py", "class Later:\n    def f(self):\n        from .cli import main"),
])
def test_the_layer_check_reads_every_import_form(tmp_path, module, code):
    copy = _copy(tmp_path)
    before = layering_errors(copy)              # the tree's own (test_every_module_... reports them)
    _plant(copy, module, code)
    errors = [e for e in layering_errors(copy) if e not in before]
    assert len(errors) == 1 and errors[0].startswith(module.removesuffix(".py").replace("/", ".") + ":"), errors
    assert ("imports cli (cli)" in errors[0] or "imports tools" in errors[0]), errors


def test_a_cycle_between_two_modules_of_one_layer_is_refused(tmp_path):
    copy = _copy(tmp_path)
    before = import_cycles(copy), layering_errors(copy)
    _plant(copy, "axes.py", "from .roles import Command")
    _plant(copy, "roles.py", "import reflearn.axes")
    assert layering_errors(copy) == before[1]         # the same layer: only the cycle check sees it
    assert [c for c in import_cycles(copy) if c not in before[0]] == ["axes -> roles -> axes"]


def test_a_cycle_through_a_deferred_import_is_not_refused(tmp_path):
    copy = _copy(tmp_path)
    before = import_cycles(copy)
    _plant(copy, "axes.py", "def later():\n    from . import roles\n    return roles")
    _plant(copy, "roles.py", "from .axes import SINGLE")
    assert import_cycles(copy) == before


def test_no_function_is_over_60_lines():
    long = [f"{path.relative_to(PKG)}:{n.lineno} {n.name} ({n.end_lineno - n.lineno + 1} lines)"
            for path, _, tree in _modules() for n in ast.walk(tree)
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > 60]
    assert not long, long


def test_no_tracked_file_carries_merge_conflict_markers():
    """scenarios/README.md once shipped with a merge's <<<<<<< / ======= / >>>>>>> lines in it."""
    import re
    import subprocess
    repo = PKG.parents[1]
    files = subprocess.run(["git", "ls-files"], cwd=repo, capture_output=True, text=True, check=True).stdout.split()
    marker = re.compile(r"^(<{7}|={7}|>{7})( |$)", re.M)
    hits = [f for f in files if (repo / f).is_file() and (repo / f).suffix in
            {".py", ".md", ".toml", ".c", ".h", ".mo", ".sh", ".txt", ".xml", ".cfg"} and
            marker.search((repo / f).read_text(errors="replace"))]
    assert not hits, hits
