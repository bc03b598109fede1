#!/usr/bin/env bash
# Set up a fresh machine: system packages where we can, a virtual environment in .venv,
# the reflearn package (editable) with its test extras, and the FMUs.
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v x86_64-w64-mingw32-gcc >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing gcc-mingw-w64-x86-64 for the win64 FMU binaries"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq gcc-mingw-w64-x86-64 >/dev/null) \
      || echo "setup: could not install gcc-mingw-w64-x86-64: the FMUs get linux64 binaries only"
  else
    echo "setup: x86_64-w64-mingw32-gcc not found and cannot install it: linux64 binaries only"
  fi
fi
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --retries 10 --upgrade pip
# PyPI's torch for linux x86_64 pulls the CUDA (nvidia-*) wheels, about 2 GB of a 6.5 GB venv, for a job
# that runs on the CPU. Where the machine reaches PyTorch's own index, TORCH_INDEX_URL (e.g.
# https://download.pytorch.org/whl/cpu) installs its CPU-only torch first, and the install below keeps it.
if [ -n "${TORCH_INDEX_URL:-}" ]; then
  echo "setup: torch from $TORCH_INDEX_URL"
  .venv/bin/python -m pip install -q --retries 10 "torch>=2.2" --index-url "$TORCH_INDEX_URL"
fi
# torch's CUDA wheels are hundreds of MB: an interrupted download failed a fresh setup once
# (nvidia_cusolver, 192 of 228 MB after pip's 5 resumes; the disk was nearly full then, which may have
# been the cause). More resumes, then the whole install again: pip's cache keeps what was downloaded.
for attempt in 1 2 3; do
  if .venv/bin/python -m pip install -q --retries 10 --resume-retries 20 -e ".[test]"; then
    break
  fi
  if [ "$attempt" = 3 ]; then
    echo "setup: pip install failed 3 times (see above)" >&2
    exit 1
  fi
  echo "setup: pip install failed (attempt $attempt of 3); trying again" >&2
  sleep 10
done
.venv/bin/reflearn build > /dev/null     # its log (stderr) says what was built
