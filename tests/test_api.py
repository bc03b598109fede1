"""The Python API (reflearn.run / validate / identify) on the real bundled FMUs."""
import pytest

import reflearn
from reflearn.scenario import ScenarioError

SCENARIO = """
[run]
name = "api"
iterations = 5
[trajectory]
duration = 0.3
[[method]]
name = "PID"
[[method]]
name = "Online"
learner = "rbfnn"
"""


def test_run_returns_the_result_with_keys_as_keywords(fmus, tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    result = reflearn.run(path, out=tmp_path / "run", run__iterations=3, overrides={"trajectory.seed": 1001})
    assert result.methods == ["PID", "Online"] and result.folder == tmp_path / "run"
    assert result.scenario.run.iterations == 3 and result.scenario.trajectory.seed == 1001
    e = result.e_rms("Online")
    assert len(e) == 3 and e[2] < 0.5 * e[0]
    sig = result.signals("Online")
    assert {"time", "x_d", "x_r", "x"} <= set(sig) and len(sig["x"]) == result.metrics.samples
    assert result.plot().get_ylabel() == "e_rms [um]"
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="pip install pandas"):
            result.to_pandas()
    else:
        assert len(result.to_pandas()) == 6
    with pytest.raises(KeyError, match="no method 'Hybrid'"):
        result.e_rms("Hybrid")


def test_a_bad_key_is_a_scenario_error_naming_it(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    with pytest.raises(ScenarioError, match=r"run\.iterations"):
        reflearn.run(path, run__iterations=0)
    with pytest.raises(TypeError, match="not a TOML value"):
        reflearn.run(path, run__iterations=object())


def test_validate_and_identify(fmus, tmp_path):
    rep = reflearn.validate(fmus[2])
    assert rep.ok
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    summary = reflearn.identify(path, out=tmp_path / "ident", identify__duration=0.5)
    assert (tmp_path / "ident" / "identify.json").exists() and summary
