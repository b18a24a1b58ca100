"""KISS-ICP (pip `kiss-icp`) over the sweeps of dump_bag.py, as its users run it: its own
pipeline class `KissICP` with the default configuration (`load_config(None)`), the range limit
of the data (--max-range, default 100 m: the simulated sensor's and the KITTI setting of
KISS-ICP; the voxel size follows from it, max_range / 100, as KISS-ICP does) and deskew off, since
the sweeps are already deskewed. Timed: `register_frame` (preprocessing, voxelization, ICP
against the local map, map update), once per sweep.

Run it with the venv's python (see run_peers.py, which also creates the venv):
  V/bin/python run_kiss_icp.py SWEEPS_DIR OUT_PREFIX --threads N [--max-range 100]
Outputs: see peer_common.py."""
import argparse
import time

import numpy as np
from kiss_icp.config import load_config
from kiss_icp.kiss_icp import KissICP

import peer_common


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sweeps_dir")
    ap.add_argument("out_prefix")
    ap.add_argument("--threads", type=int, default=1, help="registration.max_num_threads (0 = all)")
    ap.add_argument("--max-range", type=float, default=100.0, help="data.max_range [m]")
    ap.add_argument("--max-sweeps", type=int, default=-1)
    args = ap.parse_args()

    cfg = load_config(None)
    cfg.data.deskew = False
    cfg.data.max_range = args.max_range
    cfg.mapping.voxel_size = args.max_range / 100.0  # KISS-ICP's own rule when none is given
    cfg.registration.max_num_threads = args.threads
    odom = KissICP(cfg)
    files, stamps = peer_common.sweep_files(args.sweeps_dir, args.max_sweeps)
    rec = peer_common.Recorder(args.out_prefix, "KISS-ICP", args.threads)
    zeros = None
    for k, fn in enumerate(files):
        pts = peer_common.load_sweep(fn)
        if zeros is None or len(zeros) != len(pts):
            zeros = np.zeros(len(pts))  # per-point times; unused with deskew off
        t0 = time.perf_counter()
        odom.register_frame(pts, zeros)
        ms = 1e3 * (time.perf_counter() - t0)
        rec.add(stamps[k], odom.last_pose, ms)
    rec.close(voxel_size_m=cfg.mapping.voxel_size, max_range_m=cfg.data.max_range, deskew=False)


if __name__ == "__main__":
    main()
