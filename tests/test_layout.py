"""The package's architecture as README.md's "What is here" states it: each module imports only from
its own layer or the layers below, there are no import cycles, and no function is over 60 lines."""
import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "python" / "reflearn"
# README.md's table of the package, from the bottom layer up
LAYERS = [{"roles", "axes", "per_axis", "results", "metrics", "trajectories", "scans", "report"}, {"fmi"}, {"ident"}, {"learn"}, {"dnn"},
          {"scenario", "checkpoint", "wiring", "master"}, {"export", "tools", "trial", "cli"}]
RANK = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def _modules():
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG).with_suffix("").parts
        yield path, rel, ast.parse(path.read_text())


def _imported_tops(rel, tree):
    """The package's own top-level names (layers) a module imports, relative imports resolved."""
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = list(rel[:-1])[:max(len(rel) - node.level, 0)] if node.level > 1 else list(rel[:-1])
            parts = base + (node.module.split(".") if node.module else [])
            yield from ([parts[0]] if parts else [n.name for n in node.names])
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("reflearn."):
            yield node.module.split(".")[1]


def test_every_module_is_in_a_layer_and_imports_only_downwards():
    wrong = []
    for path, rel, tree in _modules():
        if rel == ("__init__",):
            continue
        assert rel[0] in RANK, f"{path}: {rel[0]} is in no layer of README.md's table"
        for top in _imported_tops(rel, tree):
            if top in RANK and RANK[top] > RANK[rel[0]]:
                wrong.append(f"{path.relative_to(PKG)} ({rel[0]}) imports {top}")
    assert not wrong, wrong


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
