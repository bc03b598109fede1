"""Build the Python slaves in reflearn.slaves into FMUs (pythonfmu)."""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

SLAVES = Path(__file__).parent / "slaves"


def build_dnn_generator_fmu(model_dir: str | Path, out: str | Path | None = None) -> Path:
    """FMI 2.0 CS FMU of the DNN generator in `model_dir` (model.onnx, model.json inside)."""
    from pythonfmu.builder import FmuBuilder
    model_dir = Path(model_dir)
    out = Path(out) if out else model_dir / "generator.fmu"
    for f in ("model.onnx", "model.json"):
        if not (model_dir / f).exists():
            raise FileNotFoundError(f"{model_dir / f} is missing: train the model first (`reflearn train`)")
    with tempfile.TemporaryDirectory() as tmp:
        staged = Path(tmp) / "model"
        staged.mkdir()
        for f in ("model.onnx", "model.json"):
            shutil.copy(model_dir / f, staged / f)
        script = Path(tmp) / "ReflearnDnnGenerator.py"
        shutil.copy(SLAVES / "dnn_generator.py", script)
        built = FmuBuilder.build_FMU(script, dest=tmp, project_files=[staged])
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(built), out)
    return out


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
