#!/usr/bin/env bash
# Creates .venv and installs pedsnn with its test extras. torch is pinned here on purpose:
# an open requirement makes pip pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
.venv/bin/python -m pip install -q "torch==${TORCH_VERSION:-2.13.0}"
.venv/bin/python -m pip install -q -e ".[test]"
# Ray: `pedsnn sweep` and `pedsnn convert --ray` (imported only there); the torch pin keeps pip from
# replacing torch
.venv/bin/python -m pip install -q "torch==${TORCH_VERSION:-2.13.0}" "ray==2.60.0"
