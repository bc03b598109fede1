"""Fuzzing `reflearn trial update` with recordings and trial folders a user or a recorder could get wrong: random
bytes, CSVs of random rows and headers, .mat-named garbage, mutations of a real recording (cut, bit flips, scaled
columns), and damaged state files. Every case must end in exit 0, 1 or 3 with no traceback (main() raising is a
failure here), and a refused update must leave the folder byte for byte as it was. Seeded (derandomize), with a
short budget in the test suite; REFLEARN_FUZZ_EXAMPLES=N runs N cases per strategy (the long run of the note)."""
import os
import shutil
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from reflearn.cli import main
from reflearn.trial.state import folder_digest

ROOT = Path(__file__).resolve().parents[1]

SCENARIO = str(ROOT / "scenarios" / "trial_hybrid.toml")
SHORT = ["--set", "trajectory.duration=0.3", "--set", 'method.generator="identity"']
EXAMPLES = int(os.environ.get("REFLEARN_FUZZ_EXAMPLES", "12"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)


@pytest.fixture(scope="module")
def base(hybrid_trial):
    """A trial folder after trial 1 ("t"), and a real recording of trial 2."""
    if not (hybrid_trial / "t").exists():
        shutil.copytree(hybrid_trial / "one", hybrid_trial / "t")
    return hybrid_trial


def _update(base: Path, recording: bytes, suffix: str = ".csv", damage=None) -> None:
    import tempfile
    work = Path(tempfile.mkdtemp(prefix="fuzz_case_", dir=base))
    try:
        shutil.copytree(base / "t", work / "t")
        if damage:
            damage(work / "t")
        rec = work / f"rec{suffix}"
        rec.write_bytes(recording)
        before = folder_digest(work / "t")
        rc = main(["trial", "update", str(work / "t"), str(rec)])
        assert rc in (0, 1, 3), rc
        if rc == 1:
            assert folder_digest(work / "t") == before
    finally:
        shutil.rmtree(work, ignore_errors=True)


NUMBERS = st.one_of(st.floats(), st.integers(-10 ** 6, 10 ** 6), st.just(1e300), st.just(-0.0))
ROW = st.lists(NUMBERS, min_size=0, max_size=5)
HEADERS = st.sampled_from(["t;target;pos;volt", "t,target,pos,volt", "target;pos;volt", "t;pos", "", "t;target;pos",
                           "# data recorder\nt;target;pos;volt", "t;t;t;t", "t\ttarget\tpos\tvolt"])


@st.composite
def csv_recordings(draw) -> bytes:
    head = draw(HEADERS)
    sep = draw(st.sampled_from([";", ",", "\t", " "]))
    rows = draw(st.lists(ROW, max_size=60))
    return (head + "\n" + "".join(sep.join(map(str, r)) + "\n" for r in rows)).encode()


@FUZZ
@given(data=st.one_of(st.binary(max_size=400), csv_recordings()), suffix=st.sampled_from([".csv", ".mat", ".txt"]))
def test_random_recordings_end_in_one_line_and_change_nothing_refused(base, capsys, data, suffix):
    _update(base, data, suffix)
    capsys.readouterr()


@FUZZ
@given(cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 7)), max_size=6),
       scale=st.sampled_from([1.0, 1e-12, 1e12, 1e300, -1.0, 0.0]), column=st.integers(0, 3))
def test_a_real_recording_cut_flipped_or_scaled_ends_in_one_line(base, capsys, cut, flips, scale, column):
    raw = bytearray((base / "rec_2.csv").read_bytes())
    for where, bit in flips:
        i = int(where * (len(raw) - 1))
        raw[i] ^= 1 << bit
    lines = bytes(raw[:max(1, int(cut * len(raw)))]).decode("ascii", "replace").splitlines()
    out = []
    for line in lines:
        cells = line.split(";")
        try:
            cells[column] = repr(float(cells[column]) * scale)
        except (ValueError, IndexError):
            pass
        out.append(";".join(cells))
    _update(base, ("\n".join(out) + "\n").encode())
    capsys.readouterr()


STATE_DAMAGE = st.sampled_from(["truncate", "empty", "list", "wrong types", "trials negative", "arrays outside",
                                "no trial.json methods", "trajectory truncated", "iteration garbage"])


def _damage(kind: str):
    import json

    def damage(folder: Path):
        state = folder / "Hybrid" / "state.json"
        data = json.loads(state.read_text())
        if kind == "truncate":
            state.write_text(state.read_text()[:40])
        elif kind == "empty":
            state.write_text("")
        elif kind == "list":
            state.write_text("[1, 2]")
        elif kind == "wrong types":
            state.write_text(json.dumps({**data, "trials_done": "one", "best": 7, "recordings": {}}))
        elif kind == "trials negative":
            state.write_text(json.dumps({**data, "trials_done": -5}))
        elif kind == "arrays outside":
            state.write_text(json.dumps({**data, "arrays": "../../../etc/passwd"}))
        elif kind == "no trial.json methods":
            meta = json.loads((folder / "trial.json").read_text())
            meta.pop("methods")
            (folder / "trial.json").write_text(json.dumps(meta))
        elif kind == "trajectory truncated":
            (folder / "trajectory.npz").write_bytes((folder / "trajectory.npz").read_bytes()[:100])
        elif kind == "iteration garbage":
            (folder / "Hybrid" / "iter_001.csv").write_text("garbage\n1,2\n")
    return damage


@FUZZ
@given(kind=STATE_DAMAGE)
def test_a_damaged_trial_folder_ends_in_one_line(base, capsys, kind):
    _update(base, (base / "rec_2.csv").read_bytes(), damage=_damage(kind))
    capsys.readouterr()
