#!/usr/bin/env bash
# The recipe that trains the packaged default checkpoint, on CPU, reproducibly (docs/model.md).
#   tools/train_default.sh WORK_DIR [stage...]   stages: sim dataset train tune evaluate (default: all)
# tools/train_default_model.sh runs it with every setting pinned to the shipped checkpoint's values.
# Training towns: grid, arterial, curved and suburban styles; validation: grid:13,
# arterial:23, curved:53 and suburban:63 (held out of training by train_default.toml's val_groups; tune picks the
# thresholds on them, VAL_TOWNS); evaluation towns: irregular (a style never trained on).
set -euo pipefail
WORK=${1:?usage: tools/train_default.sh WORK_DIR [stage...]}
shift || true
STAGES=${*:-sim dataset train tune evaluate}
MC=${MAPCHECK:-.venv/bin/mapcheck}
SIZE=${SIZE:-400}
DUR=${DUR:-60}
EPOCHS=${EPOCHS:-16}
TRAIN_TOWNS=${TRAIN_TOWNS:-"grid:11 grid:12 grid:13 grid:14 grid:15 arterial:21 arterial:22 arterial:23 arterial:24 arterial:25 curved:51 curved:52 curved:53 curved:54 curved:55 suburban:61 suburban:62 suburban:63 suburban:64 suburban:65"}
VAL_TOWNS=${VAL_TOWNS:-"grid:13 arterial:23 curved:53 suburban:63"}
EVAL_TOWNS=${EVAL_TOWNS:-"irregular:31 irregular:32 irregular:33 irregular:34 irregular:35 irregular:36"}
DRIVES=${DRIVES:-3}
mkdir -p "$WORK"

sim_town() {  # style:seed drives
  local style=${1%%:*} seed=${1##*:} n=$2 dir="$WORK/towns/$1"
  [ -f "$dir/map.osm" ] || $MC simulate world --seed "$seed" --style "$style" --size "$SIZE" --out "$dir"
  for k in $(seq 1 "$n"); do
    local log="$dir/drive$k.mcap"
    [ -f "$log" ] || $MC simulate drive "$dir" --duration "$DUR" --seed $((seed * 100 + k)) --passes 2 \
      --out "$log" --quiet
  done
}

for stage in $STAGES; do
  case $stage in
    sim)
      for t in $TRAIN_TOWNS $VAL_TOWNS; do sim_town "$t" "$DRIVES"; done  # existing drives are kept
      for t in $EVAL_TOWNS; do sim_town "$t" 2; done
      ;;
    dataset)
      rm -rf "$WORK/ds"
      first=1
      for t in $TRAIN_TOWNS; do
        dir="$WORK/towns/$t"
        if [ $first = 1 ]; then app=""; first=0; else app="--append"; fi
        $MC dataset "$dir"/drive*.mcap --map "$dir/map.osm" --town "$t" --out "$WORK/ds" --every-n 5 --quiet $app
      done
      ;;
    train)
      $MC train "$WORK/ds" --out "$WORK/ckpt/stopline" --config tools/train_default.toml --epochs "$EPOCHS"
      ;;
    tune)
      pairs=()
      for t in $VAL_TOWNS; do
        for log in "$WORK/towns/$t"/drive*.mcap; do pairs+=("$log=$WORK/towns/$t/map.osm"); done
      done
      .venv/bin/python tools/tune_threshold.py --thresholds 0.5 0.6 0.7 0.8 0.85 0.9 0.95 --write-meta \
        --model "$WORK/ckpt/stopline" "${pairs[@]}"
      ;;
    evaluate)
      logs=(); maps=()
      for t in $EVAL_TOWNS; do
        for log in "$WORK/towns/$t"/drive*.mcap; do logs+=("$log"); maps+=(--map "$WORK/towns/$t/map.osm"); done
      done
      $MC evaluate "${logs[@]}" "${maps[@]}" --model "$WORK/ckpt/stopline" --json "$WORK/eval.json" --store
      ;;
    *) echo "unknown stage $stage" >&2; exit 2 ;;
  esac
done
