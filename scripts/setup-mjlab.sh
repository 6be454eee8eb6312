#!/usr/bin/env bash
# The mjlab venv (.venv-mjlab), pinned by requirements-mjlab.lock; idempotent (make setup-mjlab reruns it
# only when the lock changes). mjlab pins mujoco~=3.11 and rsl-rl-lib 5.4.2 (which wants torchvision), so it
# lives beside the project's venv, never in it. torch goes first and by exact name, so pip takes the
# machine's CPU wheel instead of a multi-GB CUDA build.
set -euo pipefail
VENV=${MJLAB_VENV:-.venv-mjlab}
PYTHON=${PYTHON:-python3}
test -x "$VENV/bin/python" || "$PYTHON" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade "pip==26.3"
"$VENV/bin/python" -m pip install -q torch==2.13.0
"$VENV/bin/python" -m pip install -q -r requirements-mjlab.lock
"$VENV/bin/python" -c "import mjlab, torch; assert torch.__version__.startswith('2.13.0'), torch.__version__"
