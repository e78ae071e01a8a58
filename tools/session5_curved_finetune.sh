#!/bin/bash
set -euo pipefail
cd /work/main
W=/work/train/cv
CURVED="curved:51 curved:52 curved:53 curved:54 curved:55"
date
TRAIN_TOWNS="$CURVED" EVAL_TOWNS="" tools/train_default.sh $W sim
date
rm -rf $W/ds && cp -r /work/train/d/ds $W/ds
for t in $CURVED; do
  d=$W/towns/$t
  .venv/bin/mapcheck dataset $d/drive*.mcap --map $d/map.osm --town $t --out $W/ds --every-n 5 --quiet --append
done
date
.venv/bin/mapcheck train $W/ds --out $W/ckpt/stopline --config tools/finetune_curved.toml --epochs 6
date
VAL_TOWNS="grid:13 arterial:23 curved:53" tools/train_default.sh $W tune evaluate
date
