#!/usr/bin/env bash
# Overload benchmark (issue 6): the cached sample drive through the nodelet at rosbag play -r 1,
# 5 and 20, each with a roscore of its own on a free port (benchmarks/overload.py does the work).
#   benchmarks/overload.sh [WS (.ws)] [RATE ...]
set -euo pipefail
cd "$(dirname "$0")/.."
export PATH=/usr/bin:/bin:$PATH
WS=${1:-$PWD/.ws}
shift || true
rates=("$@")
((${#rates[@]})) || rates=(1 5 20)
bag=$PWD/.cache/drive_seed1_300.bag
if [ ! -s "$bag" ]; then
  echo "[overload] no $bag: run ./run demo once (or ll3d_simulate_drive --bag $bag --truth T --sweeps 300)"
  exit 1
fi
echo "[overload] $(nproc) cores; before: $(uptime)"
mkdir -p "$WS/overload"
/usr/bin/python3 benchmarks/overload.py --ws "$WS" --bag "$bag" --rates "${rates[@]}" \
  --json "$WS/overload/results.json"
echo "[overload] after: $(uptime)"
