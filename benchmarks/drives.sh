#!/usr/bin/env bash
# The accuracy table of docs/results.md: every named drive of ll3d_simulate_drive through
# ll3d_align_bag (config/aligner.yaml, gravity from the bag's local_utm tf), scored by
# scripts/ll3d_accuracy_report against the simulator's truth. One line per run:
#   drive  variant  sweeps  distance  rel.translation  rel.rotation  ATE  max|z|  max tilt  rejected resets
#   NEES, tNEES (the mean normalized error of each step's pose, of each sweep's twist, against
#   the published covariance; honest: 6)
#
#   benchmarks/drives.sh [WS (.ws)] [DRIVE[:VARIANT][@SEED] ... | wide]
#
# Σstep: each step's error summed (between consecutive poses, against the truth's step: rotation
# angle and translation norm). up: the max tilt again with the grid's own z taken as up (no
# first-pose alignment: "max tilt" adds the first pose's tilt error, one sample of the gravity
# reference's noise, to every pose; ll3d_accuracy_report's "EST's frame taken as level"). A last
# line sums the runs. `wide`: the 46 runs of
# docs/results.md's A/B comparisons (every drive, with other seeds of the hard ones).
#
# VARIANT: plain (default), hint (--odom-frame local_utm: the bag's INS / GNSS tf as the motion
# hint), off (deskew off), auto (deskew auto). SEED: the simulator's --seed (default 1, the
# drive as named; another seed is the same kind of drive with its own scene, noise and traffic:
# a figure that moves a lot between seeds is not one to tune on). Without drives: the table of
# docs/results.md. The bags are generated once into .cache/drives/ (deterministic per seed).
#
# Environment:
#   JOBS=N         runs N runs at a time (default: the number of cores; each run is one thread,
#                  the figures do not depend on N, the table keeps the order of the runs).
#   BASELINE=FILE  a table this script printed before: adds a column, rel.t over the baseline's
#                  for the same run, and a last line with the geometric mean of those ratios and
#                  both sums of rel.t (A/B of a change over every drive at once).
#   SET="NAME=VALUE ..."  parameters given to every run (ll3d_align_bag --set), after the
#                  variant's (A/B of a parameter without a build).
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
JOBS=${JOBS:-$(nproc 2>/dev/null || echo 1)}
[[ $JOBS =~ ^[1-9][0-9]*$ ]] || { echo "JOBS=$JOBS: a positive integer is needed" >&2; exit 2; }
BASELINE=${BASELINE:-}
[ -z "$BASELINE" ] || [ -r "$BASELINE" ] || { echo "BASELINE=$BASELINE: not readable" >&2; exit 2; }
RUNS=("$@")
if [ "${RUNS[*]}" = wide ]; then  # the 46 runs of docs/results.md's A/B comparisons
  RUNS=(default default:hint hard hard-short hard-short:hint traffic vegetation calibration field
        drops gnss gnss:hint cold-start-10 cold-start-20 standstill raw:off raw:auto hard-raw:off
        hard-raw:auto default@2 hard@2 hard-short@2 traffic@2 vegetation@2 calibration@2 field@2
        cold-start-10@2 cold-start-20@2 hard-raw:auto@2 traffic@3 traffic@4 traffic@5 traffic@6
        hard-short@3 hard-short@4 hard-short@5 hard-short@6 hard@3 hard@4 cold-start-20@3
        cold-start-20@4 traffic@7 traffic@8 hard@5 hard@6 hard-raw:auto@3)
fi
if [ ${#RUNS[@]} -eq 0 ]; then
  RUNS=(default default:hint hard hard-short hard-short:hint traffic vegetation calibration field
        drops gnss gnss:hint cold-start-10 cold-start-20 standstill raw:off raw:auto hard-raw:off
        hard-raw:auto)
fi
# parse RUN: sets drive, variant, seed and name (the drive's name in files and the table).
parse() {
  local r=$1
  seed=1
  if [[ $r == *@* ]]; then
    seed=${r##*@}
    r=${r%@*}
  fi
  drive=${r%%:*}
  variant=plain
  [[ $r == *:* ]] && variant=${r#*:}
  name=$drive
  [ "$seed" = 1 ] || name="$drive@$seed"
}
for run in "${RUNS[@]}"; do
  parse "$run"
  case $variant in
    plain | hint | off | auto) ;;
    *) echo "unknown variant '$variant' (plain, hint, off, auto)" >&2; exit 2 ;;
  esac
  [[ $seed =~ ^[0-9]+$ ]] || { echo "seed '$seed' of '$run': a non-negative integer is needed" >&2; exit 2; }
done

# The bags first, each once (two runs of one drive must not write its bag at the same time).
declare -A generated=()
for run in "${RUNS[@]}"; do
  parse "$run"
  [ -n "${generated[$name]:-}" ] && continue
  generated[$name]=1
  bag="$CACHE/$name.bag" truth="$CACHE/$name.tum"
  if [ ! -s "$bag" ] || [ ! -s "$truth" ]; then
    "$BIN/ll3d_simulate_drive" --drive "$drive" --seed "$seed" --bag "$bag" --truth "$truth" \
      >/dev/null 2>&1 || echo "$name: ll3d_simulate_drive failed" >&2
  fi
done

# One run: its line of the table into $CACHE/DRIVE.VARIANT.line.
one_run() {
  local drive variant seed name
  parse "$1"
  local bag="$CACHE/$name.bag" truth="$CACHE/$name.tum" out="$CACHE/$name.$variant"
  local args=()
  case $variant in
    hint) args+=(--odom-frame local_utm) ;;
    off) args+=(--set deskew=off) ;;
    auto) args+=(--set deskew=auto) ;;
  esac
  local kv
  for kv in ${SET:-}; do args+=(--set "$kv"); done
  rm -f "$out.line"
  if ! "$BIN/ll3d_align_bag" "$bag" --out "$out.tum" --trace "$out.csv" --quiet "${args[@]}" \
    >"$out.log" 2>&1; then
    echo "$name $variant: ll3d_align_bag failed (see $out.log)" >"$out.line"
    return 0
  fi
  $PY scripts/ll3d_accuracy_report --est "$out.tum" --gt "$truth" --trace "$out.csv" \
    --json "$out.json" >/dev/null
  $PY - "$out.json" "$out.csv" "$name" "$variant" "$out.tum" "$truth" >"$out.line" <<'EOF'
