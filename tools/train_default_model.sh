#!/usr/bin/env bash
# Reproduce the packaged default checkpoint (mapcheck/data/stopline_default, CHANGELOG.md 0.7.0) from the
# repository: tools/train_default.sh with every setting pinned to the values that checkpoint was trained with, so a
# later change of the recipe's defaults does not change what this script trains. Run from the repository root.
#   tools/train_default_model.sh WORK_DIR [stage...]
#     stages: sim dataset train tune evaluate (default: these five, in this order; see tools/train_default.sh)
#             shipped: simulate the held-out towns only and evaluate the packaged checkpoint itself on them
#                      (WORK_DIR/eval_shipped.json; nothing is trained or stored in the checkpoint)
# Writes WORK_DIR/towns/<style:seed>/ (map.osm, drive*.mcap), WORK_DIR/ds (the dataset), WORK_DIR/ckpt/stopline
# (.safetensors + .json, with the tuned threshold and the held-out per-bin rates in its metadata) and
# WORK_DIR/eval.json (the figures of docs/results/eval_irregular_31_36.json). To ship the result:
#   cp WORK_DIR/ckpt/stopline.safetensors mapcheck/data/stopline_default.safetensors
#   cp WORK_DIR/ckpt/stopline.json mapcheck/data/stopline_default.json
# Training settings (seed 0, validation towns as val_groups) are tools/train_default.toml; 16 epochs. The shipped
# run took 59 minutes of training on the 2-core CPU, plus the simulation and 3 minutes of tune and evaluate.
set -euo pipefail
WORK=${1:?usage: tools/train_default_model.sh WORK_DIR [stage...]}
shift || true
STAGES=${*:-sim dataset train tune evaluate}
[ -f tools/train_default.sh ] && [ -f tools/train_default.toml ] || {
  echo "run from the repository root (tools/train_default.sh not found)" >&2
  exit 2
}
MC=${MAPCHECK:-.venv/bin/mapcheck}

# The shipped checkpoint's data (its metadata's "data" -> train / val towns; the dataset in this order).
export SIZE=400 DUR=60 DRIVES=3 EPOCHS=16
export TRAIN_TOWNS="grid:11 grid:12 grid:13 grid:14 grid:15 arterial:21 arterial:22 arterial:23 arterial:24 \
arterial:25 curved:51 curved:52 curved:53 curved:54 curved:55 suburban:61 suburban:62 suburban:63 suburban:64 \
suburban:65"
export VAL_TOWNS="grid:13 arterial:23 curved:53 suburban:63"  # = val_groups of tools/train_default.toml
export EVAL_TOWNS="irregular:31 irregular:32 irregular:33 irregular:34 irregular:35 irregular:36"

for stage in $STAGES; do
  case $stage in
    sim | dataset | train | tune | evaluate)
      tools/train_default.sh "$WORK" "$stage"
      ;;
    shipped)
      # A single space (not empty, which would select the defaults) leaves no training or validation town.
      TRAIN_TOWNS=" " VAL_TOWNS=" " tools/train_default.sh "$WORK" sim
      logs=(); maps=()
      for t in $EVAL_TOWNS; do
        for log in "$WORK/towns/$t"/drive*.mcap; do logs+=("$log"); maps+=(--map "$WORK/towns/$t/map.osm"); done
      done
      $MC evaluate "${logs[@]}" "${maps[@]}" --json "$WORK/eval_shipped.json"
      ;;
    *) echo "unknown stage $stage" >&2; exit 2 ;;
  esac
done
