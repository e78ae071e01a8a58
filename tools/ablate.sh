#!/usr/bin/env bash
# The paper's three ablation tables as runs of the same training code at one reduced CPU budget (docs/results.md).
#   tools/ablate.sh WORK_DIR [row...]     rows: SED S SE SD GM LI noELE noLI noGM noOCC noSEM noTH (default: all)
#   and SEDc: S+E+D with its distance/direction targets computed on the training window (not the full grid)
# Needs the towns and dataset of tools/train_default.sh WORK_DIR sim dataset; the table in docs/results.md was
# measured on the six-town dataset given there (TRAIN_TOWNS=...). Every row: 5 epochs, cosine lr
# 1e-3 -> 1e-5, validation only after the last epoch (no epoch picking), threshold tuned on one log of each
# validation town, then `mapcheck evaluate` on the held-out irregular towns. Results: WORK_DIR/ablate/<row>/.
set -euo pipefail
WORK=${1:?usage: tools/ablate.sh WORK_DIR [row...]}
shift || true
ROWS=${*:-SED S SE SD GM LI noELE noLI noGM noOCC noSEM noTH}
MC=${MAPCHECK:-.venv/bin/mapcheck}
PY=${PYTHON:-.venv/bin/python}
EPOCHS=${EPOCHS:-5}
T="$WORK/towns"
ALL="occupancy intensity elevation markings semantics_road semantics_sidewalk semantics_grass traffic_cos traffic_sin traffic_density"

without() {  # channel names minus the given ones, as a TOML list
  local out=() c d skip
  for c in $ALL; do
    skip=0
    for d in "$@"; do [ "$c" = "$d" ] && skip=1; done
    [ $skip = 0 ] && out+=("\"$c\"")
  done
  (IFS=,; echo "[${out[*]}]")
}

row_settings() {  # row -> "heads|channels-toml|targets_in_crop"
  case $1 in
    SED) echo "S+E+D|[]" ;;
    SEDc) echo "S+E+D|[]|true" ;;
    S) echo "S|[]" ;;
    SE) echo "S+E|[]" ;;
    SD) echo "S+D|[]" ;;
    GM) echo "S+E+D|[\"markings\"]" ;;
    LI) echo "S+E+D|[\"intensity\"]" ;;
    noELE) echo "S+E+D|$(without elevation)" ;;
    noLI) echo "S+E+D|$(without intensity)" ;;
    noGM) echo "S+E+D|$(without markings)" ;;
    noOCC) echo "S+E+D|$(without occupancy)" ;;
    noSEM) echo "S+E+D|$(without semantics_road semantics_sidewalk semantics_grass)" ;;
    noTH) echo "S+E+D|$(without traffic_cos traffic_sin traffic_density)" ;;
    *) echo "unknown row $1" >&2; exit 2 ;;
  esac
}

for row in $ROWS; do
  out="$WORK/ablate/$row"
  mkdir -p "$out"
  [ -f "$out/eval.json" ] && { echo "$row: done ($out/eval.json)"; continue; }
  IFS='|' read -r heads channels in_crop <<<"$(row_settings "$row")"
  cat >"$out/train.toml" <<EOF
[train]
model = "default"
heads = "$heads"
channels = $channels
lr = 1e-3
lr_schedule = "cosine"
lr_min = 1e-5
weight_decay = 2e-4
batch_size = 16
val_groups = ["grid:13", "arterial:23"]
val_every = $EPOCHS
targets_in_crop = ${in_crop:-false}
seed = 0
threads = 2
EOF
  $MC train "$WORK/ds" --out "$out/stopline" --config "$out/train.toml" --epochs "$EPOCHS"
  $PY tools/tune_threshold.py --model "$out/stopline" --thresholds 0.5 0.6 0.7 0.8 0.85 0.9 \
    --write-config "$out/threshold.toml" \
    "$T/grid:13/drive1.mcap=$T/grid:13/map.osm" "$T/arterial:23/drive1.mcap=$T/arterial:23/map.osm" >"$out/tune.txt"
  logs=(); maps=()
  for t in irregular:31 irregular:32; do
    for log in "$T/$t"/drive*.mcap; do logs+=("$log"); maps+=(--map "$T/$t/map.osm"); done
  done
  $MC evaluate "${logs[@]}" "${maps[@]}" --model "$out/stopline" --config "$out/threshold.toml" \
    --json "$out/eval.json.tmp"
  mv "$out/eval.json.tmp" "$out/eval.json"
done
