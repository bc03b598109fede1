"""A plant's profile: the conventions of a stage FMU that reflearn needs beyond its interface.

- axes: the axes it moves ("x", or "x" and "y"), whose signal names reflearn.axes gives;
- noise_seed_parameter: the parameter that seeds its sensor noise (a run gives each iteration a fresh seed, as real
  sensor noise does not repeat), if it has one;
- noise_rms_parameters: per axis, the parameter that gives its sensor noise [um rms] (the floor the report shows);
- open_loop_parameters: parameter values that switch its servo off (the Forward-DNN's data);
- limits: what the stage can do, per axis: stroke_x = [low, high] [um] (stroke_y ...), max_speed [um/s],
  max_accel [um/s2]; scans are checked against them;
- rest_position: where the stage rests before a run, per axis [um].

A bundled FMU declares its profile in the [profile] table of its model.toml; `reflearn build` writes it into
the FMU as resources/reflearn-profile.json, so the FMU carries it wherever it is copied. A vendor's FMU has
none: a scenario gives it as [plant.profile] (the same keys), which also overrides a bundled one key by key.
The profile is data (JSON, TOML), checked key by key; nothing in it is executed.
"""
from __future__ import annotations

import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

RESOURCE = "resources/reflearn-profile.json"
MAX_BYTES = 64 * 1024
KEYS = ("axes", "noise_seed_parameter", "noise_rms_parameters", "open_loop_parameters", "limits", "rest_position")
LIMIT_KEYS = ("max_speed", "max_accel")


class ProfileError(ValueError):
    """A profile that is not what its keys say: the message names where it came from and the key."""


@dataclass(frozen=True)
class PlantProfile:
    axes: tuple[str, ...] = ("x",)
    noise_seed: str | None = None
    noise_rms: dict = field(default_factory=dict)            # axis -> parameter name
    open_loop_parameters: dict = field(default_factory=dict)  # parameter name -> value
    limits: dict = field(default_factory=dict)               # stroke_AXIS, max_speed, max_accel
    rest_position: tuple[float, ...] = ()

    def to_dict(self) -> dict:
        return {"axes": list(self.axes), "noise_seed_parameter": self.noise_seed, "noise_rms_parameters": dict(self.noise_rms),
                "open_loop_parameters": dict(self.open_loop_parameters),
                "limits": {k: list(v) if isinstance(v, tuple) else v for k, v in self.limits.items()},
                "rest_position": list(self.rest_position)}

    def merged(self, table: dict, where: str) -> PlantProfile:
        """This profile with the keys of `table` (a scenario's [plant.profile]) in place of its own."""
        return from_dict({**self.to_dict(), **table}, where)

    def noise_floor(self, parameters: dict, axes) -> float | None:
        """The sensor-noise floor of e_rms [um] from the parameters' values (the run's, over the FMU's start
        values): one axis's noise, or for several the contour's (the root of their sum of squares); None
        where the profile names no noise parameter for an axis."""
        values = [parameters.get(self.noise_rms.get(a)) for a in axes.names]
        if None in values:
            return None
        return float(values[0]) if len(values) == 1 else float(math.sqrt(sum(float(v) ** 2 for v in values)))

    def noise_seed_for(self, parameters: dict, variables: dict, j: int) -> int | None:
        """The sensor-noise seed of iteration j: the configured seed (or the FMU's start value, or 1) + j - 1;
        None where the FMU (`variables`: name -> fmpy ModelVariable) has no noise-seed parameter."""
        if self.noise_seed not in variables:
            return None
        start = variables[self.noise_seed].start
        return int(float(parameters.get(self.noise_seed, start if start is not None else 1))) + j - 1


def from_dict(table: dict, where: str) -> PlantProfile:
    """A profile from its table, every key checked (ProfileError naming `where` and the key)."""
    def bad(key, msg):
        return ProfileError(f"{where}: {key}: {msg}")
    unknown = sorted(set(table) - set(KEYS))
    if unknown:
        raise bad(unknown[0], f"unknown key (expected one of: {', '.join(KEYS)})")
    axes = table.get("axes", ["x"])
    if not isinstance(axes, (list, tuple)) or not axes or not all(isinstance(a, str) and a.isidentifier()
                                                                   for a in axes):
        raise bad("axes", f"expected a list of axis names such as [\"x\", \"y\"], got {axes!r}")
    seed = table.get("noise_seed_parameter")
    if seed is not None and not isinstance(seed, str):
        raise bad("noise_seed_parameter", f"expected a parameter name, got {seed!r}")
    for key in ("noise_rms_parameters", "open_loop_parameters", "limits"):
        if not isinstance(table.get(key, {}), dict):
            raise bad(key, f"expected a table, got {table[key]!r}")
    noise = dict(table.get("noise_rms_parameters", {}))
    for a, name in noise.items():
        if a not in axes or not isinstance(name, str):
            raise bad(f"noise_rms_parameters.{a}", f"expected an axis of {list(axes)} -> a parameter name, got {name!r}")
    params = dict(table.get("open_loop_parameters", {}))
    for k, v in params.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise bad(f"open_loop_parameters.{k}", f"expected a number, got {v!r}")
    limits = _limits(table.get("limits", {}), axes, bad)
    rest = table.get("rest_position", [])
    if not isinstance(rest, (list, tuple)) or len(rest) not in (0, len(axes)) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in rest):
        raise bad("rest_position", f"expected one number per axis {list(axes)} [um], got {rest!r}")
    return PlantProfile(tuple(axes), seed, noise, params, limits, tuple(float(v) for v in rest))


def _limits(table: dict, axes, bad) -> dict:
    out = {}
    strokes = {f"stroke_{a}" for a in axes}
    for k, v in table.items():
        if k in strokes:
            if not (isinstance(v, (list, tuple)) and len(v) == 2 and all(isinstance(b, (int, float)) and
                                                                        math.isfinite(b) for b in v) and v[0] < v[1]):
                raise bad(f"limits.{k}", f"expected [low, high] [um] with low < high, got {v!r}")
            out[k] = (float(v[0]), float(v[1]))
        elif k in LIMIT_KEYS:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise bad(f"limits.{k}", f"expected a positive number, got {v!r}")
            out[k] = float(v)
        else:
            raise bad(f"limits.{k}", f"unknown limit (expected {', '.join(sorted(strokes) + list(LIMIT_KEYS))})")
    return out


def read(fmu: str | Path) -> PlantProfile | None:
    """The profile an FMU carries (resources/reflearn-profile.json), or None (also for a file that is not a
    zip archive: the FMU's loader refuses it, with its own message). Read as data, size-limited."""
    if not Path(fmu).is_file():     # a folder or a device (/dev/zero would be read forever): the loader says so
        return None
    try:
        z = zipfile.ZipFile(fmu)
    except (OSError, zipfile.BadZipFile):
        return None
    try:
        with z:
            try:
                info = z.getinfo(RESOURCE)
            except KeyError:
                return None
            if info.file_size > MAX_BYTES:
                raise ProfileError(f"{fmu}: {RESOURCE}: {info.file_size} bytes, more than {MAX_BYTES}")
            table = json.loads(z.read(info).decode("utf-8"))
    except (OSError, zipfile.BadZipFile, UnicodeDecodeError, ValueError) as e:     # a damaged member
        if isinstance(e, ProfileError):
            raise
        raise ProfileError(f"{fmu}: {RESOURCE}: not readable ({e})") from None
    if not isinstance(table, dict):
        raise ProfileError(f"{fmu}: {RESOURCE}: expected a JSON object")
    return from_dict(table, f"{fmu}: {RESOURCE}")
