#!/usr/bin/env bash
# The third command of the README: SIPTraj on real motion (Argoverse 1 forecasting). Sets up .venv,
# imports ../shared/data/argoverse1 (train 0.9 / val 0.1 by scenario, seed 0), trains the av1
# preset within a time budget, evaluates SIPTraj and the baselines on the validation split and
# writes ${1:-runs/av1}/model/ and ${1:-runs/av1}/report.md (tables, per city, plots of real scenes).
#
# Environment: AV1_SRC (CSV folder or parquet bundle), AV1_TRAIN_MINUTES (training budget, default
# 33: the whole command measured 34 minutes from a set-up .venv on 2 idle cores; the import took
# 31-61 s idle, 261 s on a loaded machine), AV1_NO_BEV=1 also trains
# the use_bev=false variant with the same budget and tabulates it; AV1_VARIANTS="NAME:KEY=VALUE ..."
# any others (e.g. 'bounded:output_head="bounded_rollout"'); each adds one budget. AV1_MIRROR: the
# share of training samples mirrored per step (siptraj.data.augment); AV1_MIN_HISTORY: training targets
# other than the AGENT need this many of the 20 history frames (default 20: present in all 50);
# AV1_REPEAT: FIELD=VALUE:N, training samples repeated per epoch (e.g. object_type=AGENT:2; default none).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
OUT=${1:-runs/av1}
SRC=${AV1_SRC:-../shared/data/argoverse1/forecasting_3000.parquet}
MINUTES=${AV1_TRAIN_MINUTES:-33}
MIRROR=${AV1_MIRROR:-0}
MIN_HISTORY=${AV1_MIN_HISTORY:-20}
REPEAT=${AV1_REPEAT:-}
PY=.venv/bin/python
DATA="$OUT/data"
START=$(date +%s)
mkdir -p "$OUT"
if [ ! -f "$DATA/val/manifest.json" ]; then
  $PY -m siptraj import av1 "$SRC" --out "$DATA" --splits train=0.9,val=0.1 --seed 0 \
    --min-history-frames "$MIN_HISTORY"
fi
# the training settings, shared by the main model and every variant
COMMON=(--epochs 40 --batch-size 32 --lr 1e-3 --max-minutes "$MINUTES" --timed-schedule --mirror-prob "$MIRROR" --repeat "$REPEAT")
$PY -m siptraj train --data "$DATA" --preset av1 "${COMMON[@]}" --out "$OUT"
$PY -m siptraj eval --model "$OUT/model" --data "$DATA" --split val --format json --out "$OUT/metrics_val.json" > /dev/null
EXTRA=()
# variants trained with the same budget and tabulated beside the main model: NAME:KEY=VALUE (TOML
# values), space-separated; AV1_NO_BEV=1 is short for "no_bev:use_bev=false"
VARIANTS=${AV1_VARIANTS:-}
if [ "${AV1_NO_BEV:-0}" = "1" ]; then VARIANTS="no_bev:use_bev=false $VARIANTS"; fi
for V in $VARIANTS; do
  NAME=${V%%:*}
  printf 'preset = "av1"\n%s\n' "${V#*:}" > "$OUT/$NAME.toml"
  $PY -m siptraj train --data "$DATA" --config "$OUT/$NAME.toml" "${COMMON[@]}" --out "$OUT/$NAME"
  $PY -m siptraj eval --model "$OUT/$NAME/model" --data "$DATA" --split val --format json \
    --out "$OUT/$NAME/metrics_val.json" > /dev/null
  EXTRA+=(--extra "$NAME (${V#*:})=$OUT/$NAME/metrics_val.json")
done
$PY -m siptraj av1-report --model "$OUT/model" --data "$DATA" --split val --metrics "$OUT/metrics_val.json" \
  --log "$OUT/log.csv" --out "$OUT" "${EXTRA[@]}" --command "bash scripts/av1.sh $OUT"
echo "av1: $(( ($(date +%s) - START) / 60 )) min; report: $OUT/report.md"
