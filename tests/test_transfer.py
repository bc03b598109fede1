"""A method started from a reference learnt on another task (generator = "reference", reflearn.transfer): the
source task's learnt reference carried to the same waveform at another amplitude, rate or offset, on the real
bundled PiezoStage, from the real run folder the source run wrote (and from a CSV of it).

Measured here (first trial, nm; source: a 100 Hz sine over 0-20 um learnt by linear inverse + norm-optimal ILC
to 2.5 nm): 0-40 um: PID 9100, linear inverse 813, transferred 776; 150 Hz: 4875, 338, 236; offset 20 um (an
approach move first): 4291, 216, 107. The amplitude row gains least: the stage's Bouc-Wen hysteresis does not
grow in proportion to the amplitude, and the carried part is scaled in proportion."""
import numpy as np
import pytest

from reflearn import scenario
from reflearn.master import run_scenario
from reflearn.results import RunFolder, write_signals
from reflearn.scenario import ScenarioError
from reflearn.transfer import FIT_TOLERANCE, ReferenceTransfer, Source, TransferError, fit_map, read_source
from reflearn.ident.inverse import LinearInverseGenerator
from reflearn.waves import wave

SINE = {"frequency": 100.0, "amplitude": 10.0, "periods": 10}
HEAD = """
[run]
name = "{name}"
iterations = {iterations}
signals = "npz"
[plant]
fmu = "bundled:PiezoStage"
[trajectory]
kind = "{kind}"
wave = {wave}
"""


def _toml(params: dict) -> str:
    return "{ " + ", ".join(f"{k} = {v!r}" for k, v in params.items()) + " }"


def _run(folder, name, methods, kind="sine", params=SINE, iterations=1):
    path = folder / f"{name}.toml"
    path.write_text(HEAD.format(name=name, iterations=iterations, kind=kind, wave=_toml(params)) + methods)
    return RunFolder(run_scenario(scenario.load(path), file=str(path), quiet=True)).read_metrics()


@pytest.fixture(scope="module")
def source(fmus, tmp_path_factory):
    """A 100 Hz sine over 0-20 um learnt by the combined method (4 trials), in its own folder."""
    folder = tmp_path_factory.mktemp("transfer")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(folder)
        _run(folder, "src", '[[method]]\nname = "Combined"\ngenerator = "linear_inverse"\n'
                            'learner = "ilc_norm_optimal"\n', iterations=4)
    return folder


TRANSFERRED = """
[[method]]
name = "PID"
[[method]]
name = "Linear-inverse"
generator = "linear_inverse"
[[method]]
name = "Transferred"
generator = "reference"
generator_options = { source = "results/src" }
"""


@pytest.mark.parametrize("change, params, gain", [
    ("2x amplitude", {**SINE, "amplitude": 20.0}, 1.0),
    ("1.5x rate", {**SINE, "frequency": 150.0}, 0.8),
    ("offset with an approach move", {**SINE, "offset": 20.0}, 0.6)])
def test_a_changed_task_starts_better_than_the_pid_and_the_linear_inverse(source, monkeypatch, change, params, gain):
    monkeypatch.chdir(source)
    ms = _run(source, "changed", TRANSFERRED, params=params).methods
    first = {n: ms[n].iterations[0].e_rms for n in ("PID", "Linear-inverse", "Transferred")}
    assert ms["Transferred"].status == "done", ms["Transferred"].message
    assert first["Transferred"] < first["PID"] / 10, first
    assert first["Transferred"] < gain * first["Linear-inverse"], first


def _source_model(source):
    return str(next((source / "models").glob("ident-*/x_r.json")).with_suffix(""))


def test_at_the_same_rate_the_reference_is_the_learnt_one_scaled_and_shifted(source):
    src = read_source(source / "results" / "src")
    gen = ReferenceTransfer(str(source / "results" / "src"), LinearInverseGenerator(_source_model(source)))
    x_r = gen.generate(src.t, 2.0 * src.x_d + 5.0).x_r
    want = 2.0 * src.x_r + 5.0 - 2.0 * (src.x_r[0] - src.x_d[0])
    assert (gen.map.amplitude, gen.map.offset, gen.map.rate) == pytest.approx((2.0, 5.0, 1.0), rel=1e-5)
    assert np.max(np.abs(x_r - want)) < 1e-4 * np.ptp(want)


def test_the_map_finds_amplitude_offset_and_rate_of_a_wave():
    base, faster = wave("triangle", {"frequency": 50.0, "amplitude": 10.0, "periods": 4}, 1e-4), \
        wave("triangle", {"frequency": 75.0, "amplitude": 15.0, "offset": 40.0, "periods": 4}, 1e-4)
    span = lambda w: (float(w.t[w.moving.start]), float(w.t[w.moving.stop - 1]))
    src = Source(base.t, base.x, base.x, "base", span(base))
    m = fit_map(src, faster.t, faster.x, span(faster))
    assert (m.amplitude, m.offset, m.rate) == pytest.approx((1.5, 25.0, 1.5), rel=1e-3)
    assert m.misfit < 1e-3
    other = wave("sine", {"frequency": 75.0, "amplitude": 15.0, "periods": 4}, 1e-4)
    assert fit_map(src, other.t, other.x, span(other)).misfit > FIT_TOLERANCE


