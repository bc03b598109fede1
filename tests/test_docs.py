"""The documentation a user enters by: README.md is the short entry page (its package table is
tests/test_layout.py's layers), docs/ is a MkDocs site that builds with --strict, and every
repository path and `reflearn.` module that README.md, docs/, the FMUs' README files and the
comments of the FMUs' C sources and model.toml files name exists."""
import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "python" / "reflearn"
README = REPO / "README.md"
TOP = ("python", "fmus", "scenarios", "scripts", "tests", "docs", "modelica")


def _pages():
    """The Markdown a user reads: README.md, the site's pages, and the README files the site shows."""
    return [README, *sorted((REPO / "docs").rglob("*.md")), *sorted((REPO / "fmus").rglob("README.md")),
            REPO / "modelica" / "README.md"]


def _fmu_sources():
    """The FMUs' C sources and model.toml files, whose comments name modules and files."""
    return sorted(p for ext in ("*.c", "*.h", "model.toml") for p in (REPO / "fmus").rglob(ext))


# ---------------------------------------------------------------- what a text names

# a repository path: starts with a top-level folder, not inside another path (build/fmus/X.fmu, $W/docs/...)
REPO_PATH = re.compile(r"(?<![\w./$<>{}-])(?:%s)/[\w./-]*[\w/]" % "|".join(TOP))
# a dotted module path of the package, not part of a file name (reflearn.egg-info) or a longer path
MODULE = re.compile(r"(?<![\w./-])reflearn((?:\.[A-Za-z_]\w*)+)(?![\w-])")
# a Markdown link or image target: [text](target) or [text](target "title")
LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
# a source file named inside backticks by a relative path or a bare name (`learn/rbfnn.py`, `model.c`)
CODE_SPAN = re.compile(r"`([^`\n]+)`")
SOURCE_FILE = re.compile(r"(?<![\w./$<>{}-])[\w.-]*[\w/.-]*\.(?:py|c|h|mo|sh|toml)(?![\w.])")


def c_comments(text: str) -> list[tuple[int, str]]:
    """(line, text) of every comment of a C source; string and character literals are skipped, so a
    path in a string (code) is not read as a comment."""
    out, i, n, line = [], 0, len(text), 1
    while i < n:
        c = text[i]
        if c in "\"'":
            j = i + 1
            while j < n and text[j] != c and text[j] != "\n":
                j += 2 if text[j] == "\\" else 1
            line += text.count("\n", i, j + 1)
            i = j + 1
        elif text.startswith("/*", i):
            j = text.find("*/", i + 2)
            j = n if j < 0 else j
            out.append((line, text[i + 2:j]))
            line += text.count("\n", i, j + 2)
            i = j + 2
        elif text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            out.append((line, text[i + 2:j]))
            i = j
        else:
            line += c == "\n"
            i += 1
    return out


def _top_level_names(tree) -> dict:
    """Names a module defines at its top level, each with its node (a class's body is looked into)."""
    names = {}
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names[node.name] = node
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            for target in (node.targets if isinstance(node, ast.Assign) else [node.target]):
                for t in ast.walk(target):
                    if isinstance(t, ast.Name):
                        names[t.id] = node
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            for alias in node.names:
                names[(alias.asname or alias.name).split(".")[0]] = node
    if "__getattr__" in names and isinstance(names.get("__all__"), ast.Assign):     # names given lazily, listed
        for value in ast.walk(names["__all__"].value):
            if isinstance(value, ast.Constant) and isinstance(value.value, str):
                names.setdefault(value.value, names["__getattr__"])
    return names


def module_problem(dotted: str, pkg: Path = PKG) -> str | None:
    """Why `reflearn.a.b.C.d` names nothing in the package (None: it names a module, or a name a
    module defines, or a method or attribute of a class it defines)."""
    parts = dotted.split(".")[1:]
    k = max(i for i in range(len(parts) + 1) if pkg.joinpath(*parts[:i]).with_suffix(".py").is_file()
            or pkg.joinpath(*parts[:i], "__init__.py").is_file()) if parts else 0
    if k == len(parts):
        return None
    file = pkg.joinpath(*parts[:k]).with_suffix(".py") if k else pkg / "__init__.py"
    if not file.is_file():
        file = pkg.joinpath(*parts[:k], "__init__.py")
    names = _top_level_names(ast.parse(file.read_text()))
    first = parts[k]
    if first not in names:
        where = "reflearn" + "".join("." + p for p in parts[:k])
        return f"{dotted}: {where} defines no {first!r} (and has no module of that name)"
    if k + 1 < len(parts) and isinstance(names[first], ast.ClassDef):
        inside = _top_level_names(ast.Module(body=names[first].body, type_ignores=[]))
        if parts[k + 1] not in inside:
            return f"{dotted}: class {first} defines no {parts[k + 1]!r}"
    return None


