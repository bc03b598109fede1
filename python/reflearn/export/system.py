"""The replayed closed loop of a finished run as an SSP 1.0 archive (SystemStructure.ssd with
the reference-player FMU, the run's plant FMU, their connections, parameters and units) or
as an OSP system structure, for fmpy's SSP support, libcosim and other SSP tools."""
from __future__ import annotations

import dataclasses
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from .reference import (PLAYER, UNITS, ExportError, Kept, default_out, load_reference, plant_fmu, player_fmu,
                        provenance)
from ..fmi import build as fmubuild
from ..fmi.component import FmuError, VariableMap, connect_signal, declared_unit
from ..results import safe_name

SYSTEM_KINDS = ("ssp", "osp")


@dataclass
class Wiring:
    """How the player's outputs reach the plant (our signal -> plant variable, scale)."""
    plant_path: Path
    plant_md: object
    links: list            # [(signal, plant variable, scale value_fmu = value_ours * scale)]
    outputs: list          # plant outputs to show: [(variable, unit)]
    x_scale: float = 1.0   # plant x = our x * x_scale
    player_units: dict = dataclasses.field(default_factory=lambda: dict(UNITS))   # the player's output units


def _wiring(kept: Kept) -> Wiring:
    from fmpy import read_model_description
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
    return Wiring(path, md, links, outputs, outs[0].scale)


def _param_element(var, value, ns: str) -> str:
    """<ns:Real value=.../> or Integer / Boolean, by the FMU variable's type."""
    if var.type in ("Integer", "Enumeration"):
        return f'<{ns}:Integer value="{int(value)}"/>'
    if var.type == "Boolean":
        return f'<{ns}:Boolean value="{str(bool(value)).lower()}"/>'
    return f'<{ns}:Real value="{float(value)!r}"/>'


def _unit_xml(md, used: set, ns: str = "ssc:", indent: str = "    ") -> list[str]:
    """Unit definitions of md's units in `used`, as SSP (ns "ssc:") or FMI (ns "") elements."""
    out = []
    for u in md.unitDefinitions:
        if u.name in used and u.baseUnit is not None:
            b = u.baseUnit
            attrs = " ".join(f'{k}="{getattr(b, k)}"' for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
                             if getattr(b, k, 0))
            if b.factor != 1.0:
                attrs += f' factor="{b.factor!r}"'
            out.append(f"{indent}<{ns}Unit name={quoteattr(u.name)}><{ns}BaseUnit {attrs}/></{ns}Unit>")
    return out


def in_plant_units(kept: Kept, wiring: Wiring):
    """The reference in the plant's own units: the player's table scaled and its outputs declared in
    the plant inputs' units, so that the system needs no unit conversion (fmpy's SSP runner applies
    none). Returns (kept, wiring, edit of the player's modelDescription.xml)."""
    variables = {v.name: v for v in wiring.plant_md.modelVariables}
    scale = {sig: sc for sig, _, sc in wiring.links}
    units = {sig: declared_unit(variables[var]) for sig, var, _ in wiring.links}
    kept = dataclasses.replace(kept, x_r=kept.x_r * scale.get("x_r", 1.0), u_ff=kept.u_ff * scale.get("u_ff", 1.0))
    wiring = dataclasses.replace(wiring, links=[(sig, var, 1.0) for sig, var, _ in wiring.links],
                                 player_units={**UNITS, **units})

    def edit(xml: str) -> str:
        for sig, unit in units.items():
            new = f' unit={quoteattr(unit)}' if unit else ""
            xml = re.sub(rf'(<ScalarVariable name="{sig}"[^>]*>\s*<Real[^>]*?) unit="[^"]*"', rf"\1{new}", xml)
        defined = set(re.findall(r'<Unit name="([^"]+)"', xml))
        extra = _unit_xml(wiring.plant_md, set(units.values()) - defined - {None}, ns="", indent="    ")
        return xml.replace("</UnitDefinitions>", "".join(e + "\n" for e in extra) + "  </UnitDefinitions>", 1)
    return kept, wiring, edit