def test_a_csv_of_the_learnt_reference_carries_as_the_run_folder_does(source, tmp_path):
    src = read_source(source / "results" / "src")
    csv = tmp_path / "learnt.csv"
    write_signals(csv, {"time": src.t, "x_d": src.x_d, "x_r": src.x_r})
    wave_span = src.span
    inverse = LinearInverseGenerator(_source_model(source))
    from_csv, from_run = (ReferenceTransfer(str(p), inverse, span=wave_span) for p in (csv, source / "results" / "src"))
    from_csv.source.span = wave_span          # a CSV has no scenario to take the wave's span from
    target = 1.5 * src.x_d
    assert np.max(np.abs(from_csv.generate(src.t, target).x_r - from_run.generate(src.t, target).x_r)) < 1e-9
    # what `reflearn export RUN --reference csv` writes is such a source too (it lacked x_d)
    from reflearn.export.reference import export_reference
    exported = ReferenceTransfer(str(export_reference(source / "results" / "src", "csv", tmp_path / "exported.csv")),
                                 inverse, span=wave_span)
    exported.source.span = wave_span
    assert np.max(np.abs(exported.generate(src.t, target).x_r - from_run.generate(src.t, target).x_r)) < 1e-9
    # and a reference-player FMU of it (its table holds x_d; read from the checked archive, never run)
    player = export_reference(source / "results" / "src", "fmu", tmp_path / "player.fmu")
    from_player = ReferenceTransfer(str(player), inverse, span=wave_span)
    from_player.source.span = wave_span
    assert np.max(np.abs(from_player.generate(src.t, target).x_r - from_run.generate(src.t, target).x_r)) < 1e-9
    import zipfile
    with zipfile.ZipFile(player) as z, zipfile.ZipFile(tmp_path / "old_player.fmu", "w") as old:
        for item in z.infolist():           # a player exported before the table held x_d
            data = z.read(item)
            if item.filename == "resources/reference.csv":
                data = "\n".join(",".join(row.split(",")[:3]) for row in data.decode().splitlines()).encode()
            old.writestr(item, data)
    with pytest.raises(TransferError,
                       match=r"old_player.fmu: resources/reference.csv: no column 'x_d'.*export it again"):
        read_source(tmp_path / "old_player.fmu")
    (tmp_path / "not.fmu").write_bytes(b"not a zip")
    with pytest.raises(TransferError, match=r"not.fmu: .*not a readable zip archive"):
        read_source(tmp_path / "not.fmu")
    write_signals(tmp_path / "no_xd.csv", {"time": src.t, "x_r": src.x_r})
    with pytest.raises(TransferError, match=r"no_xd.csv: no column 'x_d'"):
        read_source(tmp_path / "no_xd.csv")
    (tmp_path / "empty.csv").write_text("")            # numpy only warns, then fails inside genfromtxt
    with pytest.raises(TransferError, match=r"empty.csv: .*Empty input file"):
        read_source(tmp_path / "empty.csv")


def test_another_waveform_and_a_missing_source_fail_that_method_only(source, monkeypatch):
    monkeypatch.chdir(source)
    methods = TRANSFERRED + '[[method]]\nname = "Nowhere"\ngenerator = "reference"\n' \
                            'generator_options = { source = "results/none" }\n'
    ms = _run(source, "other", methods, kind="triangle", params={"frequency": 100.0, "amplitude": 10.0,
                                                                 "periods": 10}).methods
    assert ms["PID"].status == ms["Linear-inverse"].status == "done"
    assert ms["Transferred"].status == "failed"
    assert "not the source's waveform at another amplitude, offset or rate" in ms["Transferred"].message
    assert ms["Nowhere"].status == "failed" and "results/none" in ms["Nowhere"].message


def test_a_reference_method_without_a_source_or_with_an_unknown_option_is_refused(source, monkeypatch):
    monkeypatch.chdir(source)
    for options, key in [("{ }", "method.generator_options.source"),
                         ('{ source = "results/src", gain = 2.0 }', "method.generator_options")]:
        with pytest.raises(ScenarioError, match=key.replace(".", r"\.")):
            _run(source, "bad", f'[[method]]\nname = "T"\ngenerator = "reference"\n'
                                f'generator_options = {options}\n')


DNN = """
[dnn]
family = "tasks"
train_duration = 1.0
epochs = 15
patience = 5
[[method]]
name = "PID"
[[method]]
name = "Tasks-DNN"
generator = "dnn"
[[method]]
name = "DNN-transferred"
generator = "dnn_reference"
generator_options = { source = "results/src" }
"""


