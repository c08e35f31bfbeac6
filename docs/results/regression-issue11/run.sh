#!/bin/bash
# The regression record of issue 11: one small fixed configuration and seed per scenario.
# usage: run.sh OUT_DIR [SRC_TREE]   (SRC_TREE: a checkout whose src/ is imported; default: this one)
set -eu
OUT=$1
TREE=${2:-$(cd "$(dirname "$0")/../../.." && pwd)}
B="env PYTHONPATH=$TREE/src python3 -m manipercept.cli"
mkdir -p "$OUT"
$B eval tabletop --episodes 2 --seed 3 --no-record --out "$OUT/tabletop" --set scene.views=2
$B eval rail-block --episodes 1 --seed 1 --no-record --out "$OUT/rail-block" --set variants=false
$B eval conveyor-stereo --episodes 3 --seed 4 --no-record --out "$OUT/conveyor-stereo" --set scene.rig.image_size=512
$B eval pellet-bin --episodes 1 --seed 1 --no-record --out "$OUT/pellet-bin" --set scene.num_pellets=20 \
    --set scene.camera_width=612 --set scene.camera_height=512 --set max_scans=8
