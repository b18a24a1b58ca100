#!/usr/bin/python3
"""Per-step errors split at the turns' onsets, for runs of benchmarks/drives.sh.

A step is the motion between two consecutive poses; its error is E = (GT_{k-1}^-1 GT_k)^-1
(EST_{k-1}^-1 EST_k) (rotation angle and translation norm, as drives.sh's Σstep columns).
"Onset" steps: from one step before to three after a step whose true yaw rate (about the
sensor's z) changes by more than --rate-change rad/s from the step before: where a turn starts
or ends. A raw sweep stamped at its start spans the coming interval, whose twist no pose has
measured yet, so its deskew is off there by the whole change (docs/results.md, session 29).
Prints, per run, the summed rotation and translation errors of the onset steps and of the
others.

Usage: benchmarks/turn_onsets.py RUN [RUN ...]   (RUN as drives.sh takes it,
       DRIVE[:VARIANT][@SEED], e.g. hard hard-raw:auto@2; reads the files drives.sh left in
       .cache/drives/: run it on the same runs first)
"""
import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "scripts"))
import ll3d_trajectory as T  # noqa: E402


def run_files(run, cache):
    """The files drives.sh left for RUN = DRIVE[:VARIANT][@SEED] (as drives.sh's parse()):
    (estimate .tum, truth .tum, trace .csv) = NAME.VARIANT.tum, NAME.tum, NAME.VARIANT.csv with
    NAME = DRIVE, or DRIVE@SEED for a seed other than 1."""
    body, _, seed = run.partition("@")
    drive, _, variant = body.partition(":")
    variant = variant or "plain"
    name = drive if seed in ("", "1") else "%s@%s" % (drive, seed)
    out = os.path.join(cache, "%s.%s" % (name, variant))
    return out + ".tum", os.path.join(cache, "%s.tum" % name), out + ".csv"


def split(est_path, gt_path, rate_change, max_dt=0.02):
    s, e = T.read_tum(est_path)
    gs, g = T.read_tum(gt_path)
    ei, gi = T.associate(s, gs, max_dt)
    e, g, st = e[ei], g[gi], s[ei]
    _, steps = T.step_errors(st, g, e)  # the per-step errors of drives.sh's Σstep columns
    rot, trans = steps["step_rot_err"], steps["step_trans_err"]
    dg = T.between(g[:-1], g[1:])
    yaw_rate = np.array([T.rot_log(x[:3, :3])[2] for x in dg]) / np.maximum(np.diff(st), 1e-9)
    onset = np.zeros(len(dg), bool)
    for k in np.nonzero(np.abs(np.diff(yaw_rate)) > rate_change)[0]:
        onset[max(0, k - 1):k + 4] = True  # change between steps k and k+1: k-1 .. k+3
    return onset, rot, trans


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", metavar="DRIVE[:VARIANT][@SEED]")
    ap.add_argument("--cache", default=".cache/drives")
    ap.add_argument("--rate-change", type=float, default=0.05, help="[rad/s] (default 0.05)")
    a = ap.parse_args()
    print("%-22s %6s %12s %12s %6s %12s %12s" % ("run", "onset", "rot [deg]", "trans [m]", "other",
                                                 "rot [deg]", "trans [m]"))
    for run in a.runs:
        est, gt, _ = run_files(run, a.cache)
        try:
            onset, rot, trans = split(est, gt, a.rate_change)
        except T.TrajectoryError as err:
            print("%s: %s" % (run, err), file=sys.stderr)
            return 1
        o = ~onset
        print("%-22s %6d %12.2f %12.3f %6d %12.2f %12.3f" % (run, onset.sum(), rot[onset].sum(),
                                                             trans[onset].sum(), o.sum(), rot[o].sum(),
                                                             trans[o].sum()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
