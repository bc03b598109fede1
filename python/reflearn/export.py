"""Hand a finished run to other tools: the learned reference x_r (with u_ff) as CSV, as a
MATLAB .mat file or as a reference-player FMU, and the replayed closed loop (player FMU
connected to the run's plant FMU) as an SSP 1.0 archive or an OSP system structure; and a
trained DNN generator (a model folder) as a self-contained C FMU (fmus/DnnGenerator).

The run folder is read as data only (JSON, CSV, numpy files without pickles). The
reference exported is the kept one (metrics.json: methods[NAME].final_iteration) unless
an iteration is asked for; the method is the one with the lowest kept e_rms unless named.

Units everywhere: time in s, x_r in um, u_ff in V (the master's signal units).
"""
from __future__ import annotations

import json
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from . import fmubuild
from .results import safe_name

UNITS = {"time": "s", "x_r": "um", "u_ff": "V"}
PLAYER = "ReferencePlayer"
TABLE = "reference.csv"          # the player's table under resources/ (fmus/ReferencePlayer/model.c)
GENERATOR = "DnnGenerator"
WEIGHTS = "weights.bin"          # the generator's network under resources/ (fmus/DnnGenerator/README.md)
SYSTEM_KINDS = ("ssp", "osp")
REFERENCE_FORMATS = ("csv", "mat", "fmu")


class ExportError(RuntimeError):
    """A run folder that cannot be exported: the message names the file."""


@dataclass
class Kept:
    """One method's reference at one iteration, with what is needed to replay it."""
    run_dir: Path
    method: str
    iteration: int
    final_iteration: int
    t: np.ndarray
    x_r: np.ndarray
    u_ff: np.ndarray
    x_d: np.ndarray | None
    e_rms: float                  # of this iteration, as the run measured it [um]
    step: float                   # [s]
    plant: dict                   # the scenario's [plant] as resolved
    parameters: dict = field(default_factory=dict)   # plant parameters of this iteration (noise seed included)
    source: Path | None = None    # the file the reference was read from


# ---- reading the run folder ----

def _read_json(path: Path) -> dict:
    if not path.exists():
        raise ExportError(f"{path}: not found (is {path.parent} a finished reflearn run folder?)")
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ExportError(f"{path}: cannot be read as JSON: {e}") from None


def _read_columns(path: Path) -> dict[str, np.ndarray]:
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                return {k: np.asarray(z[k], dtype=float) for k in z.files}
        data = np.genfromtxt(path, delimiter=",", names=True)
        return {n: np.atleast_1d(np.asarray(data[n], dtype=float)) for n in data.dtype.names}
    except (OSError, ValueError, TypeError) as e:
        raise ExportError(f"{path}: cannot be read as signals: {e}") from None


def _choose_method(metrics: dict, method: str | None, path: Path) -> str:
    methods = metrics.get("methods") or {}
    kept = {n: e for n, e in methods.items() if e.get("final_iteration") and e.get("iterations")}
    if method is not None:
        if method not in methods:
            raise ExportError(f"{path}: no method {method!r} (methods: {', '.join(methods) or 'none'})")
        if method not in kept:
            raise ExportError(f"{path}: method {method!r} finished no iteration")
        return method
    if not kept:
        raise ExportError(f"{path}: no method finished an iteration")
    return min(kept, key=lambda n: kept[n]["iterations"][kept[n]["final_iteration"] - 1]["e_rms"])


