#!/usr/bin/env bash
# make demo: a G1 walks in MuJoCo, in real time, under a policy nobody here trained, driven by the
# project's runtime (PASSIVE -> STAND -> RUN), logged to MCAP. Output: out/demo/.
set -euo pipefail
cd "$(dirname "$0")/.."
out=out/demo
mkdir -p "$out"
gvhc=.venv/bin/gvhc
echo "== GVHC demo: unitree_rl_gym G1 walking policy, vx = 0.5 m/s, 20 s of walking after a 2 s stand =="
"$gvhc" run --robot g1_29dof --bridge mujoco --policy policies/unitree_rl_gym_g1.onnx \
  --command vx=0.5 --schedule stand@0,run@2 --duration 22 --status \
  --log "$out/run.mcap" --summary-json "$out/summary.json"
echo
"$gvhc" log info "$out/run.mcap"
echo
echo "log: $out/run.mcap (open in Foxglove)   summary: $out/summary.json"
