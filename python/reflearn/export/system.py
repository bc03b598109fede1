"""The replayed closed loop of a finished run as an SSP 1.0 archive (SystemStructure.ssd with
the reference-player FMU, the run's plant FMU, their connections, parameters and units) or
as an OSP system structure, for fmpy's SSP support, libcosim and other SSP tools."""
from __future__ import annotations

import dataclasses
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from ..run_folder import read_scenario
from .reference import (PLAYER, UNITS, ExportError, Kept, default_out, load_reference, plant_fmu, player_fmu,
                        provenance, replay_stop_time)
from ..fmi import build as fmubuild
from ..fmi.description import DescriptionError, editor
from ..fmi.component import FmuError, VariableMap, connect_signal, declared_unit
from ..results import atomic_output, atomic_write_text, safe_name

SYSTEM_KINDS = ("ssp", "osp")


@dataclass
class Wiring:
    """How the player's outputs reach the plant (our signal -> plant variable, scale)."""
    plant_path: Path
    plant_md: object
    links: list            # [(signal, plant variable, scale value_fmu = value_ours * scale)]
    outputs: list          # plant outputs to show: [(variable, unit)]
    x_scale: float = 1.0   # plant x = our x * x_scale
    player_units: dict = field(default_factory=lambda: dict(UNITS))   # the player's output units


def plant_wiring(kept: Kept) -> Wiring:
    """The run's plant FMU (FMI 2.0) and how our signals reach it (its variables for x_r, u_ff, x and scales)."""
    from fmpy import read_model_description
    path = plant_fmu(kept.plant, 2)
    md = read_model_description(str(path), validate=False)
    if md.fmiVersion != "2.0":
        raise ExportError(f"{path}: FMI {md.fmiVersion}; a system for fmpy's SSP support and libcosim needs FMI 2.0")
    variables = {v.name: v for v in md.modelVariables}
    m = kept.plant.map
    vmap = VariableMap({s: e.name for s, e in m.items()}, {s: e.scale for s, e in m.items() if e.scale is not None})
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
    return Wiring(path, md, links, outputs, outs[0].scale)


NS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
      "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
      "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
      "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
      "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
      "reflearn": "https://reflearn.invalid/provenance"}
for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)


def _q(tag: str) -> str:
    """'ssd:Component' -> ElementTree's '{uri}Component'."""
    prefix, name = tag.split(":")
    return f"{{{NS[prefix]}}}{name}"


@dataclass
class SspComponent:
    name: str
    source: str                    # path of the FMU inside the archive
    connectors: list               # [(name, "input" | "output", unit or None, "Real" | "Integer")]
    parameters: dict = field(default_factory=dict)   # variable -> (fmpy type, value)
    parameter_set: str = "parameters"