def plant_with_start_values(plant: Path, parameters: dict, out: Path) -> Path:
    """A copy of the plant FMU whose modelDescription.xml has the run's parameters as start values:
    a host that ignores the SSD's parameter bindings (fmpy) still runs the run's plant."""
    def edit(xml: str) -> str:
        for name, value in parameters.items():
            text = str(int(value)) if float(value).is_integer() and not isinstance(value, float) else repr(float(value))
            xml, n = re.subn(rf'(<ScalarVariable name={quoteattr(name)}[^>]*>\s*<\w+[^>]*?) start="[^"]*"',
                             rf'\1 start="{text}"', xml)
            if n != 1:
                raise ExportError(f"{plant.name}: modelDescription.xml: no start value of {name!r} to set")
        return xml
    return fmubuild.repack(plant, out, {}, edit)


def system_description(kept: Kept, wiring: Wiring, player_source: str, plant_source: str) -> str:
    """SystemStructure.ssd (SSP 1.0): components player and plant, the plant's parameters of
    the exported iteration, connections x_r (and u_ff) with their units."""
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
    lines += [conn(sig, "output", wiring.player_units[sig]) for sig, _, _ in wiring.links]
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
    used = ({wiring.player_units[s] for s, _, _ in wiring.links} | {unit(v) for _, v, _ in wiring.links}
            | {u for _, u in wiring.outputs})
    lines += _unit_xml(wiring.plant_md, used - {None})
    lines += ["  </ssd:Units>",
              f'  <ssd:DefaultExperiment startTime="{float(kept.t[0])!r}" stopTime="{float(kept.t[-1])!r}">',
              '    <ssd:Annotations><ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm>'
              f'<osp:FixedStepAlgorithm baseStepSize="{kept.step!r}"/></osp:Algorithm></ssc:Annotation></ssd:Annotations>',
              "  </ssd:DefaultExperiment>"] + _provenance_annotation(kept) + ["</ssd:SystemStructureDescription>", ""]
    return "\n".join(lines)


def _provenance_annotation(kept: Kept) -> list[str]:
    """What the replay reproduces, beside the bindings: the run's plant FMU (its sha256: the copy in
    the archive differs by its start values only), the noise seed and the iteration's e_rms."""
    prov = provenance(kept)
    attrs = " ".join(f"{k}={quoteattr(str(prov[k]))}" for k in ("method", "iteration", "e_rms_um", "noise_seed",
                                                                  "plant_fmu_sha256") if k in prov)
    return ['  <ssd:Annotations><ssc:Annotation type="org.reflearn.provenance">'
            f'<reflearn:Provenance xmlns:reflearn="https://reflearn.invalid/provenance" {attrs}/>'
            "</ssc:Annotation></ssd:Annotations>"]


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
    out = Path(out) if out else default_out(kept, ".ssp" if kind == "ssp" else "_osp")
    kept, wiring, edit = in_plant_units(kept, wiring)
    if kind == "osp":
        out.mkdir(parents=True, exist_ok=True)
        player_fmu(kept, out / (PLAYER + ".fmu"), 2, edit)
        (out / plant_name).write_bytes(wiring.plant_path.read_bytes())
        xml = out / "OspSystemStructure.xml"
        xml.write_text(osp_description(kept, wiring, PLAYER + ".fmu", plant_name))
        return xml
    out.parent.mkdir(parents=True, exist_ok=True)
    player, plant = out.with_name(out.name + ".player.tmp"), out.with_name(out.name + ".plant.tmp")
    partial = out.with_name(out.name + ".part")
    try:
        player_fmu(kept, player, 2, edit)
        plant_with_start_values(wiring.plant_path, kept.parameters, plant)
        ssd = system_description(kept, wiring, f"resources/{PLAYER}.fmu", f"resources/{plant_name}")
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", ssd)
            z.write(player, f"resources/{PLAYER}.fmu")
            z.write(plant, f"resources/{plant_name}")
        partial.replace(out)
    finally:
        for tmp in (player, plant, partial):
            tmp.unlink(missing_ok=True)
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


# ---- the learning system: learner FMU + plant FMU in a loop, no reflearn code in it ----

LEARNING_KINDS = ("ssp", "osp")


