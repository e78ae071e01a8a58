#!/bin/bash
# Session 5's curved-style fine-tune (docs/results.md): five curved towns simulated and appended to a copy of the
# default recipe's dataset, the shipped weights fine-tuned on it, thresholds tuned with a curved validation town,
# evaluated on the held-out irregular towns.
#   tools/session5_curved_finetune.sh WORK BASE_WORK
# BASE_WORK is a tools/train_default.sh work dir with its towns and dataset (WORK/towns should link its towns).
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:?usage: tools/session5_curved_finetune.sh WORK BASE_WORK}
BASE=${2:?usage: tools/session5_curved_finetune.sh WORK BASE_WORK}
CURVED="curved:51 curved:52 curved:53 curved:54 curved:55"
date
TRAIN_TOWNS="$CURVED" tools/train_default.sh "$W" sim
rm -rf "$W/ds" && cp -r "$BASE/ds" "$W/ds"
for t in $CURVED; do
  d=$W/towns/$t
  .venv/bin/mapcheck dataset "$d"/drive*.mcap --map "$d/map.osm" --town "$t" --out "$W/ds" --every-n 5 --quiet --append
done
.venv/bin/mapcheck train "$W/ds" --out "$W/ckpt/stopline" --config tools/finetune_curved.toml --epochs 6
VAL_TOWNS="grid:13 arterial:23 curved:53" tools/train_default.sh "$W" tune evaluate
date
