#!/usr/bin/env bash
# make demo: the end-to-end dry run. A synthetic video of a walking G1 (the stand-in for a generated one)
# -> the scene mesh and the G1's motion recovered from it -> the virtual G1 in that scene, its own process
# over DDS on loopback -> the runtime, driven by the remote's Start, A, Select, with the walking policy
# steered along the recovered path through the safety layer -> MCAP log and HTML report.
# Output: out/demo/ (summary.json holds the headline numbers). Options: python -m gvhc.app.demo --help.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL="${MUJOCO_GL:-egl}"
exec .venv/bin/python -m gvhc.app.demo --out out/demo "$@"
