"""Plant profiles (reflearn.profile): a stage's conventions come from the stage, not from reflearn's code.
The bundled FMUs carry theirs (model.toml [profile] -> resources/reflearn-profile.json); a vendor's FMU
gets one from [plant.profile]; no bundled stage's parameter name is written anywhere in the package."""
import ast
import json
import re
import tomllib
import zipfile
from pathlib import Path

import pytest

from reflearn import profile, scenario
from reflearn.master import run_scenario
from reflearn.scenario import ScenarioError

REPO = Path(__file__).resolve().parents[1]
PKG = REPO / "python" / "reflearn"
STAGES = ("PiezoStage", "XYStage")


def _profile_names(stage: str) -> set[str]:
    """The FMU parameter names a bundled stage's profile declares."""
    table = tomllib.loads((REPO / "fmus" / stage / "model.toml").read_text())["profile"]
    return {table["noise_seed_parameter"], *table["noise_rms_parameters"].values(), *table["open_loop_parameters"]}


def _mentions(source: str, names: set[str]) -> list[tuple[int, str]]:
    """(line, text) of each string constant (f-string parts included, docstrings not) that names one of
    `names`: an identifier that is one or starts with one (f"noise_rms_{a}"), or, for a name with an
    underscore (no English word), any text with it as a word ("the noise_rms parameter")."""
    tree = ast.parse(source)
    docs = {id(n.body[0].value) for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef)) and n.body
            and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    compound = sorted(n for n in names if "_" in n)
    word = re.compile(r"(?<![A-Za-z0-9_])(" + "|".join(map(re.escape, compound)) + r")(?![A-Za-z0-9_])")

    def names_one(text: str) -> bool:
        if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", text) and any(text.startswith(n) for n in names):
            return True
        return bool(compound) and bool(word.search(text))
    return [(n.lineno, n.value) for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)
            and id(n) not in docs and names_one(n.value)]


def test_no_bundled_stage_parameter_name_outside_fmus_and_the_profiles():
    names = set().union(*(_profile_names(s) for s in STAGES))
    assert {"noise_seed", "noise_rms", "noise_rms_x", "controller"} <= names
    found = [f"{p.relative_to(PKG)}:{line} {text!r}" for p in sorted(PKG.rglob("*.py")) if p.name != "profile.py"
             for line, text in _mentions(p.read_text(), names)]      # profile.py: the profile's own key names
    assert not found, found


def test_the_check_finds_a_planted_name():
    names = _profile_names("XYStage") | _profile_names("PiezoStage")
    assert _mentions('def f(a):\n    """noise_rms: the docs may say it"""\n    return p[f"noise_rms_{a}"]\n', names) == \
        [(3, "noise_rms_")]
    assert _mentions('seed = parameters["noise_seed"]\n', names) == [(1, "noise_seed")]


def test_the_bundled_fmus_carry_their_profiles(fmus):
    from reflearn.fmi import build as fmubuild
    xy = profile.read(fmubuild.bundled_fmu("XYStage", 2))
    assert xy.axes == ("x", "y") and xy.noise_rms == {"x": "noise_rms_x", "y": "noise_rms_y"}
    assert xy.limits["stroke_y"] == (-10.0, 110.0) and xy.rest_position == (0.0, 0.0)
    vendor = profile.read(fmubuild.bundled_fmu("VendorStage", 2))      # a variant inherits its base's
    assert vendor == profile.read(fmus[2]) and vendor.open_loop_parameters == {"controller": 3}


def _without_profile(fmu: Path, out: Path) -> Path:
    """A copy of a bundled FMU with no profile: as a vendor would ship it."""
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if info.filename != profile.RESOURCE:
                dst.writestr(info, src.read(info))
    return out


RUN = """
[run]
name = "prof"
iterations = 2
out = "{out}"
[plant]
fmu = "{fmu}"
isolate = "off"
{profile}
[trajectory]
duration = 0.3
"""


def _noise_run(tmp_path, fmu, table=""):
    path = tmp_path / "s.toml"
    path.write_text(RUN.format(out=tmp_path / "run", fmu=fmu, profile=table))
    root = run_scenario(scenario.load(path), file=path, quiet=True)
    m = json.loads((root / "metrics.json").read_text())
    return m["noise_floor_rms"], [it["e_rms"] for it in m["methods"]["PID"]["iterations"]]


def test_a_vendor_fmu_gets_its_profile_from_the_scenario(fmus, tmp_path):
    bare = _without_profile(fmus[2], tmp_path / "Bare.fmu")
    floor, e = _noise_run(tmp_path, bare)
    assert floor is None and e[0] == e[1]          # no noise parameter known: the same noise every iteration
    floor, e = _noise_run(tmp_path, bare, '[plant.profile]\nnoise_seed_parameter = "noise_seed"\nnoise_rms_parameters = { x = "noise_rms" }')
    assert floor == pytest.approx(0.002) and e[0] != e[1]        # the FMU's start value; fresh noise each time
    with_profile, e_bundled = _noise_run(tmp_path, fmus[2])
    assert with_profile == floor and e_bundled == e


def test_a_bad_profile_is_refused_naming_the_key(fmus, tmp_path):
    bare = _without_profile(fmus[2], tmp_path / "Bare.fmu")
    with pytest.raises(ScenarioError, match=r"plant\.profile\.noise_sed: unknown key"):
        _noise_run(tmp_path, bare, '[plant.profile]\nnoise_sed = "noise_seed"')
    with pytest.raises(ScenarioError, match=r"plant\.profile: .*limits\.stroke_x: expected \[low, high\]"):
        _noise_run(tmp_path, bare, '[plant.profile]\nlimits = { stroke_x = [5.0, 1.0] }')


def test_a_scan_on_a_single_axis_stage_is_refused_naming_its_axes(fmus, tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(RUN.format(out=tmp_path / "run", fmu=fmus[2], profile="").replace("duration = 0.3", 'kind = "raster"'))
    with pytest.raises(ScenarioError, match=r"trajectory\.kind: PiezoStage_fmi2\.fmu moves axis x"):
        run_scenario(scenario.load(path), file=path, quiet=True)
