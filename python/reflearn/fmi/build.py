"""Build every FMU under ``fmus/`` into one output folder.

A model folder holds ``model.toml`` (interface and parameters), ``config.h`` (its state
struct) and ``model.c`` (physics). This module generates ``variables.h`` and the FMI 2 /
FMI 3 model descriptions from ``model.toml``, compiles the model with the shared FMI
plumbing in ``fmus/common`` (and the files of it that ``[model] common`` lists, e.g. the
piezo axis shared by PiezoStage and XYStage) against the FMI headers shipped in the fmpy wheel, and zips
each FMU with its sources so that ``fmpy compile`` can rebuild it elsewhere.
An FMU is rebuilt only when one of its inputs is newer than the archive.
"""
from __future__ import annotations

import datetime
import hashlib
import json
import math
import os
import shutil
import subprocess
import tempfile
import tomllib
import uuid
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import fmpy

from .. import profile
from ..results import atomic_output
from .description import START_VALUES, start_values_file
from .terminals import ICON, TERMINALS_XML, check_terminals, icon_png, terminals_xml

REPO_ROOT = Path(__file__).resolve().parents[3]
# In a checkout the FMUs build from fmus/ into build/; an installed package (`pip install .`)
# carries the sources and the FMUs and stepper built at install time in reflearn/_data (setup.py).
INSTALLED_DATA = Path(__file__).resolve().parents[1] / "_data"
INSTALLED = not (REPO_ROOT / "fmus" / "common").is_dir() and (INSTALLED_DATA / "fmus").is_dir()
_ROOT = INSTALLED_DATA if INSTALLED else REPO_ROOT
FMU_SOURCE_DIR = _ROOT / "fmus"
DEFAULT_OUT_DIR = _ROOT / "build" / "fmus"
COMMON_DIR = FMU_SOURCE_DIR / "common"
FMI_HEADERS = Path(fmpy.__file__).parent / "c-code"

GENERATION_TOOL = "reflearn build"     # the modelDescription's generationTool of the FMUs built here
COPYRIGHT = "Copyright the reflearn authors"
LICENSE = "MIT (the reflearn project's licence, pyproject.toml)"

CAUSALITIES = ["parameter", "input", "output", "independent"]
VARIABILITIES = ["constant", "fixed", "tunable", "discrete", "continuous"]
COMMON_SOURCES = {2: ["instance.c", "fmi2_api.c"], 3: ["instance.c", "fmi3_api.c"]}
COMMON_HEADERS = ["instance.h"]
PLATFORMS = {  # (fmi version, target) -> (binaries folder, compiler, suffix)
    (2, "linux64"): ("linux64", "gcc", ".so"),
    (3, "linux64"): ("x86_64-linux", "gcc", ".so"),
    (2, "win64"): ("win64", "x86_64-w64-mingw32-gcc", ".dll"),
    (3, "win64"): ("x86_64-windows", "x86_64-w64-mingw32-gcc", ".dll"),
}


def quoteattr(value: str) -> str:
    """xml.sax.saxutils.quoteattr, imported when first called: it imports urllib.request (~30 ms), which the
    FMU child (fmi.isolation and tools.probe load this module for the C stepper) never needs."""
    from xml.sax.saxutils import quoteattr as quote
    return quote(value)


# Every model is sampled at its Ts (fmus/common/instance.c do_step); said in each model description.
STEP_NOTE = ("Sampled at Ts with its own clock: a doStep of any h > 0 runs every sample whose time falls"
             " in (t, t+h]; the outputs are those of the last one.")

# The categories fmus/common logs under (instance.c logf_); fmi2SetDebugLogging turns logEvents on.
LOG_CATEGORIES = [("logEvents", "calls and what the model did (only with debug logging on)"),
                  ("logStatusError", "errors: the call returned fmi2Error / fmi3Error")]


def full_description(spec) -> str:
    return f"{spec.description.rstrip('.')}. {STEP_NOTE}"


class BuildError(RuntimeError):
    pass


