#!/usr/bin/env bash
# `make demo`: the tool end to end on real (small) robot data, in demo_out/.
#  1. inspect the shipped sample (3 one-sided Stack demos, 84x84 agentview + eye-in-hand);
#  2. mirror it: the twin (same schema) + the merged zarr store, then with re-centred poses/actions;
#  3. merge originals and twins into one robomimic file with `original` / `mirrored` filter keys;
#  4. record 2 fresh one-sided NutAssemblySquare demos with the scripted policy and mirror them
#     (the pegs are fixed scene bodies: the twin's model_file has them reflected);
#  5. preview the sample's first demo beside its twin: docs/preview.png (shown in the README).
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
echo "== 2. mirror it (+ the merged zarr store for diffusion-policy-style trainers)"
$MG mirror "$SAMPLE" "$OUT/stack_twin.hdf5" --zarr "$OUT/stack_merged.zarr" --overwrite
$MG inspect "$OUT/stack_twin.hdf5"
echo "   ... and with MirrorDuo's re-centred 9-D poses and 10-D delta/relative actions"
$MG mirror "$SAMPLE" "$OUT/stack_twin_recentred.hdf5" --zarr "$OUT/stack_merged_recentred.zarr" \
    --recentre --overwrite --json
echo
echo "== 3. merge originals and twins into one robomimic file"
$MG merge "$SAMPLE" "$OUT/stack_twin.hdf5" "$OUT/stack_all.hdf5" --overwrite
echo
echo "== 4. record 2 one-sided NutAssemblySquare demos (scripted policy, robosuite 1.4.1) and mirror them"
$MG record "$OUT/square.hdf5" --task NutAssemblySquare --demos 2 --side left --seed 1 --overwrite
$MG mirror "$OUT/square.hdf5" "$OUT/square_twin.hdf5" --overwrite --json
echo
echo "== 5. preview: the sample's demo_0 beside its twin (frames, projected eef path, eef plot)"
$MG preview "$SAMPLE" "$OUT/stack_twin.hdf5" --demo demo_0 -o docs/preview.png --overwrite
$MG preview "$SAMPLE" "$OUT/stack_twin.hdf5" --demo demo_0 -o "$OUT/preview.mp4" --overwrite
echo "preview: docs/preview.png (video: $OUT/preview.mp4)"
echo
echo "demo outputs are in $OUT/"
