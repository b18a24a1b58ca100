#!/usr/bin/env bash
# Starts at speed among traffic: short `hard` drives (ll3d_simulate_drive --drive hard --sweeps N
# --seed S: each a drive of its own, not the first N sweeps of the long one), all starting at
# 10 m/s in streets whose length the geometry hardly constrains, with a lead vehicle and oncoming
# cars. Each through ll3d_align_bag (config/aligner.yaml, gravity from the bag's local_utm tf);
# one line per run: the step length error |‖Δp_est‖ − ‖Δp_true‖| of steps 1-4 (the search's and
# the start window's, published before the start hypotheses decide), and of the steps after the
# window: mean, max, mean of the last 3 (a run whose last 3 are off by more than 5 cm ended at a
# wrong speed). Last line: the sums (docs/results.md, docs/design.md 6.5b).
#
#   benchmarks/starts.sh [WS (.ws)]
#
# Environment:
#   SWEEPS="12 14 ..."  the drives' lengths (default 12 14 16 ... 30)
#   SEEDS="1 2 ..."     the simulator's seeds (default 1 2 ... 8): 80 drives, ~4 min the first time
#                       (the bags are kept in .cache/starts/), ~30 s after that, 2 cores
#   SET="NAME=VALUE ..." parameters given to every run (ll3d_align_bag --set)
#   JOBS=N              runs at a time (default: the number of cores)
set -euo pipefail
cd "$(dirname "$0")/.."
WS=${1:-.ws}
BIN="$WS/install/ll3d_aligner/lib/ll3d_aligner"
[ -x "$BIN/ll3d_align_bag" ] || BIN="$WS/build/ll3d_aligner/devel/lib/ll3d_aligner"
[ -x "$BIN/ll3d_align_bag" ] || { echo "build first (./run build): no ll3d_align_bag in $WS" >&2; exit 1; }
SWEEPS=${SWEEPS:-12 14 16 18 20 22 24 26 28 30}
SEEDS=${SEEDS:-1 2 3 4 5 6 7 8}
JOBS=${JOBS:-$(nproc 2>/dev/null || echo 1)}
[[ $JOBS =~ ^[1-9][0-9]*$ ]] || { echo "JOBS=$JOBS: a positive integer is needed" >&2; exit 2; }
CACHE=.cache/starts
mkdir -p "$CACHE"
OUT=$(mktemp -d /tmp/ll3d_starts_XXXXXX)
trap 'rm -rf "$OUT"' EXIT
SETARGS=()
for kv in ${SET:-}; do SETARGS+=(--set "$kv"); done
export BIN CACHE OUT
runs=()
for s in $SEEDS; do
  for n in $SWEEPS; do
    [[ $n =~ ^[0-9]+$ && $s =~ ^[0-9]+$ ]] || { echo "SWEEPS and SEEDS: integers" >&2; exit 2; }
    runs+=("hard_${n}@${s}")
  done
done
one() {
  local name=$1; shift
  local n=${name#hard_}; n=${n%@*}
  local s=${name#*@}
  if [ ! -s "$CACHE/$name.bag" ] || [ ! -s "$CACHE/$name.tum" ]; then
    "$BIN/ll3d_simulate_drive" --drive hard --sweeps "$n" --seed "$s" --bag "$CACHE/$name.bag" \
      --truth "$CACHE/$name.tum" >/dev/null 2>&1 || { echo "$name: ll3d_simulate_drive failed" >&2; return 0; }
  fi
  "$BIN/ll3d_align_bag" "$CACHE/$name.bag" --out "$OUT/$name.tum" --params config/aligner.yaml \
    --quiet "$@" >"$OUT/$name.log" 2>&1 || echo "$name: ll3d_align_bag failed (see $OUT/$name.log)" >&2
}
export -f one
printf '%s\n' "${runs[@]}" | xargs -P "$JOBS" -I{} bash -c 'one "$@"' _ {} "${SETARGS[@]}"
/usr/bin/python3 - "$CACHE" "$OUT" "${runs[@]}" <<'PY'
import math, sys
cache, out, runs = sys.argv[1], sys.argv[2], sys.argv[3:]
def positions(path):
    p = []
    for line in open(path):
        if line.startswith('#') or not line.strip():
            continue
        v = line.split()
        p.append((float(v[1]), float(v[2]), float(v[3])))
    return p
def steps(p):
    return [math.dist(p[k - 1], p[k]) for k in range(1, len(p))]
print("%-12s %7s %-27s %9s %9s %9s" % ("drive", "sweeps", "steps 1-4 error [m]", "mean [m]", "max [m]",
                                          "last 3 [m]"))
wrong = total = 0
summed = 0.0
for name in runs:
    try:
        est, truth = positions("%s/%s.tum" % (out, name)), positions("%s/%s.tum" % (cache, name))
    except OSError:
        print("%-12s failed" % name)
        continue
    if len(est) != len(truth) or len(est) < 9:
        print("%-12s %7d sweeps published of %d" % (name, len(est), len(truth)))
        continue
    err = [abs(a - b) for a, b in zip(steps(est), steps(truth))]
    after = err[4:]
    last3 = sum(after[-3:]) / 3.0
    total += 1
    wrong += last3 > 0.05
    summed += sum(after) / len(after)
    print("%-12s %7d %-27s %9.3f %9.3f %9.3f%s" % (name, len(est), " ".join("%.2f" % e for e in err[:4]),
                                                 sum(after) / len(after), max(after), last3,
                                                 "  wrong speed" if last3 > 0.05 else ""))
print("%d runs: %d end at a wrong speed (last 3 steps > 5 cm off); sum of the mean errors after "
      "the window %.3f m" % (total, wrong, summed))
PY