@dataclass
class Variable:
    name: str
    vr: int
    causality: str
    variability: str
    type: str
    unit: str | None
    start: float | None
    min: float | None
    max: float | None
    description: str
    internal: str = ""   # the name model.c uses (a variant may rename)
    scale: float = 1.0   # exposed value = internal value * scale (a variant may change units)
    depends_on: list | None = None   # an output's inputs (None: all; []: none, no direct feedthrough)
    display_unit: str | None = None  # the unit a host shows the value in ([display_units]), e.g. um for m


@dataclass
class ModelSpec:
    folder: Path
    name: str
    description: str
    author: str
    version: str
    start_time: float
    stop_time: float
    step_size: float
    units: dict
    variables: list[Variable]
    guid: str
    extra_inputs: list = field(default_factory=list)
    common: list = field(default_factory=list)   # files of fmus/common this model uses beyond the FMI plumbing
    profile: dict | None = None   # [profile]: the plant's conventions (reflearn.profile), into resources/
    display_units: dict = field(default_factory=dict)   # [display_units]: name -> {unit, factor} (shown = factor x)
    terminals: dict = field(default_factory=dict)   # [terminals]: FMI 3 terminals (fmi.terminals)

    @property
    def sources(self) -> list[Path]:
        return [self.folder / "model.c", self.folder / "config.h", self.folder / "model.toml"] + self.extra_inputs


def _variable(path: Path, vr: int, v: dict, units: dict) -> Variable:
    """One [[variable]] of a model.toml, checked; value reference vr."""
    causality = v["causality"]
    if causality not in ("parameter", "input", "output"):
        raise BuildError(f"{path}: variable {v.get('name')}: causality {causality!r}")
    default_variability = {"parameter": "tunable", "input": "continuous", "output": "continuous"}
    vtype = v.get("type", "real")
    variability = v.get("variability", default_variability[causality])
    if vtype == "integer" and variability == "continuous":
        variability = "discrete"
    if vtype not in ("real", "integer", "string"):
        raise BuildError(f"{path}: variable {v.get('name')}: type {vtype!r}")
    if vtype == "string" and (causality != "parameter" or variability not in ("fixed", "tunable")):
        raise BuildError(f"{path}: variable {v['name']}: a string must be a fixed or tunable parameter")
    start = v.get("start")
    if causality != "output" and start is None:
        raise BuildError(f"{path}: variable {v['name']} needs a start value")
    depends_on = v.get("depends_on")
    if depends_on is not None and causality != "output":
        raise BuildError(f"{path}: variable {v['name']}: depends_on is for outputs")
    if not v.get("description"):
        raise BuildError(f"{path}: variable {v.get('name')}: no description")
    var = Variable(
        name=v["name"], vr=vr, causality=causality, variability=variability, type=vtype,
        unit=v.get("unit"), start=start, min=v.get("min"), max=v.get("max"),
        description=v.get("description", ""), internal=v["name"], depends_on=depends_on,
        display_unit=v.get("display_unit"))
    if var.unit and var.unit not in units:
        raise BuildError(f"{path}: variable {v['name']}: unit {v['unit']!r} is not in [units]")
    return var


def _check_display_units(path: Path, variables: list, units: dict, display_units: dict) -> None:
    """Each [display_units] entry names a unit of [units] and a finite factor; each variable's display_unit is one
    of those of its own unit."""
    for name, d in display_units.items():
        if not isinstance(d, dict) or d.get("unit") not in units or not isinstance(d.get("factor"), (int, float)) \
                or not math.isfinite(d["factor"]) or d["factor"] == 0:
            raise BuildError(f"{path}: [display_units] {name}: expected {{ unit = a unit of [units], factor = "
                             f"a finite non-zero number }}, got {d!r}")
    for v in variables:
        if v.display_unit and display_units.get(v.display_unit, {}).get("unit") != v.unit:
            raise BuildError(f"{path}: variable {v.name}: display_unit {v.display_unit!r} is not a display unit of "
                             f"its unit {v.unit!r} in [display_units]")


