"""reflearn: learn a better reference for a closed-loop motion stage (Li et al. 2022),
packaged as FMI co-simulation components.

The Python API (reflearn.api; imported when first used, so that `import reflearn` stays light):
``reflearn.run(scenario, **keys) -> RunResult``, ``reflearn.validate(fmu, map)``,
``reflearn.identify(scenario)``.
"""
__version__ = "0.1.0"
__all__ = ["run", "validate", "identify", "RunResult", "__version__"]


def __getattr__(name):
    if name in ("run", "validate", "identify", "RunResult"):
        from . import api
        return getattr(api, name)
    raise AttributeError(f"module 'reflearn' has no attribute {name!r}")