def load_reference(run_dir: str | Path, iteration: int | None = None, method: str | None = None) -> Kept:
    """The reference of `method` (default: lowest kept e_rms) at `iteration` (default: kept)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ExportError(f"{run_dir}: not a folder")
    mpath = run_dir / "metrics.json"
    metrics = _read_json(mpath)
    scenario = _read_json(run_dir / "scenario.json")
    name = _choose_method(metrics, method, mpath)
    entry = metrics["methods"][name]
    final = int(entry["final_iteration"])
    j = final if iteration is None else int(iteration)
    if not 1 <= j <= len(entry["iterations"]):
        raise ExportError(f"{mpath}: method {name!r} has iterations 1..{len(entry['iterations'])}, not {j}")
    folder = run_dir / safe_name(name)
    candidates = [folder / f"iter_{j:03d}.csv", folder / f"iter_{j:03d}.npz"]
    if j == final:
        candidates.append(folder / "final_reference.csv")
    source = next((p for p in candidates if p.exists()), None)
    if source is None:
        raise ExportError(f"{candidates[0]}: not found (nor {', '.join(p.name for p in candidates[1:])})")
    cols = _read_columns(source)
    for c in ("time", "x_r"):
        if c not in cols:
            raise ExportError(f"{source}: no column {c!r} (columns: {', '.join(cols)})")
    t = cols["time"]
    u_ff = cols.get("u_ff", np.zeros_like(t))
    if len(t) < 2 or not (len(cols["x_r"]) == len(u_ff) == len(t)) or not np.all(np.isfinite(cols["x_r"])):
        raise ExportError(f"{source}: needs at least two rows of finite time, x_r, u_ff")
    step = float(metrics.get("step") or np.median(np.diff(t)))
    if np.max(np.abs(np.diff(t) - step)) > 1e-6 * step + 1e-12 * np.max(np.abs(t)):
        raise ExportError(f"{source}: the time column is not uniformly spaced at {step:g} s")
    methods = {m["name"]: m for m in scenario.get("method", [])}
    if "plant" not in scenario or name not in methods:
        raise ExportError(f"{run_dir / 'scenario.json'}: no [plant] or no method {name!r}")
    plant = scenario["plant"]
    params = {**plant.get("parameters", {}), **methods[name].get("parameters", {})}
    return Kept(run_dir, name, j, final, t, cols["x_r"], u_ff, cols.get("x_d"),
                float(entry["iterations"][j - 1]["e_rms"]), step, plant,
                _replay_parameters(plant, params, scenario.get("run", {}), j), source)


def _replay_parameters(plant: dict, params: dict, run: dict, j: int) -> dict:
    """The plant's parameters in iteration j, with the master's noise seed (base + j - 1)."""
    md = _plant_description(plant)
    variables = {v.name: v for v in md.modelVariables}
    out = dict(params)
    if run.get("fresh_noise", True) and "noise_seed" in variables:
        start = variables["noise_seed"].start
        base = int(float(params.get("noise_seed", start if start is not None else 1)))
        out["noise_seed"] = base + j - 1
    return out


# ---- the plant the run used ----

def plant_fmu(plant: dict, fmi_version: int | None = None) -> Path:
    """The run's plant FMU; a bundled plant in the FMI version asked for."""
    from .master import resolve_fmu
    spec = plant["fmu"]
    if spec.startswith("bundled:"):
        return resolve_fmu(spec, fmi_version or plant.get("fmi_version", 2))
    path = Path(spec)
    if not path.exists():
        raise ExportError(f"the run's plant FMU {path} is not found")
    return path


def _plant_description(plant: dict):
    from fmpy import read_model_description
    return read_model_description(str(plant_fmu(plant)), validate=False)


# ---- CSV and .mat ----