def load_spec(folder: Path) -> ModelSpec:
    """Read model.toml. A variant (`[model] base = "OTHER"`) reuses OTHER's sources and
    variables, renaming and rescaling those listed in its `[rename]` table."""
    path = folder / "model.toml"
    raw = path.read_bytes()
    data = tomllib.loads(raw.decode())
    model = data["model"]
    if "base" in model:
        base = load_spec(folder.parent / model["base"])
        for v in base.variables:
            r = data.get("rename", {}).get(v.internal)
            if r:
                sc = float(r.get("scale", 1.0))
                kept = v.display_unit if r.get("unit", v.unit) == v.unit else None   # a new unit: not its display
                v.name, v.unit, v.scale = r["name"], r.get("unit", v.unit), sc
                v.description = r.get("description", v.description)
                v.display_unit = r.get("display_unit", kept)
        for name, value in data.get("start", {}).items():   # variant start values
            match = [v for v in base.variables if v.internal == name]
            if not match:
                raise BuildError(f"{path}: [start] {name}: no such variable in {model['base']}")
            match[0].start = value
        units = {**base.units, **data.get("units", {})}
        display_units = {**base.display_units, **data.get("display_units", {})}
        for v in base.variables:
            if v.unit and v.unit not in units:
                raise BuildError(f"{path}: unit {v.unit!r} of {v.name} is not in [units]")
        _check_display_units(path, base.variables, units, display_units)
        terminals = {**base.terminals, **data.get("terminals", {})}
        check_terminals(path, terminals, base.variables)
        guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, hashlib.sha256(raw + base.guid.encode()).hexdigest())) + "}"
        return ModelSpec(folder=base.folder, name=model["name"], description=model.get("description", base.description),
                         author=base.author, version=base.version, start_time=base.start_time,
                         stop_time=base.stop_time, step_size=base.step_size, units=units,
                         variables=base.variables, guid=guid, extra_inputs=[path], common=base.common,
                         profile=_profile(path, {**(base.profile or {}), **data.get("profile", {})} or None),
                         display_units=display_units, terminals=terminals)
    for field_ in ("description", "author", "version"):
        if not model.get(field_):
            raise BuildError(f"{path}: [model] {field_} is missing")
    variables = [_variable(path, i, v, data["units"]) for i, v in enumerate(data["variable"], start=1)]
    _check_display_units(path, variables, data["units"], data.get("display_units", {}))
    check_terminals(path, data.get("terminals", {}), variables)
    names = {v.name: v for v in variables}
    for v in variables:
        for d in v.depends_on or []:
            if d not in names or names[d].causality != "input":
                raise BuildError(f"{path}: variable {v.name}: depends_on {d!r} is not an input")
    guid = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, hashlib.sha256(raw).hexdigest())) + "}"
    common = list(model.get("common", []))
    for name in common:
        if not (COMMON_DIR / name).is_file() or name in COMMON_SOURCES[2] + COMMON_SOURCES[3] + COMMON_HEADERS:
            raise BuildError(f"{path}: [model] common: {name!r} is not a model file of {COMMON_DIR}")
    return ModelSpec(folder=folder, name=model["name"], description=model.get("description", ""),
                     author=model.get("author", ""), version=model.get("version", "1.0"),
                     start_time=model.get("start_time", 0.0), stop_time=model["stop_time"],
                     step_size=model["step_size"], units=data["units"], variables=variables, guid=guid,
                     common=common, profile=_profile(path, data.get("profile")),
                     display_units=data.get("display_units", {}), terminals=data.get("terminals", {}))


def _profile(path: Path, table: dict | None) -> dict | None:
    """[profile] checked as reflearn.profile reads it, or None."""
    if table is None:
        return None
    try:
        return profile.from_dict(table, f"{path} [profile]").to_dict()
    except profile.ProfileError as e:
        raise BuildError(str(e)) from None


def _num(x: float) -> str:
    return repr(float(x)) if x is not None and not isinstance(x, str) else "0.0"