def _learning_links(wiring: Wiring) -> list:
    """[(from element, from connector, to element, to connector, factor, (from unit, to unit))]."""
    variables = {v.name: v for v in wiring.plant_md.modelVariables}
    unit = lambda name: declared_unit(variables[name])
    links = [("learner", sig, "plant", var, scale, ("um" if sig == "x_r" else "V", unit(var)))
             for sig, var, scale in wiring.links]
    x_var = wiring.outputs[0][0]
    links.append(("plant", x_var, "learner", "x", 1.0 / wiring.x_scale, (unit(x_var), "um")))
    return links


def learning_system_description(task, wiring: Wiring, learner_source: str, plant_source: str,
                                repetitions: int) -> str:
    """SystemStructure.ssd (SSP 1.0): learner.x_r (and u_ff) -> plant, plant.x -> learner.x, the
    plant's parameters of the run's iteration 1, the units, and a DefaultExperiment over
    `repetitions` repetitions of the task (time runs on, the plant is not reset)."""
    kept = task.start
    variables = {v.name: v for v in wiring.plant_md.modelVariables}
    unit = lambda name: declared_unit(variables[name])
    conn = lambda name, kind, u, typ="Real": (
        f'          <ssd:Connector name={quoteattr(name)} kind="{kind}">'
        f'<ssc:{typ}{" unit=" + quoteattr(u) if u else ""}/></ssd:Connector>')
    links = _learning_links(wiring)
    stop = len(kept.t) * repetitions * kept.step
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"',
             '    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"',
             '    xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"',
             '    xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations"',
             f'    version="1.0" name={quoteattr(safe_name(kept.run_dir.name) + "_learning")} '
             'generationTool="reflearn export">',
             f'  <ssd:System name="learning" description={quoteattr(f"{kept.method}: the learner FMU and the plant in a loop, {repetitions} repetitions of {len(kept.t)} samples from the run iteration 1 reference")}>',
             "    <ssd:Elements>",
             f'      <ssd:Component name="learner" type="application/x-fmu-sharedlibrary" source="{learner_source}">',
             "        <ssd:Connectors>", conn("x", "input", "um")]
    lines += [conn(sig, "output", "um" if sig == "x_r" else "V") for sig, _, _ in wiring.links]
    lines += [conn("e_rms_last", "output", "um"), conn("repetition", "output", None, "Integer"),
              "        </ssd:Connectors>", "      </ssd:Component>",
              f'      <ssd:Component name="plant" type="application/x-fmu-sharedlibrary" source="{plant_source}">',
              "        <ssd:Connectors>"]
    lines += [conn(var, "input", unit(var)) for _, var, _ in wiring.links]
    lines += [conn(var, "output", u) for var, u in wiring.outputs]
    lines.append("        </ssd:Connectors>")
    params = kept.parameters
    if params:
        lines += ["        <ssd:ParameterBindings>", "          <ssd:ParameterBinding>", "            <ssd:ParameterValues>",
                  '              <ssv:ParameterSet version="1.0" name="iteration_1">',
                  "                <ssv:Parameters>"]
        lines += [f"                  <ssv:Parameter name={quoteattr(n)}>{_param_element(variables[n], v, 'ssv')}</ssv:Parameter>"
                  for n, v in params.items()]
        lines += ["                </ssv:Parameters>", "              </ssv:ParameterSet>",
                  "            </ssd:ParameterValues>", "          </ssd:ParameterBinding>", "        </ssd:ParameterBindings>"]
    lines += ["      </ssd:Component>", "    </ssd:Elements>", "    <ssd:Connections>"]
    for a, ac, b, bc, factor, _ in links:
        head = (f'      <ssd:Connection startElement="{a}" startConnector={quoteattr(ac)} '
                f'endElement="{b}" endConnector={quoteattr(bc)}')
        lines.append(head + "/>" if factor == 1.0 else
                     head + f'><ssc:LinearTransformation factor="{factor!r}"/></ssd:Connection>')
    lines += ["    </ssd:Connections>", "  </ssd:System>", "  <ssd:Units>"]
    used = {u for *_, us in links for u in us} | {u for _, u in wiring.outputs}
    um = '    <ssc:Unit name="um"><ssc:BaseUnit m="1" factor="1e-06"/></ssc:Unit>'
    plant_units = _unit_xml(wiring.plant_md, used - {None})
    if not any('name="um"' in u for u in plant_units):
        plant_units.insert(0, um)
    lines += plant_units
    lines += ["  </ssd:Units>",
              f'  <ssd:DefaultExperiment startTime="0.0" stopTime="{float(stop)!r}">',
              '    <ssd:Annotations><ssc:Annotation type="com.opensimulationplatform"><osp:Algorithm>'
              f'<osp:FixedStepAlgorithm baseStepSize="{kept.step!r}"/></osp:Algorithm></ssc:Annotation></ssd:Annotations>',
              "  </ssd:DefaultExperiment>", "</ssd:SystemStructureDescription>", ""]
    return "\n".join(lines)


