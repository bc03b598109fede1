"""FMI 3 terminals and icon of a bundled FMU: terminalsAndIcons/terminalsAndIcons.xml and icon.png.

A model.toml's [terminals] groups variables by what they carry, e.g. a stage's

    [terminals]
    reference = { members = ["x_r", "u_ff"], description = "The commanded reference and feedforward" }
    measurement = { members = ["x"], description = "The measured position" }

Members are the model's own (internal) variable names and become each terminal member's memberName, while
variableName is the name the FMU exposes (a variant's rename: the VendorStage's setpoint is member x_r). With
matchingRule "plug" a host connecting the learner's "reference" terminal to a stage's connects x_r to x_r
and u_ff to u_ff, whatever the stage calls them. The icon is drawn here (a framed reference curve), PNG.
"""
from __future__ import annotations

import struct
import zlib
from xml.sax.saxutils import quoteattr

TERMINALS_XML = "terminalsAndIcons/terminalsAndIcons.xml"
ICON = "terminalsAndIcons/icon.png"


def check_terminals(path, terminals: dict, variables: list) -> None:
    """Each terminal has a list of members naming variables of the model, and a description."""
    from .build import BuildError
    internal = {v.internal or v.name for v in variables}
    for name, t in terminals.items():
        members = t.get("members") if isinstance(t, dict) else None
        if not isinstance(members, list) or not members or not all(isinstance(m, str) for m in members):
            raise BuildError(f"{path}: [terminals] {name}: expected {{ members = [variable names], description = "
                             f"text }}, got {t!r}")
        unknown = [m for m in members if m not in internal]
        if unknown:
            raise BuildError(f"{path}: [terminals] {name}: no variable {', '.join(map(repr, unknown))}")
        if not isinstance(t.get("description"), str) or not t["description"]:
            raise BuildError(f"{path}: [terminals] {name}: no description")


def terminals_xml(terminals: dict, variables: list) -> str:
    exposed = {v.internal or v.name: v.name for v in variables}
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<fmiTerminalsAndIcons fmiVersion="3.0">',
             "  <GraphicalRepresentation>",
             '    <CoordinateSystem x1="-100" y1="-100" x2="100" y2="100" suggestedScalingFactorTo_mm="0.1"/>',
             '    <Icon x1="-100" y1="-100" x2="100" y2="100"/>', "  </GraphicalRepresentation>", "  <Terminals>"]
    for name, t in terminals.items():
        lines.append(f'    <Terminal name={quoteattr(name)} matchingRule="plug" '
                     f'description={quoteattr(t["description"])}>')
        lines += [f'      <TerminalMemberVariable variableName={quoteattr(exposed[m])} memberName={quoteattr(m)} '
                  'variableKind="signal"/>' for m in t["members"]]
        lines.append("    </Terminal>")
    lines += ["  </Terminals>", "</fmiTerminalsAndIcons>", ""]
    return "\n".join(lines)


def icon_png(size: int = 64) -> bytes:
    """A framed blue curve on white: a reference being tracked (RGB, no text)."""
    import numpy as np
    img = np.full((size, size, 3), 255, np.uint8)
    frame, blue = (40, 40, 40), (30, 90, 200)
    img[[0, 1, -2, -1], :], img[:, [0, 1, -2, -1]] = frame, frame
    x = np.arange(4, size - 4)
    y = (size / 2 - (size / 3) * np.sin(2 * np.pi * (x - 4) / (size - 8))).astype(int)
    for dy in (-1, 0, 1):
        img[np.clip(y + dy, 0, size - 1), x] = blue
    raw = b"".join(b"\x00" + row.tobytes() for row in img)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", size, size, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw, 9)) + chunk(b"IEND", b""))