def _exists_somewhere(name: str, here: Path) -> bool:
    """A source file named by a path relative to the naming file, the repository, the package (or a
    subpackage of it), or by a bare name there or among the scenarios, scripts, tests, FMUs and the
    Modelica library."""
    bases = [here, REPO, REPO / "python", PKG, REPO / "scenarios", REPO / "scripts", REPO / "tests",
             REPO / "modelica", *(p for p in (REPO / "fmus").iterdir() if p.is_dir()),
             *(p for p in PKG.rglob("*") if p.is_dir() and p.name != "__pycache__")]
    return any((base / name).exists() for base in bases)


def problems(path: Path, text: str) -> list[str]:
    """Every reference in `text` (the contents of `path`: a Markdown page, or the comments of a C
    source or a model.toml) to a repository path or module that does not exist, as 'path:line: what'."""
    rel = path.relative_to(REPO) if path.is_relative_to(REPO) else path
    found = []
    if path.suffix in (".c", ".h"):
        chunks = c_comments(text)
    elif path.suffix == ".toml":     # its comments: a '#' and what follows it on the line (no '#' in its strings)
        chunks = [(i, line.split("#", 1)[1]) for i, line in enumerate(text.splitlines(), 1) if "#" in line]
    else:
        chunks = [(1, text)]
    for first_line, chunk in chunks:
        def at(m, what, line=first_line, chunk=chunk):
            found.append(f"{rel}:{line + chunk.count(chr(10), 0, m.start())}: {what}")
        for m in REPO_PATH.finditer(chunk):
            if not (REPO / m.group(0)).exists():
                at(m, f"no such path {m.group(0)}")
        for m in MODULE.finditer(chunk):
            why = module_problem(m.group(0))
            if why:
                at(m, why)
        if path.suffix != ".md":
            continue
        for m in LINK.finditer(chunk):
            target = m.group(1)
            if re.match(r"[a-zA-Z][\w+.-]*:", target) or target.startswith("#"):
                continue
            file = target.split("#", 1)[0]
            if file and not (path.parent / file).exists():
                at(m, f"a link to {target}, which does not exist")
        for span in CODE_SPAN.finditer(chunk):
            for m in SOURCE_FILE.finditer(span.group(1)):
                name = m.group(0)
                if name.split("/", 1)[0] not in TOP and not _exists_somewhere(name, path.parent):
                    at(span, f"no such source file {name}")
    return found


# ---------------------------------------------------------------- the tests

def test_the_site_builds_with_strict(tmp_path):
    """`mkdocs build --strict`: a broken link or anchor, a page outside the nav, any warning fails it."""
    site = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(REPO / "mkdocs.yml"),
                           "-d", str(site)], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    keys = (site / "scenario-keys" / "index.html").read_text()
    assert "<code>trial.sample_time</code>" in keys and "<code>method[].learner_fmu</code>" in keys
    assert "generated from the schema when the site is built" not in keys     # the placeholder was replaced
    learner = (site / "fmus" / "ReferenceLearner" / "index.html").read_text()
    assert "doStep" in learner                                                 # the FMU's own README is a page
    assert not (site / "hooks.py").exists()


