"""Editing a built FMU's modelDescription.xml as an XML tree (ElementTree), never as text:
start values of variables, their units and unit definitions, the DefaultExperiment and FMI 3's
fixedInternalStepSize. Used by the exports that fill our template FMUs (fmi.build.repack)."""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET


class DescriptionError(ValueError):
    """A requested edit the description does not allow (no such variable, a value of the wrong type)."""


def _format(value, kind: str) -> str:
    if kind in ("Integer", "Int32", "Enumeration"):
        if float(value) != int(value):
            raise DescriptionError(f"value {value!r} is not an integer")
        return str(int(value))
    if kind == "Boolean":
        return str(bool(value)).lower()
    if kind == "String":
        return str(value)
    v = float(value)
    if not math.isfinite(v):
        raise DescriptionError(f"value {value!r} is not finite")
    return repr(v)


def _typed(var, fmi_version: int):
    """The element that carries start / unit: FMI 2's type child, FMI 3's variable itself."""
    return (next(iter(var)), next(iter(var)).tag) if fmi_version == 2 else (var, var.tag)


def editor(fmi_version: int, where: str, *, starts: dict | None = None, causality: str | None = None,
           units: dict | None = None, unit_defs: dict | None = None, experiment: dict | None = None,
           fixed_step: float | None = None):
    """A function xml -> xml that applies the edits; `where` names the description in errors.

    starts: variable -> start value (formatted by the variable's type; with `causality`, every
    one must have it). units: variable -> unit name; unit_defs: unit name -> factor to metres, or
    the BaseUnit's attributes (added to UnitDefinitions when missing; a unit of metres other than um
    gets the display unit um, and the variables in it displayUnit="um"). experiment:
    DefaultExperiment attributes."""
    starts, units, unit_defs = dict(starts or {}), dict(units or {}), dict(unit_defs or {})
    shown = {name: f for name, base in unit_defs.items() if (f := _um_per_unit(name, base)) is not None}

    def edit(xml: str) -> str:
        root = ET.fromstring(xml)
        if unit_defs:
            defs = root.find("UnitDefinitions")
            if defs is None:
                defs = ET.Element("UnitDefinitions")      # the schema's order: before all of these
                after = [e for e in root if e.tag in ("TypeDefinitions", "LogCategories", "DefaultExperiment",
                                                      "VendorAnnotations", "ModelVariables")]
                root.insert(list(root).index(after[0]), defs)
            for name, base in unit_defs.items():
                unit = next((u for u in defs if u.get("name") == name), None)
                if unit is None:
                    unit = ET.SubElement(defs, "Unit", name=name)
                    ET.SubElement(unit, "BaseUnit", **_base_unit(base))
                if name in shown and not any(d.get("name") == DISPLAY_POSITION for d in unit.iter("DisplayUnit")):
                    ET.SubElement(unit, "DisplayUnit", name=DISPLAY_POSITION, factor=repr(shown[name]))
        found = set()
        for var in root.find("ModelVariables"):
            name = var.get("name")
            typed, kind = _typed(var, fmi_version)
            if name in units:
                typed.set("unit", units[name])
                if units[name] in shown:
                    typed.set("displayUnit", DISPLAY_POSITION)
            if name in starts:
                if causality and var.get("causality") != causality:
                    raise DescriptionError(f"{where}: {name!r} is not a {causality}")
                try:
                    typed.set("start", _format(starts[name], kind))
                except DescriptionError as e:
                    raise DescriptionError(f"{where}: {name}: {e}") from None
                found.add(name)
        missing = set(starts) - found
        if missing:
            raise DescriptionError(f"{where}: no variable {', '.join(sorted(missing))}")
        if experiment:
            exp = root.find("DefaultExperiment")
            if exp is None:
                exp = ET.SubElement(root, "DefaultExperiment")
            exp.attrib.update({k: repr(float(v)) for k, v in experiment.items()})
        if fixed_step is not None and fmi_version == 3:
            root.find("CoSimulation").set("fixedInternalStepSize", repr(float(fixed_step)))
        ET.indent(root, "  ")
        return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
    return edit


DISPLAY_POSITION = "um"     # how a position in another unit of metres (m, mm) is shown


def _base_unit(base) -> dict:
    """A unit_defs entry as BaseUnit attributes: given as they are, or a factor to metres."""
    return base if isinstance(base, dict) else {"m": "1", "factor": repr(float(base))}


def _um_per_unit(name: str, base) -> float | None:
    """um per unit of a unit of metres other than um (its BaseUnit m = 1, no offset), else None."""
    attrs = _base_unit(base)
    if name == DISPLAY_POSITION or {k for k in attrs if k != "factor"} != {"m"} or str(attrs["m"]) != "1":
        return None
    return float(attrs.get("factor", 1.0)) / 1e-6


START_VALUES = "start_values.txt"     # under resources/: what our binaries apply at instantiation (fmus/common)


def parameter_starts(xml: str) -> dict[str, str]:
    """The start value of every parameter of a modelDescription.xml, as the XML's text."""
    root = ET.fromstring(xml)
    version = int(float(root.get("fmiVersion", "2")))
    starts = {}
    for var in root.find("ModelVariables"):
        if var.get("causality") != "parameter":
            continue
        typed, _ = _typed(var, version)
        start = typed.get("start")
        if start is None and typed.find("Start") is not None:      # an FMI 3 String's <Start value=.../>
            start = typed.find("Start").get("value")
        if start is not None:
            starts[var.get("name")] = start
    return starts


def start_values_file(xml: str, where: str) -> bytes:
    """resources/start_values.txt of an FMU of ours: one "NAME<TAB>VALUE" line per parameter of its (edited)
    modelDescription.xml. The binaries apply it over their compiled start values when instantiated and reset,
    so that a host that sets nothing runs what the XML says (fmus/common/instance.c)."""
    lines = []
    for name, text in parameter_starts(xml).items():
        if any(c in text for c in "\t\r\n"):
            raise DescriptionError(f"{where}: the start value of {name!r} holds a tab or a line break")
        lines.append(f"{name}\t{text}\n")
    return "".join(lines).encode()