import csv, json, sys
sys.path.insert(0, "scripts")
import numpy as np
import ll3d_trajectory as tr
r = json.load(open(sys.argv[1]))
es, ep = tr.read_tum(sys.argv[5])
gs, gp = tr.read_tum(sys.argv[6])
ei, gi = tr.associate(es, gs, 0.02)  # as ll3d_accuracy_report's step errors
_, steps = tr.step_errors(np.asarray(gs)[gi], np.asarray(gp)[gi], np.asarray(ep)[ei])
rows = list(csv.DictReader(open(sys.argv[2])))
rejected = sum(1 for row in rows if row["status"] == "2")  # SweepResult::Status::kRejected
resets = sum(1 for row in rows if row["reset"] == "1")
ap = r["first_pose_aligned"]
tilt = max(ap["max_pitch_err_deg"], ap["max_roll_err_deg"])
lv = r["levelled"]
nees = r.get("covariance", {}).get("pose", {}).get("mean")
tnees = r.get("twist_covariance", {}).get("twist", {}).get("mean")
print("%-14s %-6s %6d %8.0f %10.3f %12.3f %8.3f %8.3f %9.3f %5d/%d %6s %6s %8.2f %7.3f %6.3f" % (
    sys.argv[3], sys.argv[4], r["poses"]["matched"], r["distance_m"],
    r["relative"]["trans_err_pct"], r["relative"]["rot_err_deg_per_100m"], r["ate"]["rmse_m"],
    ap["max_abs_z_err_m"], tilt, rejected, resets, "%.2f" % nees if nees is not None else "-",
    "%.2f" % tnees if tnees is not None else "-", float(steps["step_rot_err"].sum()),
    float(steps["step_trans_err"].sum()), max(lv["max_pitch_err_deg"], lv["max_roll_err_deg"])))
EOF
}

# At most JOBS runs at a time.
for run in "${RUNS[@]}"; do
  while [ "$(jobs -rp | wc -l)" -ge "$JOBS" ]; do wait -n || true; done
  one_run "$run" &
done
wait

printf "%-14s %-6s %6s %8s %10s %12s %8s %8s %9s %9s %6s %6s %8s %7s %6s%s\n" drive variant \
  sweeps "dist[m]" "rel.t[%]" "rel.r[°/100m]" "ATE[m]" "|z|[m]" "tilt[°]" "rej/reset" "NEES" \
  "tNEES" "Σstep[°]" "Σstep[m]" "up[°]" "${BASELINE:+  ×base}"
for run in "${RUNS[@]}"; do
  parse "$run"
  if [ -s "$CACHE/$name.$variant.line" ]; then
    cat "$CACHE/$name.$variant.line"
  else
    echo "$name $variant: no result (see $CACHE/$name.$variant.log)"
  fi
done | $PY -c '
import math, sys
baseline = sys.argv[1]
base = {}
if baseline:
    for line in open(baseline):
        f = line.split()
        try:
            base[(f[0], f[1])] = float(f[4])
        except (IndexError, ValueError):
            pass  # the header, a failed run, the summary line
logs, total, total_base = [], 0.0, 0.0
runs, sum_t, sum_rot, sum_tr, tilted, tilted_level = 0, 0.0, 0.0, 0.0, 0, 0
for line in sys.stdin:
    line = line.rstrip("\n")
    f = line.split()
    try:
        key, new = (f[0], f[1]), float(f[4])
        tilt, step_rot, step_tr, up = float(f[8]), float(f[12]), float(f[13]), float(f[14])
    except (IndexError, ValueError):
        print(line)
        continue
    runs += 1
    sum_t += new
    sum_rot += step_rot
    sum_tr += step_tr
    tilted += tilt > 0.1
    tilted_level += up > 0.1
    if not baseline:
        print(line)
    elif key not in base:
        print(line + "      -")
    else:
        ratio = new / base[key] if base[key] > 0 else float("inf")
        print(line + " %6.2f" % ratio)
        if math.isfinite(ratio) and ratio > 0:
            logs.append(math.log(ratio))
            total += new
            total_base += base[key]
if runs > 1:
    print("%d runs: sum of rel.t %.3f %%, of the per-step errors %.1f deg and %.2f m; max tilt "
          "> 0.1 deg in %d (in the levelled frame: %d)" % (runs, sum_t, sum_rot, sum_tr, tilted,
                                                         tilted_level))
if baseline and logs:
    print("%d runs against %s: geometric mean of the rel.t ratios %.3f; sum of rel.t %.3f "
          "(baseline %.3f)" % (len(logs), baseline, math.exp(sum(logs) / len(logs)), total,
                               total_base))
' "$BASELINE"
