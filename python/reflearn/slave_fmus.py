"""Build the Python slaves in reflearn.slaves into FMUs (pythonfmu)."""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

SLAVES = Path(__file__).parent / "slaves"


def build_rbfnn_learner_fmu(out: str | Path) -> Path:
    """FMI 2.0 CS FMU of the online RBFNN learner (reflearn/slaves/rbfnn_learner.py)."""
    from pythonfmu.builder import FmuBuilder
    out = Path(out)
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "ReflearnRbfnnLearner.py"
        shutil.copy(SLAVES / "rbfnn_learner.py", script)
        built = FmuBuilder.build_FMU(script, dest=tmp)
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(built), out)
    return out