def _c_string(s) -> str:
    if not isinstance(s, str):
        return "NULL"
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def variables_header(spec: ModelSpec) -> str:
    lines = [
        "/* Generated by reflearn build from model.toml: do not edit. */",
        "#ifndef VARIABLES_H", "#define VARIABLES_H", '#include "config.h"',
        f'#define MODEL_IDENTIFIER_STRING "{spec.name}"',
        f'#define MODEL_GUID "{spec.guid}"',
        f"#define N_VARS {len(spec.variables) + 1}",
        "#define VR_TIME 0",
        "typedef enum { TYPE_REAL, TYPE_INT, TYPE_STRING } VarType;",
        "enum { " + ", ".join(f"CAUS_{c.upper()}" for c in CAUSALITIES) + " };",
        "enum { " + ", ".join(f"VAR_{c.upper()}" for c in VARIABILITIES) + " };",
        "static const char *const CAUSALITY_NAMES[] = { " + ", ".join(f'"{c}"' for c in CAUSALITIES) + " };",
        "static const char *const VARIABILITY_NAMES[] = { " + ", ".join(f'"{c}"' for c in VARIABILITIES) + " };",
        "typedef struct { const char *name; VarType type; int causality; int variability;"
        " double start, min, max, scale; const char *start_string; } VarInfo;  /* exposed = internal * scale */",
    ]
    for v in spec.variables:
        lines.append(f"#define VR_{v.internal} {v.vr}")
    lines.append("static const VarInfo VARIABLES[N_VARS] = {")
    lines.append('    { "time", TYPE_REAL, CAUS_INDEPENDENT, VAR_CONTINUOUS, 0.0, -1e300, 1e300, 1.0, NULL },')
    for v in spec.variables:
        lo = -1e300 if v.min is None else v.min
        hi = 1e300 if v.max is None else v.max
        ctype = {"integer": "TYPE_INT", "string": "TYPE_STRING"}.get(v.type, "TYPE_REAL")
        lines.append(f'    {{ "{v.name}", {ctype}, '
                     f"CAUS_{v.causality.upper()}, VAR_{v.variability.upper()}, "
                     f"{_num(v.start)}, {_num(lo * v.scale)}, {_num(hi * v.scale)}, {_num(v.scale)}, "
                     f"{_c_string(v.start) if v.type == 'string' else 'NULL'} }},")
    lines += ["};", "#endif", ""]
    return "\n".join(lines)


SECOND = {"s": [1.0, 0, 0, 1, 0, 0]}     # the unit of FMI 3's independent variable, where a model has none


def _unit_definitions(spec: ModelSpec, used: set[str]) -> list[str]:
    out = ["  <UnitDefinitions>"]
    for name, (factor, kg, m, s, a, rad) in {**SECOND, **spec.units}.items():
        if name not in used:
            continue
        attrs = " ".join(f'{k}="{v}"' for k, v in (("kg", kg), ("m", m), ("s", s), ("A", a), ("rad", rad)) if v)
        fac = f' factor="{factor!r}"' if factor != 1.0 else ""
        shown = "".join(f"<DisplayUnit name={quoteattr(d)} factor=\"{float(e['factor'])!r}\"/>"
                        for d, e in spec.display_units.items() if e["unit"] == name)
        out.append(f"    <Unit name={quoteattr(name)}><BaseUnit {attrs}{fac}/>{shown}</Unit>".replace(
            "<BaseUnit />", "<BaseUnit/>"))
    out.append("  </UnitDefinitions>")
    return out


def _exposed(v: Variable, key: str):
    val = getattr(v, key)
    if v.type == "string":
        return None
    return None if val is None else val * v.scale


def _initial(v: Variable) -> str:
    return ' initial="exact"' if v.causality == "parameter" else ""


def _value_attributes(v, tag: str, real_tag: str, int_tag: str) -> str:
    """unit (reals only), min, max and start of a variable as XML attributes; a string's start is
    written by the caller (FMI 2 and FMI 3 put it in different places)."""
    attrs = f" unit={quoteattr(v.unit)}" if v.unit and tag == real_tag else ""
    if v.display_unit and tag == real_tag:
        attrs += f" displayUnit={quoteattr(v.display_unit)}"
    for key in ("min", "max", "start"):
        val = _exposed(v, key)
        if val is not None:
            attrs += f' {key}="{int(val) if tag == int_tag else repr(float(val))}"'
    return attrs


def _log_categories() -> list[str]:
    return (["  <LogCategories>"] + [f"    <Category name={quoteattr(n)} description={quoteattr(d)}/>" for n, d in LOG_CATEGORIES]
            + ["  </LogCategories>"])