def _base_units(md, used: set) -> dict:
    """unit name -> BaseUnit attributes, of md's unit definitions in `used`."""
    out = {}
    for u in md.unitDefinitions:
        if u.name in used and u.baseUnit is not None:
            b = u.baseUnit
            attrs = {k: str(getattr(b, k)) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad") if getattr(b, k, 0)}
            if b.factor != 1.0:
                attrs["factor"] = repr(b.factor)
            out[u.name] = attrs
    return out


def _ssp_units(md, used: set, extra: dict) -> list:
    """[(unit name, BaseUnit attributes)] for the units the connectors use: the plant's
    definitions, then `extra` (name -> factor to metres) for those it lacks."""
    out = list(_base_units(md, used).items())
    have = {name for name, _ in out}
    out += [(n, {"m": "1", "factor": repr(float(f))}) for n, f in extra.items() if n in used and n not in have]
    return out


def _ssd_xml(name: str, system: str, description: str, components: list, connections: list, units: list,
             start: float, stop: float, step: float, provenance: dict | None = None) -> str:
    """SystemStructure.ssd (SSP 1.0), built as an XML tree: components with connectors and
    parameter bindings, connections (a LinearTransformation where the factor is not 1), units,
    a DefaultExperiment with the OSP fixed-step annotation (libcosim's base step), and the system's
    annotations: OMSimulator's fixed-step master at the same step (first: OMSimulator reads only the first, and
    without it cannot make the system), then what reproduces the run (`provenance`; not at the root, where
    OMSimulator refuses any annotation as a "wrong xml schema")."""
    root = ET.Element(_q("ssd:SystemStructureDescription"), version="1.0", name=name, generationTool="reflearn export")
    sys_el = ET.SubElement(root, _q("ssd:System"), name=system, description=description)
    elements = ET.SubElement(sys_el, _q("ssd:Elements"))
    for c in components:
        comp = ET.SubElement(elements, _q("ssd:Component"), name=c.name, type="application/x-fmu-sharedlibrary",
                             source=c.source)
        conns = ET.SubElement(comp, _q("ssd:Connectors"))
        for cname, kind, unit, typ in c.connectors:
            ET.SubElement(ET.SubElement(conns, _q("ssd:Connector"), name=cname, kind=kind), _q(f"ssc:{typ}"),
                          **({"unit": unit} if unit else {}))
        if c.parameters:
            pv = ET.SubElement(ET.SubElement(ET.SubElement(comp, _q("ssd:ParameterBindings")),
                                             _q("ssd:ParameterBinding")), _q("ssd:ParameterValues"))
            params = ET.SubElement(ET.SubElement(pv, _q("ssv:ParameterSet"), version="1.0", name=c.parameter_set),
                                   _q("ssv:Parameters"))
            for var, (typ, value) in c.parameters.items():
                tag, text = _typed_value(typ, value)
                ET.SubElement(ET.SubElement(params, _q("ssv:Parameter"), name=var), _q(f"ssv:{tag}"), value=text)
    conn_el = ET.SubElement(sys_el, _q("ssd:Connections"))
    for a, ac, b, bc, factor in connections:
        link = ET.SubElement(conn_el, _q("ssd:Connection"), startElement=a, startConnector=ac, endElement=b,
                             endConnector=bc)
        if factor != 1.0:
            ET.SubElement(link, _q("ssc:LinearTransformation"), factor=repr(float(factor)))
    sys_ann = ET.SubElement(sys_el, _q("ssd:Annotations"))
    oms = ET.SubElement(ET.SubElement(ET.SubElement(sys_ann, _q("ssc:Annotation"), type="org.openmodelica"),
                                      _q("oms:Annotations")), _q("oms:SimulationInformation"))
    ET.SubElement(oms, _q("oms:FixedStepMaster"), description="oms-ma", stepSize=repr(float(step)))
    if provenance:
        ann = ET.SubElement(sys_ann, _q("ssc:Annotation"), type="org.reflearn.provenance")
        ET.SubElement(ann, _q("reflearn:Provenance"), **{k: str(v) for k, v in provenance.items()})
    units_el = ET.SubElement(root, _q("ssd:Units"))
    for uname, attrs in units:
        ET.SubElement(ET.SubElement(units_el, _q("ssc:Unit"), name=uname), _q("ssc:BaseUnit"), **attrs)
    exp = ET.SubElement(root, _q("ssd:DefaultExperiment"), startTime=repr(float(start)), stopTime=repr(float(stop)))
    ann = ET.SubElement(ET.SubElement(exp, _q("ssd:Annotations")), _q("ssc:Annotation"), type="com.opensimulationplatform")
    ET.SubElement(ET.SubElement(ann, _q("osp:Algorithm")), _q("osp:FixedStepAlgorithm"), baseStepSize=repr(float(step)))
    ET.indent(root, "  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _plant_component(wiring: Wiring, source: str, parameters: dict, parameter_set: str) -> SspComponent:
    variables = {v.name: v for v in wiring.plant_md.modelVariables}
    connectors = [(var, "input", declared_unit(variables[var]), "Real") for _, var, _ in wiring.links]
    connectors += [(var, "output", u, "Real") for var, u in wiring.outputs]
    return SspComponent("plant", source, connectors, {n: (variables[n].type, v) for n, v in parameters.items()},
                        parameter_set)


def _used_units(components: list) -> set:
    return {u for c in components for _, _, u, _ in c.connectors if u}


def system_description(kept: Kept, wiring: Wiring, player_source: str, plant_source: str) -> str:
    """SystemStructure.ssd (SSP 1.0): components player and plant, the plant's parameters of
    the exported iteration, connections x_r (and u_ff) with their units."""
    player = SspComponent("player", player_source,
                          [(sig, "output", wiring.player_units[sig], "Real") for sig, _, _ in wiring.links])
    plant = _plant_component(wiring, plant_source, kept.parameters, f"iteration_{kept.iteration}")
    components = [player, plant]
    prov = {k: v for k, v in provenance(kept).items()
            if k in ("method", "iteration", "e_rms_um", "sensor_noise_seed", "plant_fmu_sha256")}
    repeated = "" if kept.gap is None else f", {kept.repetitions} times, never reset, as the run played it"
    return _ssd_xml(safe_name(kept.run_dir.name) + "_replay", "replay",
                    f"{kept.method}, iteration {kept.iteration}: the learned reference replayed to the closed "
                    f"loop{repeated}", components,
                    [("player", sig, "plant", var, scale) for sig, var, scale in wiring.links],
                    _ssp_units(wiring.plant_md, _used_units(components), {}), kept.t[0], replay_stop_time(kept),
                    kept.step, prov)


def in_plant_units(kept: Kept, wiring: Wiring, fmi_version: int = 2):
    """The reference in the plant's own units: the player's table scaled and its outputs declared in
    the plant inputs' units, so that the system needs no unit conversion (fmpy's SSP runner applies
    none). Returns (kept, wiring, edit of the player's modelDescription.xml, FMI `fmi_version`)."""
    variables = {v.name: v for v in wiring.plant_md.modelVariables}
    scale = {sig: sc for sig, _, sc in wiring.links}
    units = {sig: declared_unit(variables[var]) for sig, var, _ in wiring.links}
    kept = dataclasses.replace(kept, x_r=kept.x_r * scale.get("x_r", 1.0), u_ff=kept.u_ff * scale.get("u_ff", 1.0))
    wiring = dataclasses.replace(wiring, links=[(sig, var, 1.0) for sig, var, _ in wiring.links],
                                 player_units={**UNITS, **units})
    declared = {sig: u for sig, u in units.items() if u}
    edit = editor(fmi_version, f"{PLAYER} modelDescription.xml", units=declared,
                  unit_defs=_base_units(wiring.plant_md, set(declared.values())))
    return kept, wiring, edit


def plant_with_start_values(plant: Path, parameters: dict, out: Path) -> Path:
    """A copy of the plant FMU (FMI 2 or 3) whose modelDescription.xml has the run's parameters as start values. A
    plant built here applies them itself (resources/start_values.txt, fmi.build.repack), so a host that ignores the
    SSD's parameter bindings and sets nothing (fmpy's simulate_ssp) still runs the run's plant; a vendor's
    binary runs its own compiled values whatever its XML says, and needs the bindings (libcosim applies them,
    fmpy takes them as simulate_ssp's parameter_set: ssp_parameter_set)."""
    from fmpy import read_model_description
    version = int(read_model_description(str(plant), validate=False).fmiVersion[0])
    edit = editor(version, f"{plant.name}: modelDescription.xml", starts=parameters)

    def checked(xml: str) -> str:
        try:
            return edit(xml)
        except DescriptionError as e:
            raise ExportError(str(e)) from None
    return fmubuild.repack(plant, out, {}, checked)


def _osp_xml(start: float, step: float, simulators: list, connections: list) -> str:
    """OspSystemStructure.xml (libcosim), built as an XML tree.

    simulators: [(name, source, {variable: (fmpy type, value)})]; connections: [(sim, var, sim, var)]."""
    root = ET.Element("OspSystemStructure", xmlns="http://opensimulationplatform.com/MSMI/OSPSystemStructure",
                      version="0.1")
    ET.SubElement(root, "StartTime").text = repr(float(start))
    ET.SubElement(root, "BaseStepSize").text = repr(float(step))
    ET.SubElement(root, "Algorithm").text = "fixedStep"
    sims = ET.SubElement(root, "Simulators")
    for name, source, initial in simulators:
        sim = ET.SubElement(sims, "Simulator", name=name, source=source)
        if initial:
            values = ET.SubElement(sim, "InitialValues")
            for var, (typ, value) in initial.items():
                tag, text = _typed_value(typ, value)
                ET.SubElement(ET.SubElement(values, "InitialValue", variable=var), tag, value=text)
    conns = ET.SubElement(root, "Connections")
    for a, av, b, bv in connections:
        c = ET.SubElement(conns, "VariableConnection")
        ET.SubElement(c, "Variable", simulator=a, name=av)
        ET.SubElement(c, "Variable", simulator=b, name=bv)
    ET.indent(root, "  ")
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def _typed_value(typ: str, value) -> tuple[str, str]:
    """(SSP / OSP element name, value text) of a parameter value by the FMU variable's type."""
    if typ in ("Integer", "Enumeration"):
        return "Integer", str(int(value))
    if typ == "Boolean":
        return "Boolean", str(bool(value)).lower()
    return "Real", repr(float(value))


def _unit_free(links, plant_name: str) -> None:
    for a, av, b, bv, factor in links:
        if factor != 1.0:
            raise ExportError(f"{plant_name}: {a}.{av} -> {b}.{bv} needs a factor of {factor:g}, which this OSP "
                              "export does not write; use --system ssp")


def osp_description(kept: Kept, wiring: Wiring, player_source: str, plant_source: str) -> str:
    """OspSystemStructure.xml for libcosim (OSP): the same system as the SSP archive."""
    variables = {v.name: v for v in wiring.plant_md.modelVariables}
    links = [("player", sig, "plant", var, scale) for sig, var, scale in wiring.links]
    _unit_free(links, wiring.plant_path.name)
    initial = {n: (variables[n].type, v) for n, v in kept.parameters.items()}
    return _osp_xml(kept.t[0], kept.step, [("player", player_source, {}), ("plant", plant_source, initial)],
                    [link[:4] for link in links])


def _write_system(kind: str, out: Path, component: str, write_component, write_plant, plant_name: str,
                  osp_xml, ssd_xml) -> Path:
    """A two-FMU system on disk. kind "osp": the folder `out` with OspSystemStructure.xml and the
    FMUs (returns the XML file); "ssp": the archive `out` (SystemStructure.ssd, resources/*.fmu),
    written atomically. write_component(path) / write_plant(path) write the two FMUs (COMPONENT.fmu,
    plant_name); osp_xml / ssd_xml(component source, plant source) give the descriptions."""
    comp_name = component + ".fmu"
    if kind == "osp":
        write_component(out / comp_name)
        write_plant(out / plant_name)
        atomic_write_text(out / "OspSystemStructure.xml", osp_xml(comp_name, plant_name))
        return out / "OspSystemStructure.xml"
    with tempfile.TemporaryDirectory() as tmp, atomic_output(out) as partial:
        write_component(Path(tmp) / comp_name)
        write_plant(Path(tmp) / plant_name)
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr(fmubuild.zip_entry("SystemStructure.ssd"),
                       ssd_xml(f"resources/{comp_name}", f"resources/{plant_name}"))
            for name in (comp_name, plant_name):
                z.writestr(fmubuild.zip_entry(f"resources/{name}"), (Path(tmp) / name).read_bytes())
    return out


def _refuse_scan(run_dir) -> None:
    """A system is one player (or learner) and a single-axis plant: a scan's is not built (yet)."""
    scenario = read_scenario(Path(run_dir))
    if scenario.axes.multi:
        raise ExportError(f"{Path(run_dir) / 'scenario.json'}: a scan of the axes {', '.join(scenario.axes.names)}: "
                          "its replay system (a player or learner per axis wired to the XY plant) is not exported; "
                          "export each axis's reference or learner with --reference or --learner and --axis")


def export_system(run_dir, kind: str = "ssp", out=None, iteration: int | None = None,
                  method: str | None = None) -> Path:
    """The player FMU (FMI 2.0) with the reference, wired to the run's plant FMU (FMI 2.0).

    kind "ssp": an .ssp archive (SystemStructure.ssd, resources/*.fmu); returns it.
    kind "osp": a folder with OspSystemStructure.xml and the two FMUs; returns the XML file.
    Default out: RUN_DIR/export/<method>_iter_NNN.ssp or <method>_iter_NNN_osp/."""
    if kind not in SYSTEM_KINDS:
        raise ExportError(f"system kind {kind!r}: expected one of {', '.join(SYSTEM_KINDS)}")
    _refuse_scan(run_dir)
    kept = load_reference(run_dir, iteration, method)
    wiring = plant_wiring(kept)
    plant_name = wiring.plant_md.coSimulation.modelIdentifier + ".fmu"
    if plant_name == PLAYER + ".fmu":
        plant_name = "plant_" + plant_name
    out = Path(out) if out else default_out(kept, ".ssp" if kind == "ssp" else "_osp")
    kept, wiring, edit = in_plant_units(kept, wiring)
    return _write_system(kind, out, PLAYER, lambda path: player_fmu(kept, path, 2, edit),
                         lambda path: plant_with_start_values(wiring.plant_path, kept.parameters, path), plant_name,
                         lambda a, b: osp_description(kept, wiring, a, b),
                         lambda a, b: system_description(kept, wiring, a, b))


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


# ---- the learning system: learner FMU + plant FMU in a loop, no reflearn code in it ----

LEARNING_KINDS = ("ssp", "osp")


def _learning_links(task, wiring: Wiring) -> list:
    """[(from element, from connector, to element, to connector, factor, (from unit, to unit))];
    the learner's positions are in task.unit (task.per_um of it per um)."""
    variables = {v.name: v for v in wiring.plant_md.modelVariables}
    unit = lambda name: declared_unit(variables[name])
    links = [("learner", sig, "plant", var, scale / (task.per_um if sig == "x_r" else 1.0),
              (task.unit if sig == "x_r" else "V", unit(var))) for sig, var, scale in wiring.links]
    x_var = wiring.outputs[0][0]
    links.append(("plant", x_var, "learner", "x", task.per_um / wiring.x_scale, (unit(x_var), task.unit)))
    return links


def learner_in_plant_units(task, wiring: Wiring | None = None, required: bool = True):
    """The learner in the plant's own position unit where x_r and x share one (VendorStage: m),
    so that no connection needs a unit conversion; else the task as it is (um), or, when
    `required`, an ExportError saying why it cannot be."""
    wiring = wiring or plant_wiring(task.start)
    variables = {v.name: v for v in wiring.plant_md.modelVariables}
    xr = next((var, scale) for sig, var, scale in wiring.links if sig == "x_r")
    x_unit = declared_unit(variables[wiring.outputs[0][0]])
    if xr[1] != 1.0 and xr[1] == wiring.x_scale and x_unit and declared_unit(variables[xr[0]]) == x_unit:
        return task.in_unit(x_unit, wiring.x_scale)
    if required:
        raise ExportError(f"{wiring.plant_path.name}: its x_r ({xr[0]}, {declared_unit(variables[xr[0]]) or 'no unit'})"
                          f" and x ({wiring.outputs[0][0]}, {x_unit or 'no unit'}) are not in one unit other than um:"
                          " export the learner in um")
    return task


def learning_system_description(task, wiring: Wiring, learner_source: str, plant_source: str,
                                repetitions: int) -> str:
    """SystemStructure.ssd (SSP 1.0): learner.x_r (and u_ff) -> plant, plant.x -> learner.x, the
    plant's parameters of the run's iteration 1, the units, and a DefaultExperiment over
    `repetitions` repetitions of the task (time runs on, the plant is not reset)."""
    kept = task.start
    connectors = [("x", "input", task.unit, "Real")]
    connectors += [(sig, "output", task.unit if sig == "x_r" else "V", "Real") for sig, _, _ in wiring.links]
    connectors += [("e_rms_last", "output", task.unit, "Real"), ("repetition", "output", None, "Integer")]
    components = [SspComponent("learner", learner_source, connectors),
                  _plant_component(wiring, plant_source, kept.parameters, "iteration_1")]
    links = [link[:5] for link in _learning_links(task, wiring)]
    return _ssd_xml(safe_name(kept.run_dir.name) + "_learning", "learning",
                    f"{kept.method}: the learner FMU and the plant in a loop, {repetitions} repetitions of "
                    f"{len(kept.t)} samples from the run iteration 1 reference", components, links,
                    _ssp_units(wiring.plant_md, _used_units(components), {"um": 1e-6}), 0.0,
                    task.cycle * repetitions * kept.step, kept.step)


def learning_osp_description(task, wiring: Wiring, learner_source: str, plant_source: str) -> str:
    """OspSystemStructure.xml for libcosim: the same loop as the SSP archive."""
    kept = task.start
    variables = {v.name: v for v in wiring.plant_md.modelVariables}
    links = [link[:5] for link in _learning_links(task, wiring)]
    _unit_free(links, wiring.plant_path.name)
    initial = {n: (variables[n].type, v) for n, v in kept.parameters.items()}
    return _osp_xml(0.0, kept.step, [("learner", learner_source, {}), ("plant", plant_source, initial)],
                    [link[:4] for link in links])


def export_learning_system(run_dir, kind: str = "ssp", out=None, method: str | None = None,
                           repetitions: int | None = None) -> Path:
    """The run's learning method as the learner FMU (FMI 2.0, reflearn.export.learner) in a loop
    with the run's plant FMU (FMI 2.0), for `repetitions` (default: the run's iterations of
    the method) repetitions of the task, started from the method's iteration-1 reference.

    kind "ssp": an .ssp archive (SystemStructure.ssd, resources/*.fmu); returns it.
    kind "osp": a folder with OspSystemStructure.xml and the two FMUs; returns the XML file.
    Default out: RUN_DIR/export/<method>_learning.ssp or <method>_learning_osp/."""
    from .learner import LEARNER, learner_task, write_learner
    if kind not in LEARNING_KINDS:
        raise ExportError(f"system kind {kind!r}: expected one of {', '.join(LEARNING_KINDS)}")
    _refuse_scan(run_dir)
    task = learner_task(run_dir, method)
    reps = int(repetitions or task.iterations)
    wiring = plant_wiring(task.start)
    task = learner_in_plant_units(task, wiring, required=False)
    plant_name = wiring.plant_md.coSimulation.modelIdentifier + ".fmu"
    if plant_name == LEARNER + ".fmu":
        plant_name = "plant_" + plant_name
    base = task.start.run_dir / "export" / f"{safe_name(task.start.method)}_learning"
    out = Path(out) if out else Path(str(base) + (".ssp" if kind == "ssp" else "_osp"))
    return _write_system(kind, out, LEARNER, lambda path: write_learner(task, path, 2, reps),
                         lambda path: plant_with_start_values(wiring.plant_path, task.start.parameters, path),
                         plant_name, lambda a, b: learning_osp_description(task, wiring, a, b),
                         lambda a, b: learning_system_description(task, wiring, a, b, reps))
