#!/usr/bin/env bash
# Idempotent set-up for a fresh machine: system libraries for headless rendering, a
# virtual environment in .venv, and the package with its dev tools. Safe to re-run.
set -euo pipefail
cd "$(dirname "$0")/.."

# Headless MuJoCo rendering uses EGL through Mesa (software on CPU-only machines).
if ! ldconfig -p | grep -q "libEGL_mesa.so"; then
    if command -v apt-get >/dev/null; then
        apt-get update -qq && apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri >/dev/null
    else
        echo "setup: install Mesa's EGL (libegl1, libegl-mesa0) for headless rendering" >&2
    fi
fi

PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
# torch is pinned to the CPU build these machines carry (an unpinned torch pulls CUDA).
.venv/bin/python -m pip install -q --disable-pip-version-check "torch==2.13.0"
# benchmarl brings torchrl 0.11.x, which keeps torch==2.13.0 (a later torchrl may pull a
# newer CUDA torch; the extras pin below 0.12): CI runs the TorchRL and BenchMARL tests too,
# and builds the docs (the docs extra). export (onnx, onnxscript, onnxruntime), tensorboard
# and wandb: CI tests the exported policies, the event files and a W&B run in offline mode.
# warp (MuJoCo Warp, pinned): CI tests the Warp backend on Warp's CPU device, as Warp's own
# CI does (tests/test_warp_backend.py; without the extra those tests skip).
.venv/bin/python -m pip install -q --disable-pip-version-check \
    -e ".[dev,benchmarl,docs,export,tensorboard,wandb,warp]" "torch==2.13.0"
