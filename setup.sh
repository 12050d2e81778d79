#!/usr/bin/env bash
# Creates .venv and installs pedsnn with its test extras. torch is pinned here on purpose:
# an open requirement makes pip pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
.venv/bin/python -m pip install -q "torch==${TORCH_VERSION:-2.13.0}"
.venv/bin/python -m pip install -q "torch==${TORCH_VERSION:-2.13.0}" "deflate==0.9.0" -e ".[test]"
.venv/bin/python -m pip install -q --no-deps "hdf5plugin==7.1.0"  # the optional --events-codec blosc and its test
# camera files (faery, LGPL-3.0) and the Tonic cross-check (a test dependency only); the torch pin
# in the same command keeps pip from pulling another torch
.venv/bin/python -m pip install -q "torch==${TORCH_VERSION:-2.13.0}" faery==0.7.1 tonic==1.7.0
# Ray: `pedsnn sweep` and `pedsnn convert --ray` (imported only there); the torch pin keeps pip from
# replacing torch
.venv/bin/python -m pip install -q "torch==${TORCH_VERSION:-2.13.0}" "ray==2.60.0"
# export (ONNX, NIR) and the NIR round-trip tests; torch pinned in the same command so pip keeps it.
# spikingjelly asks for torchvision/torchaudio/tensorboard, which its NIR import does not use: --no-deps
# plus the one dependency that import needs (loguru). snntorch and nirtorch: no deps beyond torch and nir.
.venv/bin/python -m pip install -q "torch==${TORCH_VERSION:-2.13.0}" onnx==1.23.2 onnxruntime==1.31.1 onnxscript==0.7.2 \
    nir==1.0.8 loguru==0.7.3
.venv/bin/python -m pip install -q --no-deps nirtorch==2.6 snntorch==1.0.0 spikingjelly==2.0.0
# property-based fuzzing of the readers in tests/faults (also in the pyproject test extra)
.venv/bin/python -m pip install -q "torch==${TORCH_VERSION:-2.13.0}" "hypothesis==6.173.3"