def _initial_knowns(spec: ModelSpec, output: Variable) -> list[str]:
    """What an output's initial value depends on (its InitialUnknown's dependencies): the inputs it depends
    on and every parameter. Without the attribute FMI reads "depends on every input", and a host reports an
    algebraic loop for a learner wired to a stage although neither passes its input through."""
    return [*(output.depends_on or []), *(v.name for v in spec.variables if v.causality == "parameter")]


def _model_structure(spec: ModelSpec, outputs: list, fmi_version: int, ref: dict) -> list[str]:
    """<ModelStructure>: each output and its initial value with their dependencies (`ref`: a variable's index in
    FMI 2, its value reference in FMI 3); an output without depends_on is left to depend on everything."""
    def deps(v, names):
        return "" if v.depends_on is None else f' dependencies="{" ".join(str(ref[d]) for d in names)}"'
    if fmi_version == 2:
        return ["  <ModelStructure>",
                "    <Outputs>" + "".join(f'<Unknown index="{ref[v.name]}"{deps(v, v.depends_on)}/>'
                                          for v in outputs) + "</Outputs>",
                "    <InitialUnknowns>" + "".join(f'<Unknown index="{ref[v.name]}"{deps(v, _initial_knowns(spec, v))}/>'
                                                  for v in outputs) + "</InitialUnknowns>",
                "  </ModelStructure>"]
    return (["  <ModelStructure>"] + [f'    <Output valueReference="{v.vr}"{deps(v, v.depends_on)}/>' for v in outputs]
            + [f'    <InitialUnknown valueReference="{v.vr}"{deps(v, _initial_knowns(spec, v))}/>' for v in outputs]
            + ["  </ModelStructure>"])


