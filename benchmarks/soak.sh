#!/usr/bin/env bash
# Soak (issue 6): >= 10,000 sweeps through the offline tool ll3d_align_bag with its RSS sampled.
#   benchmarks/soak.sh [WS (.ws)] [BAG (.cache/drive_seed1_300.bag)] [LOOPS (34)]
# The cached 300-sweep sample drive (0.93 GB; 10k HDL-64 sweeps would be ~31 GB of bag) is
# played LOOPS times by `ll3d_align_bag --loop LOOPS`: pass k's stamps are shifted forward by
# k * (bag duration + 2 s) and no odometry hint crosses the seam; the tool resets the grid at
# each seam (one reset per pass after the first: a jump back to the start is no gap a prediction
# bridges) and it is rebuilt over the same 300 m. The tool prints its VmRSS every 1000 sweeps (--rss-every);
# /usr/bin/time -v gives the peak (VmHWM). Flat = RSS at 10k within 10 % of RSS at 1k.
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH=/usr/bin:/bin:$PATH
WS=${1:-$PWD/.ws}
BAG=${2:-$PWD/.cache/drive_seed1_300.bag}
LOOPS=${3:-34}
bin=$WS/install/ll3d_aligner/lib/ll3d_aligner/ll3d_align_bag
[ -x "$bin" ] || bin=$WS/build/ll3d_aligner/devel/lib/ll3d_aligner/ll3d_align_bag
out=$WS/soak
mkdir -p "$out"
echo "[soak] $(nproc) cores; before: $(uptime)"
echo "[soak] $bin $BAG --loop $LOOPS --rss-every 1000 (params config/aligner.yaml, odom local_utm)"
t0=$SECONDS
/usr/bin/time -v "$bin" "$BAG" --out "$out/soak.tum" --params config/aligner.yaml \
  --odom-frame local_utm --loop "$LOOPS" --rss-every 1000 >"$out/soak.log" 2>&1
echo "[soak] done in $((SECONDS - t0)) s; after: $(uptime)"
grep -E "^ll3d_align_bag: [0-9]+ sweeps" "$out/soak.log" || tail -n 5 "$out/soak.log"
echo "[soak] resets printed: $(grep -c 'grid reset$' "$out/soak.log" || true)" \
  "(first: $(grep -m1 'grid reset' "$out/soak.log" || true))"
grep -E "Maximum resident set size" "$out/soak.log"
echo "| sweeps | VmRSS [MiB] |"
echo "|---|---|"
awk '/^rss /{printf "| %d | %.1f |\n", $2, $3/1024}' "$out/soak.log"
awk '/^rss /{r[$2]=$3} END{
  if (!(1000 in r) || !(10000 in r)) { print "[soak] no 1k/10k samples"; exit 1 }
  d = (r[10000] - r[1000]) / r[1000] * 100;
  printf "[soak] RSS 1k %.1f MiB, 5k %.1f MiB, 10k %.1f MiB: %+.1f %% from 1k to 10k -> %s\n",
    r[1000]/1024, r[5000]/1024, r[10000]/1024, d, (d < 10 && d > -10) ? "flat" : "NOT flat" }' \
  "$out/soak.log"
