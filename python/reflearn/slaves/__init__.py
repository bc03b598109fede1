"""Python slaves packaged as FMI 2.0 co-simulation FMUs with pythonfmu.

Each module here is a pythonfmu script; reflearn.slave_fmus builds it into an FMU. The FMU
runs this Python code: its host needs a CPython (3.11) with reflearn, numpy, scipy and
onnxruntime installed (`pip install reflearn`), found by pythonfmu's loader. For a host
without Python, `reflearn export` will build self-contained C FMUs.
"""
