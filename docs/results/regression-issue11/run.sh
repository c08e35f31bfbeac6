#!/bin/bash
# usage: regress.sh OUTDIR  (run from repo root)
OUT=$1; B="env PYTHONPATH=$2/src /work/main/.venv/bin/python -m manipercept.cli"
mkdir -p $OUT
( time $B eval tabletop --episodes 2 --seed 3 --no-record --out $OUT/tabletop --set scene.views=2 ) > $OUT/tabletop.log 2>&1
( time $B eval rail-block --episodes 1 --seed 1 --no-record --out $OUT/rail-block --set variants=false ) > $OUT/rail-block.log 2>&1
( time $B eval conveyor-stereo --episodes 3 --seed 4 --no-record --out $OUT/conveyor-stereo --set scene.rig.image_size=512 ) > $OUT/conveyor-stereo.log 2>&1
( time $B eval pellet-bin --episodes 1 --seed 1 --no-record --out $OUT/pellet-bin --set scene.num_pellets=20 --set scene.camera_width=612 --set scene.camera_height=512 --set max_scans=8 ) > $OUT/pellet-bin.log 2>&1
echo done > $OUT/DONE