def test_dnn_reference_carries_what_was_learnt_beyond_the_dnn(source, monkeypatch):
    """generator = "dnn_reference": the DNN's reference for the changed task plus the source's learnt residual
    over the DNN. On the source task itself it gives the learnt reference (shifted by the residual's first
    value); on the 150 Hz task it starts better than the DNN alone and than the PID by 10x (a small DNN here;
    docs/transfer.md has the table's). An option neither the DNN nor the transfer takes is refused."""
    monkeypatch.chdir(source)
    same = _run(source, "same", DNN).methods
    kept = RunFolder(source / "results" / "src").read_iteration("Combined", 4)
    again = RunFolder(source / "results" / "same").read_iteration("DNN-transferred", 1)
    dnn = RunFolder(source / "results" / "same").read_iteration("Tasks-DNN", 1)
    shift = (kept["x_r"][0] - dnn["x_r"][0])
    assert np.max(np.abs(again["x_r"] - (kept["x_r"] - shift))) < 1e-6 * np.ptp(kept["x_r"])
    assert same["DNN-transferred"].iterations[0].e_rms < same["Tasks-DNN"].iterations[0].e_rms
    ms = _run(source, "faster", DNN, params={**SINE, "frequency": 150.0}).methods
    first = {n: ms[n].iterations[0].e_rms for n in ("PID", "Tasks-DNN", "DNN-transferred")}
    assert first["DNN-transferred"] < min(first["Tasks-DNN"], first["PID"] / 10), first
    with pytest.raises(ScenarioError, match=r"method\.generator_options"):
        _run(source, "bad", DNN.replace('{ source = "results/src" }', '{ source = "results/src", weight = 2.0 }'))



CHOSEN = DNN + """
[[method]]
name = "Transferred"
generator = "reference"
generator_options = { source = "results/src" }
[[method]]
name = "Source-DNN"
generator = "dnn"
generator_options = { from_runs = ["results/src"] }
[[method]]
name = "Source-DNN-transferred"
generator = "dnn_reference"
generator_options = { source = "results/src", from_runs = ["results/src"] }
[[method]]
name = "Chosen"
generator = "best_start"
generator_options = { source = "results/src" }
[[method]]
name = "Chosen, no source"
generator = "best_start"
"""
CARRYING = ("DNN-transferred", "Transferred", "Source-DNN-transferred")     # they refuse another waveform


@pytest.mark.parametrize("change, params, took", [
    ("offset", {**SINE, "offset": 20.0}, "Transferred"),
    ("2x amplitude", {**SINE, "amplitude": 20.0}, "Source-DNN-transferred"),
    ("1.5x rate", {**SINE, "frequency": 150.0}, "Source-DNN-transferred"),
    ("another waveform", {"frequency": 100.0, "amplitude": 10.0, "periods": 10, "kind": "triangle"}, "Source-DNN")])
def test_best_start_takes_the_start_the_tasks_map_predicts_best(source, monkeypatch, change, params, took):
    """generator = "best_start" (transfer.ChosenStart), its DNN trained with the source's run added (as
    from_runs = [source] trains it): the source's task shifted -> the reference carried over the linear inverse;
    its amplitude or rate changed -> carried over that DNN; another waveform -> that DNN; no source -> the DNN
    alone. Its first command is that start's, sample for sample; metrics.json and the report say which and why."""
    import tomllib
    monkeypatch.chdir(source)
    params = dict(params)
    kind = params.pop("kind", "sine")
    methods = CHOSEN
    if kind != "sine":
        blocks = methods.split("[[method]]")
        methods = "[[method]]".join(b for b in blocks if tomllib.loads("x=1\n" + b).get("name") not in CARRYING)
    ms = _run(source, "chosen", methods, kind=kind, params=params).methods
    folder = RunFolder(source / "results" / "chosen")
    chosen, expected = folder.read_iteration("Chosen", 1), folder.read_iteration(took, 1)
    assert np.max(np.abs(chosen["x_r"] - expected["x_r"])) < 1e-9, change
    assert ms["Chosen"].model == ms["Source-DNN"].model != ms["Tasks-DNN"].model
    start = ms["Chosen"].start
    assert start.startswith({"Transferred": "the learnt reference carried over the linear inverse",
                             "Source-DNN-transferred": "the learnt reference carried over the DNN",
                             "Source-DNN": "the DNN (the source's waveform leaves"}[took]), start
    assert ms["Chosen, no source"].start == "the DNN (no source)"
    assert np.max(np.abs(folder.read_iteration("Chosen, no source", 1)["x_r"]
                         - folder.read_iteration("Tasks-DNN", 1)["x_r"])) < 1e-9
    assert f"- Chosen started from {start}" in (source / "results" / "chosen" / "report.md").read_text()