def write_csv(kept: Kept, out: Path) -> Path:
    """time,x_r,u_ff (the plant's input names), then a '#' comment line with the units, then
    the rows with 17 significant digits (exact float64). numpy.genfromtxt(names=True) reads it
    (and its result is an fmpy.simulate_fmu input as it stands), pandas with comment="#"."""
    lines = ["time,x_r,u_ff",
             f"# time [s], x_r [um], u_ff [V]; reflearn export of {kept.run_dir.name}, method "
             f"{kept.method}, iteration {kept.iteration}, sample time {kept.step!r} s, sample and hold"]
    lines += [f"{a!r},{b!r},{c!r}" for a, b, c in zip(kept.t.tolist(), kept.x_r.tolist(), kept.u_ff.tolist())]
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    return out


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read back what write_csv wrote (columns time, x_r, u_ff)."""
    return _read_columns(Path(path))


def write_mat(kept: Kept, out: Path) -> Path:
    """MATLAB: column vectors time [s], x_r [um], u_ff [V]; Ts [s]; `reference` = [time x_r u_ff]
    for a From Workspace block; `units` and `info` structs saying what is what."""
    from scipy.io import savemat
    col = lambda a: np.asarray(a, dtype=float).reshape(-1, 1)
    data = {
        "time": col(kept.t), "x_r": col(kept.x_r), "u_ff": col(kept.u_ff), "Ts": float(kept.step),
        "reference": np.column_stack([kept.t, kept.x_r, kept.u_ff]).astype(float),
        "units": {"time": "s", "x_r": "um", "u_ff": "V", "Ts": "s", "reference": "[s, um, V]"},
        "info": {"run": kept.run_dir.name, "method": kept.method, "iteration": kept.iteration,
                 "final_iteration": kept.final_iteration, "e_rms_um": kept.e_rms,
                 "hold": "sample and hold: x_r(t) = x_r(k) for t_k <= t < t_k+1"},
    }
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    savemat(out, data, do_compression=True, oned_as="column")
    return out


# ---- the reference-player FMU ----

def _default_experiment(kept: Kept, fmi_version: int):
    def edit(xml: str) -> str:
        xml = re.sub(r"<DefaultExperiment [^>]*/>", f'<DefaultExperiment startTime="{float(kept.t[0])!r}" '
                     f'stopTime="{float(kept.t[-1])!r}" stepSize="{kept.step!r}"/>', xml)
        if fmi_version == 3:
            xml = re.sub(r'fixedInternalStepSize="[^"]*"', f'fixedInternalStepSize="{kept.step!r}"', xml)
        return xml
    return edit


def player_fmu(kept: Kept, out: Path, fmi_version: int = 2) -> Path:
    """The built ReferencePlayer FMU with this reference as its table (resources/reference.csv)
    and a DefaultExperiment that spans it."""
    fmubuild.build_all(log=lambda *_: None)
    template = fmubuild.fmu_path(PLAYER, fmi_version)
    table = Path(out).with_name(Path(out).name + ".table.tmp")
    try:
        write_csv(kept, table)
        data = table.read_bytes()
    finally:
        table.unlink(missing_ok=True)
    return fmubuild.repack(template, out, {TABLE: data}, _default_experiment(kept, fmi_version))


def _default_out(kept: Kept, suffix: str) -> Path:
    return kept.run_dir / "export" / f"{safe_name(kept.method)}_iter_{kept.iteration:03d}{suffix}"


def export_reference(run_dir, fmt: str, out=None, iteration: int | None = None, method: str | None = None,
                     fmi_version: int = 2) -> Path:
    """Write the reference as fmt = "csv", "mat" or "fmu"; returns the file written.
    Default out: RUN_DIR/export/<method>_iter_NNN.{csv,mat} or _fmi<V>.fmu."""
    if fmt not in REFERENCE_FORMATS:
        raise ExportError(f"reference format {fmt!r}: expected one of {', '.join(REFERENCE_FORMATS)}")
    kept = load_reference(run_dir, iteration, method)
    suffix = {"csv": ".csv", "mat": ".mat", "fmu": f"_fmi{fmi_version}.fmu"}[fmt]
    out = Path(out) if out else _default_out(kept, suffix)
    if fmt == "csv":
        return write_csv(kept, out)
    if fmt == "mat":
        return write_mat(kept, out)
    return player_fmu(kept, out, fmi_version)


# ---- the DNN generator as a C FMU ----

WEIGHTS_MAGIC = b"RLDNNGEN"
WEIGHTS_VERSION = 1


@dataclass
class Network:
    """The generator's network as data: x_r = f[0] + y_scale * MLP((f - mean) / std)."""
    sample_time: float            # [s]
    mean: np.ndarray              # (27,)
    std: np.ndarray               # (27,)
    y_scale: float                # [um]
    layers: list                  # [(W (n_out, n_in), b (n_out,))], tanh after all but the last


def weights_bytes(net: Network) -> bytes:
    """resources/weights.bin: the little-endian layout of fmus/DnnGenerator/README.md."""
    sizes = [len(net.mean)] + [len(b) for _, b in net.layers]
    head = WEIGHTS_MAGIC + np.array([WEIGHTS_VERSION, len(net.layers), *sizes], "<u4").tobytes()
    head += b"\0" * (-len(head) % 8)
    parts = [[net.sample_time], net.mean, net.std, [net.y_scale]]
    for W, b in net.layers:
        parts += [np.asarray(W).reshape(-1), b]
    return head + np.concatenate([np.asarray(p, "<f8").reshape(-1) for p in parts]).tobytes()


