#!/usr/bin/env bash
# Fine-tune the packaged default checkpoint on generated towns plus worlds around real Lanelet2 maps, split by
# map: training maps, validation maps (epoch and threshold choice) and test maps that neither step sees.
#   tools/train_realmix.sh WORK_DIR [stage...]   stages: sim dataset train tune evaluate (default: all)
# Maps come from ${REALDATA:-../shared/realdata}/maps (train/ and the top folder). Run from the repository root.
# Writes WORK_DIR/w/<group>/ (map.osm, world.json, drive*.mcap), WORK_DIR/ds, WORK_DIR/ckpt/stopline and
# WORK_DIR/eval_<map>.json per test map (painted-line and one-to-one protocols).
set -euo pipefail
WORK=${1:?usage: tools/train_realmix.sh WORK_DIR [stage...]}
shift || true
STAGES=${*:-sim dataset train tune evaluate}
MC=${MAPCHECK:-.venv/bin/mapcheck}
RD=${REALDATA:-../shared/realdata}
DUR=${DUR:-60}
EPOCHS=${EPOCHS:-8}
INIT=${INIT:-mapcheck/data/stopline_default}
DRIVE_FLAGS=${DRIVE_FLAGS:-}  # e.g. "--lidar vlp32c --camera front --no-ground-layers": the sensors of the drives
# map:world seed:drives
TRAIN_MAPS=${TRAIN_MAPS:-"utadl_carla_Town01:1:3 utadl_carla_Town03:1:3 wato_carla_Town10HD_with_regulatory:1:3 \
utadl_tartu_roosi:1:3 utadl_tartu_demo_l:1:3 autoware_core_pr327_traffic_sign_kashiwanoha:1:2 \
autoware_core_pr231_T-Shape:1:2 ssv2_four_track_highway_nishishinjuku:1:1"}
VAL_MAPS=${VAL_MAPS:-"ssv2_intersection_minato_tokyo:2:2 geoscenario_avin_test_track:2:2 utadl_carla_Town02:2:2"}
TEST_MAPS=${TEST_MAPS:-"fzi_mapping_example:5:2 autoware_core_test_utils_lanelet2_map:5:2 geoscenario_waterloo_region:5:2"}
TRAIN_TOWNS=${TRAIN_TOWNS:-"grid:11:2 arterial:21:2 curved:51:2 suburban:61:2 realistic:71:2 realistic:72:2"}
VAL_TOWNS=${VAL_TOWNS:-"grid:13:2"}
mkdir -p "$WORK/w"

map_file() {  # name -> path (train/ first)
  if [ -f "$RD/maps/train/$1.osm" ]; then echo "$RD/maps/train/$1.osm"; else echo "$RD/maps/$1.osm"; fi
}
drives() {  # dir seed n
  local k
  for k in $(seq 1 "$3"); do
    [ -f "$1/drive$k.mcap" ] || $MC simulate drive "$1" --duration "$DUR" --seed $(($2 * 100 + k)) --passes 2 \
      $DRIVE_FLAGS --out "$1/drive$k.mcap" --quiet > /dev/null
  done
}
sim_map() {  # name:seed:n
  IFS=: read -r name seed n <<< "$1"
  local dir="$WORK/w/rm:$name"
  [ -f "$dir/world.json" ] || $MC simulate world --from-map "$(map_file "$name")" --seed "$seed" --out "$dir" > /dev/null
  drives "$dir" "$seed" "$n"
}
sim_town() {  # style:seed:n
  IFS=: read -r style seed n <<< "$1"
  local dir="$WORK/w/$style:$seed"
  [ -f "$dir/world.json" ] || $MC simulate world --seed "$seed" --style "$style" --size 400 --out "$dir" > /dev/null
  drives "$dir" "$seed" "$n"
}
groups() {  # the group names of a list
  local x
  for x in $1; do IFS=: read -r a b _ <<< "$x"; if [ "$2" = map ]; then echo "rm:$a"; else echo "$a:$b"; fi; done
}

for stage in $STAGES; do
  case $stage in
    sim)
      for m in $TRAIN_MAPS $VAL_MAPS $TEST_MAPS; do sim_map "$m"; done
      for t in $TRAIN_TOWNS $VAL_TOWNS; do sim_town "$t"; done
      ;;
    dataset)
      rm -rf "$WORK/ds"
      app=""
      for g in $(groups "$TRAIN_MAPS $VAL_MAPS" map) $(groups "$TRAIN_TOWNS $VAL_TOWNS" town); do
        $MC dataset "$WORK/w/$g"/drive*.mcap --map "$WORK/w/$g/map.osm" --town "$g" --out "$WORK/ds" --every-n 5 \
          --quiet $app
        app="--append"
      done
      ;;
    train)
      $MC train "$WORK/ds" --out "$WORK/ckpt/stopline" --config tools/train_realmix.toml --epochs "$EPOCHS" \
        --init "$INIT"
      ;;
    tune)
      pairs=()
      for g in $(groups "$VAL_MAPS" map) $(groups "$VAL_TOWNS" town); do
        for log in "$WORK/w/$g"/drive*.mcap; do pairs+=("$log=$WORK/w/$g/map.osm"); done
      done
      .venv/bin/python tools/tune_threshold.py --thresholds 0.5 0.6 0.7 0.8 0.85 0.9 0.95 --write-meta \
        --model "$WORK/ckpt/stopline" "${pairs[@]}"
      ;;
    evaluate)
      for g in $(groups "$TEST_MAPS" map); do
        $MC evaluate "$WORK/w/$g"/drive*.mcap --map "$WORK/w/$g/map.osm" --model "${MODEL:-$WORK/ckpt/stopline}" \
          --json "$WORK/eval_${g#rm:}.json"
      done
      ;;
    *) echo "unknown stage $stage" >&2; exit 2 ;;
  esac
done
