"""`pip install .` (not editable): the package also carries the FMU sources (fmus/) and the
FMUs and C stepper built from them at install time, in reflearn/_data/, where
reflearn.fmi.build finds them when there is no checkout around the package."""
import shutil
import sys
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent


class BuildPyWithFmus(build_py):
    def run(self):
        super().run()
        data = Path(self.build_lib) / "reflearn" / "_data"
        shutil.copytree(HERE / "fmus", data / "fmus", dirs_exist_ok=True)
        sys.path.insert(0, str(HERE / "python"))
        from reflearn.fmi import build
        build.build_all(data / "build" / "fmus", force=True, stepper_lib=data / "build" / "lib" / build.STEPPER_LIB.name)


# setuptools' own build folder beside ours (build/fmus, build/lib/libreflearn_stepper.so)
setup(cmdclass={"build_py": BuildPyWithFmus}, options={"build": {"build_base": "build/setuptools"}})
