"""Untrusted inputs never run code: scenario files (fuzzed), model files, FMU archives."""
import string

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from reflearn import scenario
from reflearn.fmi.archive import UnsafeArchive, safe_extract
from reflearn.dnn.network import ModelError, Network
from reflearn.scenario import SCHEMA, ScenarioError

KEYS = sorted({k for sec in SCHEMA.values() for k in (sec[0] if isinstance(sec, list) else sec)} | {"bogus", "x_r"})
SECTIONS = list(SCHEMA) + ["extra"]
values = st.recursive(
    st.none() | st.booleans() | st.integers(-10 ** 6, 10 ** 6) | st.floats(allow_nan=True) |
    st.text(string.printable, max_size=12),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.sampled_from(KEYS), children, max_size=3),
    max_leaves=8)
tables = st.dictionaries(st.sampled_from(KEYS), values, max_size=6)
documents = st.dictionaries(st.sampled_from(SECTIONS), tables | st.lists(tables, max_size=2) | values, max_size=5)

FUZZ = settings(max_examples=400, derandomize=True, deadline=None, suppress_health_check=list(HealthCheck))


@FUZZ
@given(documents)
def test_fuzzed_scenario_tables_resolve_or_raise_scenario_error(doc):
    try:
        resolved = scenario.parse(doc, file="fuzz.toml")
    except ScenarioError as e:
        assert str(e).startswith("fuzz.toml: ")
        return
    assert resolved.run.iterations >= 1 and resolved.methods


@FUZZ
@given(st.text(string.printable, max_size=200))
def test_fuzzed_scenario_text_never_crashes_the_parser(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("fuzz") / "s.toml"
    path.write_text(text)
    try:
        scenario.load(path)
    except ScenarioError:
        pass


def test_a_scenario_cannot_name_code_to_run(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("[run]\nname='x'\n[[method]]\nname='m'\nlearner='os.system'\n")
    with pytest.raises(ScenarioError, match="expected one of"):
        scenario.load(path)


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_network_file_that_runs_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    with open(tmp_path / "network.npz", "wb") as f:
        np.savez(f, W0=np.array([_Payload(str(marker))], dtype=object))
    with pytest.raises(ModelError, match="network.npz: not a plain-array network file"):
        Network.load(tmp_path)
    assert not marker.exists()
    # the same file does run code when loaded the unsafe way: the test is not vacuous
    with np.load(tmp_path / "network.npz", allow_pickle=True) as z:
        z["W0"]
    assert marker.exists()


def test_an_fmu_with_a_path_traversal_entry_writes_nothing(tmp_path):
    import zipfile
    evil = tmp_path / "evil.fmu"
    with zipfile.ZipFile(evil, "w") as z:
        z.writestr("modelDescription.xml", "<x/>")
        z.writestr("../../outside.txt", "gotcha")
    target = tmp_path / "deep" / "extract"
    with pytest.raises(UnsafeArchive, match="outside the extraction folder"):
        safe_extract(evil, target)
    assert not target.exists() and not (tmp_path / "outside.txt").exists()


def test_an_fmu_with_a_symlink_is_refused(tmp_path):
    import stat
    import zipfile
    evil = tmp_path / "link.fmu"
    with zipfile.ZipFile(evil, "w") as z:
        info = zipfile.ZipInfo("binaries/linux64/x.so")
        info.external_attr = (stat.S_IFLNK | 0o777) << 16
        z.writestr(info, "/etc/passwd")
    with pytest.raises(UnsafeArchive, match="symbolic link"):
        safe_extract(evil, tmp_path / "out")


def test_the_childs_default_limits_are_the_plant_sections():
    """fmi.isolation's defaults (for children no scenario configures: the learner FMU's own, validate's probe) are
    [plant]'s, which sits a layer above it and cannot be imported there."""
    from reflearn.fmi import isolation
    from reflearn.scenario import PlantSpec
    keys = PlantSpec.KEYS
    assert isolation.MEMORY_LIMIT == keys["memory_limit"].default * 1024 ** 2
    assert (isolation.STEP_TIMEOUT, isolation.ITERATION_TIMEOUT) == (keys["step_timeout"].default,
                                                                     keys["iteration_timeout"].default)