def read_weights(data: bytes) -> Network:
    """Parse weights.bin (the inverse of weights_bytes)."""
    if data[:8] != WEIGHTS_MAGIC:
        raise ExportError("not a reflearn weights file")
    version, n_layers = np.frombuffer(data, "<u4", 2, 8)
    if version != WEIGHTS_VERSION:
        raise ExportError(f"weights format version {version}, expected {WEIGHTS_VERSION}")
    sizes = np.frombuffer(data, "<u4", int(n_layers) + 1, 16).astype(int)
    off = 16 + 4 * (int(n_layers) + 1)
    v = np.frombuffer(data, "<f8", offset=off + (-off % 8)).astype(float)
    n0, i = sizes[0], 2 * sizes[0] + 2
    layers = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers.append((v[i:i + a * b].reshape(b, a), v[i + a * b:i + a * b + b]))
        i += a * b + b
    return Network(float(v[0]), v[1:1 + n0], v[1 + n0:1 + 2 * n0], float(v[1 + 2 * n0]), layers)


def load_network(model_dir) -> Network:
    """The network of a trained inverse model (reflearn train), read as data: model.json, and
    the initialisers of model.onnx (mean, std, y_scale, W0, b0, ...), whose graph must be the
    one reflearn.dnn.export_onnx writes (Sub, Div, (Gemm, Tanh) ..., Gemm, Mul, Slice, Add)."""
    import onnx
    from onnx import numpy_helper
    from .dnn import FORMAT, LOOKAHEAD
    model_dir = Path(model_dir)
    if not model_dir.is_dir():
        raise ExportError(f"{model_dir}: not a folder (a trained model folder from `reflearn train`)")
    meta_path, onnx_path = model_dir / "model.json", model_dir / "model.onnx"
    for p in (meta_path, onnx_path):
        if not p.exists():
            raise ExportError(f"{p}: not found (is {model_dir} a trained model folder? `reflearn train SCENARIO`)")
    meta = _read_json(meta_path)
    if meta.get("format") != FORMAT:
        raise ExportError(f"{meta_path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("output", "x_r") != "x_r":
        raise ExportError(f"{meta_path}: a model of {meta.get('output')!r} (a Forward-DNN); the generator FMU "
                          "outputs x_r and needs an inverse model (generator = \"dnn\")")
    try:
        sample_time = float(meta["sample_time"])
        model = onnx.load(str(onnx_path), load_external_data=False)
    except (KeyError, TypeError, ValueError) as e:
        raise ExportError(f"{meta_path}: no usable sample_time ({e})") from None
    except Exception as e:          # onnx raises DecodeError and others for a file that is not a model
        raise ExportError(f"{onnx_path}: cannot be read as an ONNX model: {e}") from None
    inits = {t.name: numpy_helper.to_array(t).astype(float) for t in model.graph.initializer}
    n_layers = sum(1 for name in inits if re.fullmatch(r"W\d+", name))
    ops = [n.op_type for n in model.graph.node]
    expected = ["Sub", "Div"] + ["Gemm", "Tanh"] * (n_layers - 1) + ["Gemm", "Mul", "Slice", "Add"]
    missing = [n for n in ["mean", "std", "y_scale"] + [f"{c}{i}" for i in range(n_layers) for c in "Wb"] if n not in inits]
    if n_layers < 1 or missing or ops != expected:
        raise ExportError(f"{onnx_path}: not the graph reflearn writes (operators {', '.join(ops)}; "
                          f"missing initialisers: {', '.join(missing) or 'none'})")
    n_features = 3 * (LOOKAHEAD + 1)
    mean, std, y_scale = inits["mean"].reshape(-1), inits["std"].reshape(-1), inits["y_scale"].reshape(-1)
    layers, width = [], n_features
    for i in range(n_layers):
        W, b = inits[f"W{i}"], inits[f"b{i}"].reshape(-1)
        if W.ndim != 2 or W.shape[1] != width or W.shape[0] != len(b):
            raise ExportError(f"{onnx_path}: W{i} has shape {W.shape} and b{i} {b.shape}, expected ({len(b)}, {width})")
        layers.append((W, b))
        width = len(b)
    if mean.shape != (n_features,) or std.shape != (n_features,) or y_scale.shape != (1,) or width != 1:
        raise ExportError(f"{onnx_path}: expected {n_features} features and one output")
    values = np.concatenate([mean, std, y_scale] + [np.r_[W.reshape(-1), b] for W, b in layers])
    if not np.all(np.isfinite(values)) or np.any(std <= 0) or not sample_time > 0:
        raise ExportError(f"{onnx_path}: non-finite weights, a std <= 0 or a sample time <= 0")
    return Network(sample_time, mean, std, float(y_scale[0]), layers)


def _generator_description(sample_time: float, fmi_version: int):
    def edit(xml: str) -> str:
        xml = re.sub(r'(<DefaultExperiment [^>]*stepSize=")[^"]*"', rf'\g<1>{sample_time!r}"', xml)
        xml = re.sub(r'(name="Ts"[^\n]*? start=")[^"]*"', rf'\g<1>{sample_time!r}"', xml)
        if fmi_version == 3:
            xml = re.sub(r'fixedInternalStepSize="[^"]*"', f'fixedInternalStepSize="{sample_time!r}"', xml)
        return xml
    return edit


def export_generator(model_dir, out=None, fmi_version: int = 2) -> Path:
    """The trained DNN generator in MODEL_DIR as a self-contained C FMU (FMI 2.0 or 3.0
    co-simulation, fmus/DnnGenerator): the built template with resources/weights.bin made
    from model.onnx's initialisers (as data), Ts and the DefaultExperiment step set to the
    model's sample time. Default out: MODEL_DIR/generator_c_fmi<V>.fmu. Returns the FMU."""
    if fmi_version not in (2, 3):
        raise ExportError(f"FMI version {fmi_version!r}: expected 2 or 3")
    net = load_network(model_dir)
    out = Path(out) if out else Path(model_dir) / f"generator_c_fmi{fmi_version}.fmu"
    fmubuild.build_all(log=lambda *_: None)
    template = fmubuild.fmu_path(GENERATOR, fmi_version)
    return fmubuild.repack(template, out, {WEIGHTS: weights_bytes(net)},
                           _generator_description(net.sample_time, fmi_version))


# ---- the composed system: player -> plant ----

@dataclass
class Wiring:
    """How the player's outputs reach the plant (our signal -> plant variable, scale)."""
    plant_path: Path
    plant_md: object
    links: list            # [(signal, plant variable, scale value_fmu = value_ours * scale)]
    outputs: list          # plant outputs to show: [(variable, unit)]


def _wiring(kept: Kept) -> Wiring:
    from fmpy import read_model_description
    from .fmu import FmuError, VariableMap, connect_signal, declared_unit
    path = plant_fmu(kept.plant, 2)
    md = read_model_description(str(path), validate=False)
    if md.fmiVersion != "2.0":
        raise ExportError(f"{path}: FMI {md.fmiVersion}; a system for fmpy's SSP support and libcosim needs FMI 2.0")
    variables = {v.name: v for v in md.modelVariables}
    m = kept.plant.get("map", {})
    vmap = VariableMap({s: e["name"] for s, e in m.items()}, {s: e["scale"] for s, e in m.items() if "scale" in e})
    links = []
    try:
        for sig, required in (("x_r", True), ("u_ff", False)):
            c = connect_signal(variables, vmap, sig, ("input",), path.name, required)
            if c is not None:
                links.append((sig, c.variable, c.scale))
        outs = [connect_signal(variables, vmap, s, ("output",), path.name, s == "x") for s in ("x", "x_true", "u")]
    except FmuError as e:
        raise ExportError(str(e)) from None
    for name in kept.parameters:
        if name not in variables:
            raise ExportError(f"{path}: no parameter {name!r} (set by the run's scenario)")
    outputs = [(o.variable, declared_unit(variables[o.variable])) for o in outs if o is not None]
    return Wiring(path, md, links, outputs)


def _param_element(var, value, ns: str) -> str:
    """<ns:Real value=.../> or Integer / Boolean, by the FMU variable's type."""
    if var.type in ("Integer", "Enumeration"):
        return f'<{ns}:Integer value="{int(value)}"/>'
    if var.type == "Boolean":
        return f'<{ns}:Boolean value="{str(bool(value)).lower()}"/>'
    return f'<{ns}:Real value="{float(value)!r}"/>'


def _unit_xml(md, used: set) -> list[str]:
    out = []
    for u in md.unitDefinitions:
        if u.name in used and u.baseUnit is not None:
            b = u.baseUnit
            attrs = " ".join(f'{k}="{getattr(b, k)}"' for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
                             if getattr(b, k, 0))
            if b.factor != 1.0:
                attrs += f' factor="{b.factor!r}"'
            out.append(f"    <ssc:Unit name={quoteattr(u.name)}><ssc:BaseUnit {attrs}/></ssc:Unit>")
    return out


def system_description(kept: Kept, wiring: Wiring, player_source: str, plant_source: str) -> str:
    """SystemStructure.ssd (SSP 1.0): components player and plant, the plant's parameters of
    the exported iteration, connections x_r (and u_ff) with their units."""
    from .fmu import declared_unit
    variables = {v.name: v for v in wiring.plant_md.modelVariables}
    unit = lambda name: declared_unit(variables[name])
    conn = lambda name, kind, u: (f'          <ssd:Connector name={quoteattr(name)} kind="{kind}">'
                                  f'<ssc:Real{" unit=" + quoteattr(u) if u else ""}/></ssd:Connector>')
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"',
             '    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"',
             '    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"',
             '    xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations"',
             f'    version="1.0" name={quoteattr(safe_name(kept.run_dir.name) + "_replay")} '
             'generationTool="reflearn export">',
             f'  <ssd:System name="replay" description={quoteattr(f"{kept.method}, iteration {kept.iteration}: the learned reference replayed to the closed loop")}>',
             "    <ssd:Elements>",
             f'      <ssd:Component name="player" type="application/x-fmu-sharedlibrary" source="{player_source}">',
             "        <ssd:Connectors>"]
    lines += [conn(sig, "output", UNITS[sig]) for sig, _, _ in wiring.links]
    lines += ["        </ssd:Connectors>", "      </ssd:Component>",
              f'      <ssd:Component name="plant" type="application/x-fmu-sharedlibrary" source="{plant_source}">',
              "        <ssd:Connectors>"]
    lines += [conn(var, "input", unit(var)) for _, var, _ in wiring.links]
    lines += [conn(var, "output", u) for var, u in wiring.outputs]
    lines.append("        </ssd:Connectors>")
    if kept.parameters:
        lines += ["        <ssd:ParameterBindings>", "          <ssd:ParameterBinding>", "            <ssd:ParameterValues>",
                  f'              <ssv:ParameterSet version="1.0" name="iteration_{kept.iteration}">',
                  "                <ssv:Parameters>"]
        lines += [f"                  <ssv:Parameter name={quoteattr(n)}>{_param_element(variables[n], v, 'ssv')}</ssv:Parameter>"
                  for n, v in kept.parameters.items()]
        lines += ["                </ssv:Parameters>", "              </ssv:ParameterSet>",
                  "            </ssd:ParameterValues>", "          </ssd:ParameterBinding>", "        </ssd:ParameterBindings>"]
    lines += ["      </ssd:Component>", "    </ssd:Elements>", "    <ssd:Connections>"]
    for sig, var, scale in wiring.links:
        head = f'      <ssd:Connection startElement="player" startConnector="{sig}" endElement="plant" endConnector={quoteattr(var)}'
        lines.append(head + "/>" if scale == 1.0 else
                     head + f'><ssc:LinearTransformation factor="{scale!r}"/></ssd:Connection>')
    lines += ["    </ssd:Connections>", "  </ssd:System>", "  <ssd:Units>"]
    used = {UNITS[s] for s, _, _ in wiring.links} | {unit(v) for _, v, _ in wiring.links} | {u for _, u in wiring.outputs}
    lines += _unit_xml(wiring.plant_md, used - {None})
    lines += ["  </ssd:Units>",
              f'  <ssd:DefaultExperiment startTime="{float(kept.t[0])!r}" stopTime="{float(kept.t[-1])!r}">',
              '    <ssd:Annotations><ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm>'
              f'<osp:FixedStepAlgorithm baseStepSize="{kept.step!r}"/></osp:Algorithm></ssc:Annotation></ssd:Annotations>',
              "  </ssd:DefaultExperiment>", "</ssd:SystemStructureDescription>", ""]
    return "\n".join(lines)


