"""The behaviour checks of `reflearn validate`, run in a child process.

A vendor's binary may crash, hang or call exit(); in this process that only ends this
process. Progress goes to stderr one phase a line (so the parent can say where it died);
the result is one JSON object on stdout.

    python -m reflearn.tools.probe FMU --map SIGNAL=NAME ... [--scale SIGNAL=FACTOR ...] [--step SECONDS]
                                       [--param NAME=VALUE ...]   (the FMU's parameters, e.g. a scenario's)
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from ..fmi.component import FmuComponent, VariableMap


def phase(name: str) -> None:
    print(f"phase: {name}", file=sys.stderr, flush=True)


def probe(path: str, names: dict, scales: dict, unzipdir: str | None = None, step: float | None = None,
          parameters: dict | None = None) -> dict:
    phase("instantiate and initialise")
    comp = FmuComponent(path, VariableMap(names, scales), parameters, inputs=("x_r",), outputs=("x",),
                        unzipdir=unzipdir, step=step)
    ts = comp.step
    n = int(round(0.2 / ts))            # 0.2 s runs
    step_amp = 1.0                      # um
    res = {"sample_time": ts}
    phase("small step")
    x_r = np.where(np.arange(n) * ts >= 0.01, step_amp, 0.0)
    a = comp.simulate({"x_r": x_r})["x"]
    phase("repeat the small step (after reset)")
    b = comp.simulate({"x_r": x_r})["x"]
    phase("slow sine")
    t = np.arange(n) * ts
    sine = comp.simulate({"x_r": 5.0 * np.sin(2 * np.pi * 2.0 * t)})["x"]
    comp.close()
    i0 = int(round(0.01 / ts))
    before = a[:i0]
    tail = a[n // 2:]
    noise = float(np.std(tail - np.polyval(np.polyfit(t[n // 2:], tail, 1), t[n // 2:])))
    res["measured_noise_rms"] = noise
    res["initial_output"] = float(a[0])
    res["reset_initial_output"] = float(b[0])
    res["finite"] = bool(np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(np.isfinite(sine)))
    res["max_abs_output"] = float(np.nanmax(np.abs(np.concatenate([a, b, sine]))))
    res["static_gain"] = float(np.mean(tail) - np.mean(before)) / step_amp
    res["repeat_max_diff"] = float(np.nanmax(np.abs(a - b)))
    res["sine_error_rms"] = float(np.sqrt(np.nanmean((sine - 5.0 * np.sin(2 * np.pi * 2.0 * t)) ** 2)))
    moved = np.nonzero(np.abs(a[i0:] - np.mean(before)) > max(5 * noise, 0.02 * step_amp))[0]
    res["delay_s"] = float(moved[0] * ts) if len(moved) else None
    rise = [np.nonzero(a[i0:] - np.mean(before) >= f * step_amp * res["static_gain"])[0] for f in (0.1, 0.9)]
    if res["static_gain"] > 0.5 and len(rise[0]) and len(rise[1]):
        t_rise = max((rise[1][0] - rise[0][0]) * ts, ts)
        res["bandwidth_hz"] = 0.35 / t_rise    # first-order estimate from the 10-90 % rise time
    else:
        res["bandwidth_hz"] = None
    phase("done")
    return res


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("fmu")
    p.add_argument("--map", action="append", default=[])
    p.add_argument("--scale", action="append", default=[])
    p.add_argument("--unzipdir")
    p.add_argument("--step", type=float)
    p.add_argument("--param", action="append", default=[])
    a = p.parse_args(argv)
    names = dict(m.split("=", 1) for m in a.map)
    scales = {k: float(v) for k, v in (s.split("=", 1) for s in a.scale)}
    out = os.fdopen(os.dup(sys.stdout.fileno()), "w")     # the answer's own channel: an FMU may close stdout
    try:
        res = probe(a.fmu, names, scales, a.unzipdir, a.step, {k: json.loads(v) for k, v in
                                                                (q.split("=", 1) for q in a.param)})
    except Exception as e:      # a clean failure, reported as such
        res = {"error": f"{type(e).__name__}: {e}"}
    print(json.dumps(res), file=out, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
