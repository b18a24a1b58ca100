#!/usr/bin/python3
"""Where a run of benchmarks/drives.sh first tilts past a bound, and the turn-rate error before.

The tilt error of a pose is max(|pitch error|, |roll error|) in the grid's own frame, its z taken
as up (drives.sh's up column, ll3d_trajectory.levelled_tilt_errors). For each run that exceeds
--bound, prints the first sweep that does, and over the --window sweeps up to it the largest
error of the estimated yaw rate (the trace's twist column, ω about the cloud's z) against the
truth's (central difference, ll3d_trajectory.true_twists), with that sweep's ICP iterations and
weak directions, and whether the true yaw rate changed there by more than --rate-change (a turn
starting or ending). A rotation error about the cloud's z is, on a vehicle rolled by β, a tilt
error of ~β per radian: a wrong yaw rate on a banked road shows as a growing pitch error
(docs/results.md, session 30).

Usage: benchmarks/tilt_causes.py RUN [RUN ...]   (RUN as drives.sh takes it,
       DRIVE[:VARIANT][@SEED]; reads the files drives.sh left in .cache/drives/)
"""
import argparse
import csv
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "scripts"))
sys.path.insert(0, HERE)
import ll3d_trajectory as T  # noqa: E402
from turn_onsets import run_files  # noqa: E402


def cause(est_path, gt_path, trace_path, bound, window, rate_change, max_dt=0.02):
    """None if the run stays within `bound`, else a dict of what precedes its first excess."""
    s, e = T.read_tum(est_path)
    gs, g = T.read_tum(gt_path)
    ei, gi = T.associate(s, gs, max_dt)
    _, lv = T.levelled_tilt_errors(g[gi], e[ei])
    tilt = np.maximum(np.abs(lv["levelled_pitch_err_deg"]), np.abs(lv["levelled_roll_err_deg"]))
    over = np.nonzero(tilt > bound)[0]
    if len(over) == 0:
        return None
    k0 = int(over[0])
    with open(trace_path) as f:
        rows = list(csv.DictReader(f))
    # Each matched pose's trace row, by nearest stamp (as the poses are matched to the truth).
    pi, ri = T.associate(s[ei], [float(r["stamp"]) for r in rows], max_dt)
    row_of = dict(zip(pi.tolist(), ri.tolist()))
    truth = T.true_twists(gs, g)
    worst, onset = None, False
    for k in range(max(1, k0 - window + 1), k0 + 1):
        j = int(gi[k])
        row = rows[row_of[k]] if k in row_of else None
        if j not in truth or row is None or not row["twist"].strip():
            continue
        w_z = float(row["twist"].split()[2])
        err = w_z - truth[j][2]
        if worst is None or abs(err) > abs(worst[1]):
            worst = (k, err, row["iterations"], row["weak"])
        if j - 1 in truth and abs(truth[j][2] - truth[j - 1][2]) > rate_change:
            onset = True
    return {"first": k0, "max": float(tilt.max()), "at": int(tilt.argmax()), "worst": worst,
            "onset": onset}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", metavar="DRIVE[:VARIANT][@SEED]")
    ap.add_argument("--cache", default=".cache/drives")
    ap.add_argument("--bound", type=float, default=0.1, help="[deg] (default 0.1)")
    ap.add_argument("--window", type=int, default=15, help="[sweeps] (default 15)")
    ap.add_argument("--rate-change", type=float, default=0.05, help="[rad/s] (default 0.05)")
    a = ap.parse_args()
    print("%-22s %8s %6s %6s %14s %6s %6s %5s %6s" % ("run", "tilt[°]", "at", "first", "max|Δω_z|",
                                                      "at", "iters", "weak", "onset"))
    for run in a.runs:
        try:
            c = cause(*run_files(run, a.cache), a.bound, a.window, a.rate_change)
        except (T.TrajectoryError, OSError, KeyError) as err:
            print("%s: %s" % (run, err), file=sys.stderr)
            return 1
        if c is None:
            print("%-22s within %g deg" % (run, a.bound))
            continue
        w = c["worst"]
        print("%-22s %8.3f %6d %6d %14s %6s %6s %5s %6s" % (
            run, c["max"], c["at"], c["first"], "%.3f rad/s" % abs(w[1]) if w else "-",
            w[0] if w else "-", w[2] if w else "-", w[3] if w else "-", "yes" if c["onset"] else "no"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