def osp_description(kept: Kept, wiring: Wiring, player_source: str, plant_source: str) -> str:
    """OspSystemStructure.xml for libcosim (OSP): the same system as the SSP archive."""
    variables = {v.name: v for v in wiring.plant_md.modelVariables}
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<OspSystemStructure xmlns="http://opensimulationplatform.com/MSMI/OSPSystemStructure" version="0.1">',
             f"  <StartTime>{float(kept.t[0])!r}</StartTime>", f"  <BaseStepSize>{kept.step!r}</BaseStepSize>",
             "  <Algorithm>fixedStep</Algorithm>",
             "  <Simulators>", f'    <Simulator name="player" source="{player_source}"/>',
             f'    <Simulator name="plant" source="{plant_source}">', "      <InitialValues>"]
    lines += [f"        <InitialValue variable={quoteattr(n)}>{_param_element(variables[n], v, 'x').replace('x:', '')}</InitialValue>"
              for n, v in kept.parameters.items()]
    lines += ["      </InitialValues>", "    </Simulator>", "  </Simulators>", "  <Connections>"]
    for sig, var, scale in wiring.links:
        if scale != 1.0:
            raise ExportError(f"{wiring.plant_path.name}: {sig} -> {var} needs a scale of {scale:g}, which this OSP "
                              "export does not write; use --system ssp")
        lines.append(f'    <VariableConnection><Variable simulator="player" name="{sig}"/>'
                     f"<Variable simulator=\"plant\" name={quoteattr(var)}/></VariableConnection>")
    lines += ["  </Connections>", "</OspSystemStructure>", ""]
    return "\n".join(lines)


