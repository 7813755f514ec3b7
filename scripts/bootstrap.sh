#!/usr/bin/env bash
# Set up everything on a fresh machine: a virtual environment in .venv with the project and all
# its extras (RL, hardware, dev tools). Idempotent: a second run only checks what is installed.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null 2>&1 || PY=python3
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
# torch is pinned to 2.13.0, the CPU wheel the project machines carry (a plain `torch` would pull
# a multi-GB CUDA build); see pyproject.toml.
.venv/bin/python -m pip install --quiet -e ".[all]"
# Compile the numba kernels into their on-disk cache now (a minute or two of CPU on a fresh
# clone, two processes in parallel) instead of in the first command that calls them.
.venv/bin/python -m experiments.warmup
