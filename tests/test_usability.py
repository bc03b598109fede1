"""What a user of another FMI host trips over first (issue 16), on the real built FMUs."""
import numpy as np
import pytest
from fmpy import simulate_fmu

TS = 1e-4
PARAMS = {"x_r": 10.0, "dist_amp": 0.5, "dist_freq": 170.0}   # a step and a sampled disturbance


def _sim(fmu, stop, h):
    return simulate_fmu(str(fmu), stop_time=stop, output_interval=h, start_values=PARAMS, output=["x", "u"])


def _aligned_at(aligned, times):
    """The sample-aligned run's outputs at the last controller sample at or before each time."""
    k = np.floor(np.asarray(times) / TS + 1e-6).astype(int)
    assert np.allclose(aligned["time"][k], k * TS)
    return aligned["x"][k], aligned["u"][k]


# --- item 1: any communication step h > 0 --------------------------------------------------

@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("h", [1.5e-4, 3.3e-5])
def test_any_step_size_gives_the_sample_aligned_outputs(fmus, version, h):
    aligned = _sim(fmus[version], 0.02, TS)
    other = _sim(fmus[version], 0.02, h)
    assert abs(other["time"][-1] - 0.02) < 1e-12 and len(other) == int(np.ceil(0.02 / h - 1e-9)) + 1   # a short last step too
    x, u = _aligned_at(aligned, other["time"])
    assert np.array_equal(other["x"], x) and np.array_equal(other["u"], u)
    common = np.isclose(other["time"] / TS, np.round(other["time"] / TS), atol=1e-6, rtol=0)
    assert common.sum() >= 3 and np.ptp(other["x"]) > 1.0


@pytest.mark.parametrize("version", [2, 3])
def test_a_short_last_step(fmus, version):
    aligned = _sim(fmus[version], 0.001, TS)
    short = _sim(fmus[version], 0.00105, TS)        # ten steps of 1e-4 s, then one of 5e-5 s
    assert len(short) == 12 and abs(short["time"][-1] - 0.00105) < 1e-12
    assert np.array_equal(short["x"][:11], aligned["x"]) and short["x"][-1] == aligned["x"][-1]


def test_libcosim_at_1_ms(fmus):
    from reflearn.fmi.libcosim import run_libcosim
    aligned = _sim(fmus[2], 0.02, TS)
    n = 21
    params = {k: v for k, v in PARAMS.items() if k != "x_r"}
    theirs = run_libcosim(fmus[2], {"x_r": np.full(n, 10.0)}, ["x", "u"], 1e-3, parameters=params)
    assert np.array_equal(theirs["x"][1:], aligned["x"][10::10]) and np.array_equal(theirs["u"][1:], aligned["u"][10::10])
