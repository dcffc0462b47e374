#!/usr/bin/env bash
# `make demo`: the tool end to end on real (small) robot data, in demo_out/.
#  1. inspect the shipped sample (3 one-sided Stack demos, 84x84 agentview + eye-in-hand);
#  2. record 2 fresh one-sided NutAssemblySquare demos with the scripted policy and inspect them.
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
MG=".venv/bin/mirrorgen"
OUT=demo_out
mkdir -p "$OUT"
SAMPLE=$(.venv/bin/python -c "import mirrorgen.samples as s; print(s.sample_path())")
echo "== 1. the shipped sample: $SAMPLE"
$MG inspect "$SAMPLE"
echo
echo "== 2. record 2 one-sided NutAssemblySquare demos (scripted policy, robosuite 1.4.1)"
$MG record "$OUT/square.hdf5" --task NutAssemblySquare --demos 2 --side left --seed 1 \
    --cameras agentview --image-size 84 --overwrite
$MG inspect "$OUT/square.hdf5"
echo
echo "demo outputs are in $OUT/"