def test_the_key_table_page_is_the_schemas():
    """docs/scenario-keys.md's table is put in by docs/hooks.py from reflearn.scenario.key_table."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("reflearn_docs_hooks", REPO / "docs" / "hooks.py")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    from reflearn.scenario import key_table

    class Page:
        class file:
            src_uri = "scenario-keys.md"
    page = hooks.on_page_markdown((REPO / "docs" / "scenario-keys.md").read_text(), Page, None, None)
    assert key_table() in page and "<!-- key table" not in page


def test_every_path_and_module_the_docs_and_fmu_sources_name_exists():
    found = [p for page in _pages() for p in problems(page, page.read_text())]
    found += [p for src in _fmu_sources() for p in problems(src, src.read_text())]
    assert not found, "\n".join(found)


def test_the_path_checker_finds_planted_bad_references():
    md = REPO / "docs" / "planted.md"
    text = "\n".join([
        "The learner is in `python/reflearn/rbfnn.py`, its guard in python/reflearn/safety.py.",
        "See [the stage](../fmus/NoSuchStage/README.md) and [keys](no-such-page.md#x).",
        "Run `reflearn.fmu.build` and `reflearn.dnn.export_onnx`; `reflearn.dnn.network.Network.no_method`.",
        "The relative `learn/no_such.py` and `scripts/gone.sh`.",
    ])
    bad = problems(md, text)
    for name in ("python/reflearn/rbfnn.py", "python/reflearn/safety.py", "../fmus/NoSuchStage/README.md",
                 "no-such-page.md#x", "reflearn.fmu.build", "export_onnx", "no_method", "learn/no_such.py",
                 "scripts/gone.sh"):
        assert any(name in p for p in bad), (name, bad)
    assert len(bad) == 9, bad
    assert any(p.startswith("docs/planted.md:3:") for p in bad), bad          # the line is reported

    c = REPO / "fmus" / "Planted" / "model.c"
    source = ('/* as python/reflearn/ilc.py does, see reflearn.safety */\n'
              'static const char *s = "fmus/NotAComment/x.c";   // and fmus/Gone/README.md\n')
    bad = problems(c, source)
    assert len(bad) == 3 and any("fmus/Gone/README.md" in p and ":2:" in p for p in bad), bad
    assert not any("NotAComment" in p for p in bad), bad                      # a string literal is code

    toml = REPO / "fmus" / "Planted" / "model.toml"
    bad = problems(toml, '[model]\nname = "python/reflearn/x.py"\n# RBFNN of python/reflearn/rbfnn.py\n')
    assert len(bad) == 1 and bad[0].startswith("fmus/Planted/model.toml:3:"), bad


def test_the_path_checker_has_no_false_positives():
    """Real references of every kind pass, and what only looks like one is not read as one."""
    md = REPO / "docs" / "planted.md"
    text = "\n".join([
        "`python/reflearn/learn/rbfnn.py`, `reflearn.learn.rbfnn`, `reflearn.scans.raster()`, `reflearn.scans`'",
        "`reflearn.results.RunFolder(DIR).read_metrics()`, `reflearn.dnn.network.Network.to_onnx`, of reflearn.dnn.",
        "[first run](first-run.md#interrupted-runs), [mkdocs](https://www.mkdocs.org/), [top](#top), "
        "![spread](robustness_sweep/spread.png)",
        "`build/fmus/PiezoStage_fmi2.fmu`, `results/hybrid/report.md`, `$W/excite/recordings/x.csv`, reflearn.egg-info",
        "`c/stepper.c`, `learn/ilc_cross.py`, `model.toml`... `scenarios/hybrid.toml`, `fmus/*/README.md`, `.venv/bin/reflearn`",
    ])
    assert problems(md, text) == []


def test_no_issue_numbers_in_the_user_docs():
    issue = re.compile(r"\bissues?\b\W{0,3}#?\s*\d+|(?<![\w&/])#\d+\b", re.I)
    hits = [f"{page.relative_to(REPO)}: {m.group(0)!r}" for page in _pages() for m in issue.finditer(page.read_text())]
    assert not hits, hits
    assert issue.search("as issue 18 asks") and issue.search("Issue 20's goal") and issue.search("see #18")


def test_readme_is_short_and_keeps_the_two_commands():
    text = README.read_text()
    assert len(text.splitlines()) <= 220
    assert "\n    bash scripts/setup.sh && .venv/bin/reflearn run scenarios/hybrid.toml\n" in text
    ci = (REPO / ".ci" / "run").read_text().strip().splitlines()[-1]
    assert ci == "bash scripts/setup.sh && .venv/bin/python -m pytest -q" and f"\n    {ci}\n" in text
    assert not re.search(r"Xeon|EPYC|this (development )?machine", text)


def _readme_package_rows():
    text = README.read_text()
    table = text[text.index("| subpackage / module | owns |"):]
    rows = []
    for line in table.splitlines()[2:]:
        if not line.startswith("|"):
            break
        first, owns = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:3]]
        rows.append(({n.rstrip("/") for n in re.findall(r"`([^`]+)`", first)}, first, owns))
    return rows


def test_readme_package_table_is_the_layers_and_names_real_modules():
    tree = ast.parse((REPO / "tests" / "test_layout.py").read_text())
    layers = next(ast.literal_eval(n.value) for n in tree.body if isinstance(n, ast.Assign)
                  and any(isinstance(t, ast.Name) and t.id == "LAYERS" for t in n.targets))
    rows = _readme_package_rows()
    assert [names for names, _, _ in rows] == layers
    wrong = []
    for names, first, owns in rows:
        for name in names:
            if not ((PKG / f"{name}.py").is_file() or (PKG / name / "__init__.py").is_file()):
                wrong.append(f"{name}: no such module")
        subs = [n.rstrip("/") for n in re.findall(r"`([^`]+/)`", first)]
        if not subs:
            continue
        named = set(re.findall(r"`([a-z_][a-z0-9_.]*)`", owns)) - {"reflearn", *subs}
        for n in named:      # each submodule the row names is one of its subpackages' modules
            parts = n.split(".")
            if parts[0] in subs and len(parts) == 2:
                ok = (PKG / parts[0] / f"{parts[1]}.py").is_file()
            else:
                ok = len(parts) == 1 and any((PKG / s / f"{n}.py").is_file() for s in subs)
            if not ok and (len(parts) == 1 or parts[0] in subs):
                wrong.append(f"{first}: `{n}` is no module of {subs}")
        for s in subs:       # and each module of its subpackages is named
            for f in sorted((PKG / s).glob("*.py")):
                if f.stem != "__init__" and f.stem not in named and f"{s}.{f.stem}" not in named:
                    wrong.append(f"{first}: {s}/{f.name} is not in README's table")
    assert not wrong, wrong


@pytest.mark.parametrize("dotted, ok", [("reflearn", True), ("reflearn.learn.rbfnn", True),
                                        ("reflearn.learn.rbfnn.RbfnnLearner", True), ("reflearn.fmu", False),
                                        ("reflearn.learn.rbfnn.NoSuchClass", False)])
def test_module_problem(dotted, ok):
    assert (module_problem(dotted) is None) == ok