def _generation_time() -> str:
    """generationDateAndTime from SOURCE_DATE_EPOCH (the reproducible-builds convention) where it is set; none
    otherwise, so that building the same sources twice gives the same bytes."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "")
    if not epoch.isdigit():
        return ""
    stamp = datetime.datetime.fromtimestamp(int(epoch), datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    return f'generationDateAndTime="{stamp}" '


def model_description(spec: ModelSpec, fmi_version: int, source_files: list[str]) -> str:
    used = {v.unit for v in spec.variables if v.unit}
    outputs = [v for v in spec.variables if v.causality == "output"]
    head = (f'<?xml version="1.0" encoding="UTF-8"?>\n<fmiModelDescription fmiVersion="{fmi_version}.0" '
            f"modelName={quoteattr(spec.name)} description={quoteattr(full_description(spec))} "
            f"author={quoteattr(spec.author)} version={quoteattr(spec.version)} generationTool={quoteattr(GENERATION_TOOL)} "
            f"copyright={quoteattr(COPYRIGHT)} license={quoteattr(LICENSE)} {_generation_time()}")
    if fmi_version == 2:
        lines = [head + f'guid="{spec.guid}" variableNamingConvention="structured" numberOfEventIndicators="0">']
        lines.append(f'  <CoSimulation modelIdentifier="{spec.name}" canHandleVariableCommunicationStepSize="true" '
                     'canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="true" '
                     'canBeInstantiatedOnlyOncePerProcess="false">')
        lines.append("    <SourceFiles>")
        lines += [f'      <File name="{f}"/>' for f in source_files]
        lines.append("    </SourceFiles>")
        lines.append("  </CoSimulation>")
        lines += _unit_definitions(spec, used) + _log_categories()
        lines.append(f'  <DefaultExperiment startTime="{spec.start_time}" stopTime="{spec.stop_time}" stepSize="{spec.step_size}"/>')
        lines.append("  <ModelVariables>")
        index = {}
        for i, v in enumerate(spec.variables, start=1):
            index[v.name] = i
            tag = {"integer": "Integer", "string": "String"}.get(v.type, "Real")
            attrs = (f" start={quoteattr(v.start)}" if tag == "String" else "") + _value_attributes(v, tag, "Real", "Integer")
            lines.append(f'    <ScalarVariable name="{v.name}" valueReference="{v.vr}" causality="{v.causality}" '
                         f'variability="{v.variability}"{_initial(v)} description={quoteattr(v.description)}>'
                         f"<{tag}{attrs}/></ScalarVariable>")
        lines.append("  </ModelVariables>")
        lines += _model_structure(spec, outputs, 2, index)
    else:
        lines = [head + f'instantiationToken="{spec.guid}" variableNamingConvention="structured">']
        lines.append(f'  <CoSimulation modelIdentifier="{spec.name}" canHandleVariableCommunicationStepSize="true" '
                     'canGetAndSetFMUState="true" canSerializeFMUState="true" hasEventMode="false" '
                     f'fixedInternalStepSize="{spec.step_size}"/>')
        lines += _unit_definitions(spec, used | {"s"}) + _log_categories()
        lines.append(f'  <DefaultExperiment startTime="{spec.start_time}" stopTime="{spec.stop_time}" stepSize="{spec.step_size}"/>')
        lines.append("  <ModelVariables>")
        lines.append('    <Float64 name="time" valueReference="0" causality="independent" variability="continuous" '
                     'description="Simulation time" unit="s"/>')
        for v in spec.variables:
            tag = {"integer": "Int32", "string": "String"}.get(v.type, "Float64")
            attrs = _value_attributes(v, tag, "Float64", "Int32")
            head3 = (f'    <{tag} name="{v.name}" valueReference="{v.vr}" causality="{v.causality}" '
                     f'variability="{v.variability}"{_initial(v)} description={quoteattr(v.description)}{attrs}')
            lines.append(head3 + (f"><Start value={quoteattr(v.start)}/></{tag}>" if tag == "String" else "/>"))
        lines.append("  </ModelVariables>")
        lines += _model_structure(spec, outputs, 3, {v.name: v.vr for v in spec.variables})
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


def documentation_html(spec: ModelSpec) -> str:
    """documentation/index.html, the entry point the FMI standard names: the model's description,
    its variables with units and ranges, and its README (also shipped as index.md)."""
    from html import escape
    rows = "".join(f"<tr><td>{escape(v.name)}</td><td>{v.causality}</td><td>{escape(v.unit or '')}</td>"
                   f"<td>{escape(str(_exposed(v, 'start') if v.type != 'string' else v.start))}</td>"
                   f"<td>{escape(str(_exposed(v, 'min')))} .. {escape(str(_exposed(v, 'max')))}</td>"
                   f"<td>{escape(v.description)}</td></tr>\n" for v in spec.variables)
    readme = spec.folder / "README.md"
    text = f"<h2>README</h2>\n<pre>{escape(readme.read_text())}</pre>\n" if readme.exists() else ""
    return (f'<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>{escape(spec.name)}</title></head><body>\n'
            f"<h1>{escape(spec.name)} {escape(spec.version)}</h1>\n<p>{escape(full_description(spec))}</p>\n"
            "<table><tr><th>name</th><th>causality</th><th>unit</th><th>start</th><th>range</th><th>description</th></tr>\n"
            f"{rows}</table>\n{text}</body></html>\n")


def build_description(spec: ModelSpec, source_files: list[str]) -> str:
    files = "\n".join(f'      <SourceFile name="{f}"/>' for f in source_files)
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{spec.name}">\n    <SourceFileSet language="C99">\n'
            f"{files}\n    </SourceFileSet>\n  </BuildConfiguration>\n</fmiBuildDescription>\n")


def have_cross_compiler() -> bool:
    return shutil.which(PLATFORMS[(2, "win64")][1]) is not None


def fmu_path(name: str, fmi_version: int, out_dir: Path = DEFAULT_OUT_DIR) -> Path:
    return Path(out_dir) / f"{name}_fmi{fmi_version}.fmu"


def _compile(sources: list[Path], include_dirs: list[Path], compiler: str, output: Path) -> None:
    # Only the FMI functions are exported (hidden by default, the FMI headers mark theirs);
    # reproducible: no debug info, no build paths, no PE timestamp.
    cmd = [compiler, "-shared", "-O2", "-std=c99", "-D_DEFAULT_SOURCE", "-Wall", "-s", "-fvisibility=hidden",
           f"-ffile-prefix-map={Path(sources[0]).parent}=."]
    if compiler == "gcc":
        cmd += ["-fPIC"]
    else:  # mingw: static runtime so the DLL needs nothing beside it
        cmd += ["-static-libgcc", "-DFMI3_Export=__declspec(dllexport)", "-Wl,--no-insert-timestamp",
                "-Wl,--disable-auto-image-base"]   # its auto base hashes the (temporary) output path
    cmd += [f"-I{d}" for d in include_dirs] + [str(s) for s in sources] + ["-o", str(output), "-lm"]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise BuildError(f"compiling {output.name} with {compiler} failed:\n{result.stderr}")


def build_fmu(spec: ModelSpec, fmi_version: int, out_dir: Path, targets: list[str]) -> Path:
    out = fmu_path(spec.name, fmi_version, out_dir)
    with tempfile.TemporaryDirectory() as tmp:
        stage = Path(tmp) / "fmu"
        src = stage / "sources"
        src.mkdir(parents=True)
        (src / "variables.h").write_text(variables_header(spec))
        for f in ("model.c", "config.h"):
            shutil.copy(spec.folder / f, src / f)
        for f in COMMON_SOURCES[fmi_version] + COMMON_HEADERS + spec.common:
            shutil.copy(COMMON_DIR / f, src / f)
        c_files = ["model.c"] + COMMON_SOURCES[fmi_version] + [f for f in spec.common if f.endswith(".c")]
        (stage / "modelDescription.xml").write_text(model_description(spec, fmi_version, c_files))
        if fmi_version == 3:
            (src / "buildDescription.xml").write_text(build_description(spec, c_files))
            if spec.terminals:       # FMI 3's terminals and the icon (FMI 2 has neither)
                (stage / TERMINALS_XML).parent.mkdir()
                (stage / TERMINALS_XML).write_text(terminals_xml(spec.terminals, spec.variables))
                (stage / ICON).write_bytes(icon_png())
        (stage / "documentation").mkdir()
        (stage / "documentation" / "index.html").write_text(documentation_html(spec))
        if spec.profile is not None:
            (stage / "resources").mkdir()
            (stage / profile.RESOURCE).write_text(json.dumps(spec.profile, indent=1, sort_keys=True) + "\n")
        readme = spec.folder / "README.md"
        if readme.exists():
            shutil.copy(readme, stage / "documentation" / "index.md")
        for target in targets:
            folder, compiler, suffix = PLATFORMS[(fmi_version, target)]
            bindir = stage / "binaries" / folder
            bindir.mkdir(parents=True)
            _compile([src / f for f in c_files], [src, FMI_HEADERS], compiler, bindir / (spec.name + suffix))
        with atomic_output(out) as partial, zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            for p in sorted(stage.rglob("*")):
                if p.is_file():   # fixed timestamps: the same sources give the same bytes (and sha256)
                    info = zipfile.ZipInfo(p.relative_to(stage).as_posix(), date_time=(1980, 1, 1, 0, 0, 0))
                    info.external_attr = 0o644 << 16
                    z.writestr(info, p.read_bytes(), zipfile.ZIP_DEFLATED)
    return out


def build_folder(folder: Path, out_dir: Path, fmi_versions=(2, 3)) -> list[Path]:
    """Build one model folder (anywhere, e.g. a test's) for linux64; returns the FMUs."""
    spec = load_spec(Path(folder))
    return [build_fmu(spec, v, Path(out_dir), ["linux64"]) for v in fmi_versions]


def model_folders(root: Path = FMU_SOURCE_DIR) -> list[Path]:
    return sorted(p.parent for p in root.glob("*/model.toml"))


def _inputs(spec: ModelSpec) -> list[Path]:
    common = COMMON_SOURCES[2] + COMMON_SOURCES[3] + COMMON_HEADERS + spec.common
    return spec.sources + [spec.folder / "README.md"] + [COMMON_DIR / f for f in common] + [
        Path(__file__), Path(__file__).with_name("terminals.py")]


def build_all(out_dir: Path = DEFAULT_OUT_DIR, force: bool = False, log=print, win64: bool | None = None,
              stepper_lib: Path | None = None) -> list[Path]:
    """Build every model folder into FMI 2 and FMI 3 FMUs; returns the FMU paths.
    An installed package's FMUs (built at install time) are used as they are unless forced."""
    if INSTALLED and not force and Path(out_dir) == DEFAULT_OUT_DIR:
        return sorted(Path(out_dir).glob("*.fmu"))
    if win64 is None:
        win64 = have_cross_compiler()
    targets = ["linux64"] + (["win64"] if win64 else [])
    if not win64:
        log("reflearn build: x86_64-w64-mingw32-gcc not found: skipping the win64 binaries "
            "(apt-get install gcc-mingw-w64-x86-64 to add them)")
    build_stepper(force=force, log=log, lib=stepper_lib or STEPPER_LIB)
    built = []
    for folder in model_folders():
        spec = load_spec(folder)
        newest = max(p.stat().st_mtime for p in _inputs(spec) if p.exists())
        for version in (2, 3):
            out = fmu_path(spec.name, version, out_dir)
            if not force and out.exists() and out.stat().st_mtime >= newest and _has_targets(out, version, targets):
                log(f"{out.name}: up to date")
            else:
                build_fmu(spec, version, out_dir, targets)
                log(f"{out.name}: built ({', '.join(targets)})")
            built.append(out)
    return built


def _has_targets(fmu: Path, version: int, targets: list[str]) -> bool:
    with zipfile.ZipFile(fmu) as z:
        names = set(z.namelist())
    return all(any(n.startswith(f"binaries/{PLATFORMS[(version, t)][0]}/") for n in names) for t in targets)


STEPPER_SOURCE = Path(__file__).parent / "c" / "stepper.c"
STEPPER_LIB = _ROOT / "build" / "lib" / "libreflearn_stepper.so"


def build_stepper(force: bool = False, log=print, lib: Path = STEPPER_LIB) -> Path | None:
    """The master's C inner loop (reflearn/c/stepper.c) as a shared library; None without gcc."""
    if lib.exists() and (INSTALLED or lib.stat().st_mtime >= STEPPER_SOURCE.stat().st_mtime) and not force:
        return lib
    if shutil.which("gcc") is None:
        log("reflearn build: gcc not found: no C stepper, so the master cannot step FMUs")
        return None
    with atomic_output(lib) as tmp:
        _compile([STEPPER_SOURCE], [], "gcc", tmp)
    log(f"{lib.name}: built")
    return lib


def bundled_fmu(name: str = "PiezoStage", fmi_version: int = 2) -> Path:
    """Path of a bundled FMU, building it first if it is missing or stale."""
    build_all(log=lambda *_: None)
    return fmu_path(name, fmi_version)


def repack(fmu: Path, out: Path, resources: dict[str, bytes], edit_description=None) -> Path:
    """Copy a built FMU to `out`, adding (or replacing) files under resources/.

    edit_description: optional function modelDescription.xml text -> text (e.g. the
    DefaultExperiment of the data put in the resources). Written atomically."""
    out = Path(out)
    added = {f"resources/{name}": data for name, data in resources.items()}
    with zipfile.ZipFile(fmu) as src:
        xml = src.read("modelDescription.xml").decode()
        if edit_description is not None:
            xml = edit_description(xml)
            if ET.fromstring(xml).get("generationTool") == GENERATION_TOOL:
                # our binaries apply the edited start values themselves (a vendor's would not read the file)
                added[f"resources/{START_VALUES}"] = start_values_file(xml, f"{out.name}: modelDescription.xml")
        stamp = src.getinfo("modelDescription.xml").date_time
        with atomic_output(out) as partial, zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                if info.filename in added:
                    continue
                data = xml.encode() if info.filename == "modelDescription.xml" else src.read(info.filename)
                dst.writestr(info, data)
            for name, data in added.items():     # dated as the template: the same export, the same bytes
                dst.writestr(zip_entry(name, stamp), data)
    return out


def zip_entry(name: str, date_time: tuple = (1980, 1, 1, 0, 0, 0)) -> zipfile.ZipInfo:
    """An archive member with a fixed date and mode 0644 (not the time and umask of the export): an export
    made again from the same run is the same bytes."""
    info = zipfile.ZipInfo(name, date_time)
    info.external_attr = 0o644 << 16
    info.compress_type = zipfile.ZIP_DEFLATED
    return info