def export_system(run_dir, kind: str = "ssp", out=None, iteration: int | None = None,
                  method: str | None = None) -> Path:
    """The player FMU (FMI 2.0) with the reference, wired to the run's plant FMU (FMI 2.0).

    kind "ssp": an .ssp archive (SystemStructure.ssd, resources/*.fmu); returns it.
    kind "osp": a folder with OspSystemStructure.xml and the two FMUs; returns the XML file.
    Default out: RUN_DIR/export/<method>_iter_NNN.ssp or <method>_iter_NNN_osp/."""
    if kind not in SYSTEM_KINDS:
        raise ExportError(f"system kind {kind!r}: expected one of {', '.join(SYSTEM_KINDS)}")
    kept = load_reference(run_dir, iteration, method)
    wiring = _wiring(kept)
    plant_name = wiring.plant_md.coSimulation.modelIdentifier + ".fmu"
    if plant_name == PLAYER + ".fmu":
        plant_name = "plant_" + plant_name
    out = Path(out) if out else _default_out(kept, ".ssp" if kind == "ssp" else "_osp")
    if kind == "osp":
        out.mkdir(parents=True, exist_ok=True)
        player_fmu(kept, out / (PLAYER + ".fmu"), 2)
        (out / plant_name).write_bytes(wiring.plant_path.read_bytes())
        xml = out / "OspSystemStructure.xml"
        xml.write_text(osp_description(kept, wiring, PLAYER + ".fmu", plant_name))
        return xml
    out.parent.mkdir(parents=True, exist_ok=True)
    player = out.with_name(out.name + ".player.tmp")
    partial = out.with_name(out.name + ".part")
    try:
        player_fmu(kept, player, 2)
        ssd = system_description(kept, wiring, f"resources/{PLAYER}.fmu", f"resources/{plant_name}")
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", ssd)
            z.write(player, f"resources/{PLAYER}.fmu")
            z.write(wiring.plant_path, f"resources/{plant_name}")
        partial.replace(out)
    finally:
        player.unlink(missing_ok=True)
        partial.unlink(missing_ok=True)
    return out


def ssp_parameter_set(ssp: str | Path):
    """The plant's parameters in an exported .ssp as one fmpy ParameterSet with names
    "component.variable": fmpy.ssp.simulation.simulate_ssp does not apply an SSD's
    parameter bindings itself, it takes them as its parameter_set argument."""
    from fmpy.ssp.ssd import ParameterSet, read_ssd
    ssd = read_ssd(str(ssp))
    params = []
    for comp in ssd.system.elements:
        for binding in getattr(comp, "parameterBindings", []):
            for pset in binding.parameterValues:
                for p in pset.parameters:
                    p.name = f"{comp.name}.{p.name}"
                    params.append(p)
    return ParameterSet(name="bindings", parameters=params)
