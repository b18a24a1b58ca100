#!/usr/bin/env bash
# The accuracy table of docs/results.md: every named drive of ll3d_simulate_drive through
# ll3d_align_bag (config/aligner.yaml, gravity from the bag's local_utm tf), scored by
# scripts/ll3d_accuracy_report against the simulator's truth. One line per run:
#   drive  variant  sweeps  distance  rel.translation  rel.rotation  ATE  max|z|  max tilt  rejected resets
#   NEES, tNEES (the mean normalized error of each step's pose, of each sweep's twist, against
#   the published covariance; honest: 6)
#
#   benchmarks/drives.sh [WS (.ws)] [DRIVE[:VARIANT] ...]
#
# VARIANT: plain (default), hint (--odom-frame local_utm: the bag's INS / GNSS tf as the motion
# hint), off (deskew off), auto (deskew auto). Without drives: the table of docs/results.md.
# The bags are generated once into .cache/drives/ (the simulator is deterministic per seed).
set -euo pipefail
cd "$(dirname "$0")/.."
WS=${1:-.ws}
[ $# -gt 0 ] && shift
BIN="$WS/install/ll3d_aligner/lib/ll3d_aligner"
[ -x "$BIN/ll3d_align_bag" ] || BIN="$WS/build/ll3d_aligner/devel/lib/ll3d_aligner"
[ -x "$BIN/ll3d_align_bag" ] || { echo "build first (./run build): no ll3d_align_bag in $WS" >&2; exit 1; }
PY=/usr/bin/python3
CACHE=.cache/drives
mkdir -p "$CACHE"
RUNS=("$@")
if [ ${#RUNS[@]} -eq 0 ]; then
  RUNS=(default default:hint hard hard-short hard-short:hint traffic vegetation calibration field
        drops gnss gnss:hint cold-start-10 cold-start-20 standstill raw:off raw:auto hard-raw:off
        hard-raw:auto)
fi
printf "%-14s %-6s %6s %8s %10s %12s %8s %8s %9s %9s %6s %6s\n" drive variant sweeps "dist[m]" \
  "rel.t[%]" "rel.r[°/100m]" "ATE[m]" "|z|[m]" "tilt[°]" "rej/reset" "NEES" "tNEES"
for run in "${RUNS[@]}"; do
  drive=${run%%:*}
  variant=plain
  [[ $run == *:* ]] && variant=${run#*:}
  bag="$CACHE/$drive.bag" truth="$CACHE/$drive.tum"
  if [ ! -s "$bag" ] || [ ! -s "$truth" ]; then
    "$BIN/ll3d_simulate_drive" --drive "$drive" --bag "$bag" --truth "$truth" >/dev/null 2>&1
  fi
  args=()
  case $variant in
    plain) ;;
    hint) args+=(--odom-frame local_utm) ;;
    off) args+=(--set deskew=off) ;;
    auto) args+=(--set deskew=auto) ;;
    *) echo "unknown variant '$variant' (plain, hint, off, auto)" >&2; exit 2 ;;
  esac
  out="$CACHE/$drive.$variant"
  "$BIN/ll3d_align_bag" "$bag" --out "$out.tum" --trace "$out.csv" --quiet "${args[@]}" \
    >"$out.log" 2>&1 || { echo "$drive $variant: ll3d_align_bag failed (see $out.log)"; continue; }
  $PY scripts/ll3d_accuracy_report --est "$out.tum" --gt "$truth" --trace "$out.csv" \
    --json "$out.json" >/dev/null
  $PY - "$out.json" "$out.csv" "$drive" "$variant" <<'EOF'
import csv, json, sys
r = json.load(open(sys.argv[1]))
rows = list(csv.DictReader(open(sys.argv[2])))
rejected = sum(1 for row in rows if row["status"] == "2")  # SweepResult::Status::kRejected
resets = sum(1 for row in rows if row["reset"] == "1")
ap = r["first_pose_aligned"]
tilt = max(ap["max_pitch_err_deg"], ap["max_roll_err_deg"])
nees = r.get("covariance", {}).get("pose", {}).get("mean")
tnees = r.get("twist_covariance", {}).get("twist", {}).get("mean")
print("%-14s %-6s %6d %8.0f %10.3f %12.3f %8.3f %8.3f %9.3f %5d/%d %6s %6s" % (
    sys.argv[3], sys.argv[4], r["poses"]["matched"], r["distance_m"],
    r["relative"]["trans_err_pct"], r["relative"]["rot_err_deg_per_100m"], r["ate"]["rmse_m"],
    ap["max_abs_z_err_m"], tilt, rejected, resets, "%.2f" % nees if nees is not None else "-",
    "%.2f" % tnees if tnees is not None else "-"))
EOF
done