def learning_osp_description(task, wiring: Wiring, learner_source: str, plant_source: str) -> str:
    """OspSystemStructure.xml for libcosim: the same loop as the SSP archive."""
    kept = task.start
    variables = {v.name: v for v in wiring.plant_md.modelVariables}
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             '<OspSystemStructure xmlns="http://opensimulationplatform.com/MSMI/OSPSystemStructure" version="0.1">',
             "  <StartTime>0.0</StartTime>", f"  <BaseStepSize>{kept.step!r}</BaseStepSize>",
             "  <Algorithm>fixedStep</Algorithm>",
             "  <Simulators>", f'    <Simulator name="learner" source="{learner_source}"/>',
             f'    <Simulator name="plant" source="{plant_source}">', "      <InitialValues>"]
    lines += [f"        <InitialValue variable={quoteattr(n)}>{_param_element(variables[n], v, 'x').replace('x:', '')}</InitialValue>"
              for n, v in kept.parameters.items()]
    lines += ["      </InitialValues>", "    </Simulator>", "  </Simulators>", "  <Connections>"]
    for a, ac, b, bc, factor, _ in _learning_links(wiring):
        if factor != 1.0:
            raise ExportError(f"{wiring.plant_path.name}: {a}.{ac} -> {b}.{bc} needs a factor of {factor:g}, which "
                              "this OSP export does not write; use --system ssp")
        lines.append(f"    <VariableConnection><Variable simulator=\"{a}\" name={quoteattr(ac)}/>"
                     f"<Variable simulator=\"{b}\" name={quoteattr(bc)}/></VariableConnection>")
    lines += ["  </Connections>", "</OspSystemStructure>", ""]
    return "\n".join(lines)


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
    task = learner_task(run_dir, method)
    reps = int(repetitions or task.iterations)
    wiring = _wiring(task.start)
    plant_name = wiring.plant_md.coSimulation.modelIdentifier + ".fmu"
    if plant_name == LEARNER + ".fmu":
        plant_name = "plant_" + plant_name
    base = task.start.run_dir / "export" / f"{safe_name(task.start.method)}_learning"
    out = Path(out) if out else Path(str(base) + (".ssp" if kind == "ssp" else "_osp"))
    if kind == "osp":
        out.mkdir(parents=True, exist_ok=True)
        write_learner(task, out / (LEARNER + ".fmu"), 2, reps)
        (out / plant_name).write_bytes(wiring.plant_path.read_bytes())
        xml = out / "OspSystemStructure.xml"
        xml.write_text(learning_osp_description(task, wiring, LEARNER + ".fmu", plant_name))
        return xml
    out.parent.mkdir(parents=True, exist_ok=True)
    learner = out.with_name(out.name + ".learner.tmp")
    partial = out.with_name(out.name + ".part")
    try:
        write_learner(task, learner, 2, reps)
        ssd = learning_system_description(task, wiring, f"resources/{LEARNER}.fmu", f"resources/{plant_name}", reps)
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("SystemStructure.ssd", ssd)
            z.write(learner, f"resources/{LEARNER}.fmu")
            z.write(wiring.plant_path, f"resources/{plant_name}")
        partial.replace(out)
    finally:
        learner.unlink(missing_ok=True)
        partial.unlink(missing_ok=True)
    return out
