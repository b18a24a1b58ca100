"""KISS-ICP (pip `kiss-icp`) over the sweeps of dump_bag.py, as its users run it: its own
pipeline class `KissICP` with the default configuration (`load_config(None)`), the range limit
of the data (--max-range, default 100 m: the simulated sensor's and the KITTI setting of
KISS-ICP; the voxel size follows from it, max_range / 100, as KISS-ICP does). Timed:
`register_frame` (preprocessing, deskew when on, voxelization, ICP against the local map, map
update), once per sweep.

Deskew: off by default, since the sweeps are deskewed already (the sample drives, KITTI). With
--deskew (raw, motion-distorted sweeps) it is on, as KISS-ICP's default configuration has it, and
`register_frame` gets each point's time (SWEEPS_DIR/time/NNNNNN.npy: seconds after the sweep's
stamp, as float64, as KISS-ICP's own PointCloud2 reader passes the `time` field). KISS-ICP 1.3.0
normalizes the times to [0, 1] over the sweep (min..max) and moves every point into the sensor
frame at the latest one, using the last step as the motion over the sweep; so its pose of a sweep
is the sensor pose at stamp + max(time), and that is the stamp written to OUT_PREFIX.tum (for the
accuracy report's association by stamp). A sweep whose times are all equal is passed without
times (KISS-ICP's normalization would divide by zero; counted in the json).

Run it with the venv's python (see run_peers.py, which also creates the venv):
  V/bin/python run_kiss_icp.py SWEEPS_DIR OUT_PREFIX --threads N [--max-range 100] [--deskew]
                               [--max-sweeps N]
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
    ap.add_argument("--deskew", action="store_true",
                    help="data.deskew on, with the per-point times of the dump (raw sweeps)")
    ap.add_argument("--max-sweeps", type=int, default=-1)
    args = ap.parse_args()

    cfg = load_config(None)
    cfg.data.deskew = args.deskew
    cfg.data.max_range = args.max_range
    cfg.mapping.voxel_size = args.max_range / 100.0  # KISS-ICP's own rule when none is given
    cfg.registration.max_num_threads = args.threads
    odom = KissICP(cfg)
    files, stamps = peer_common.sweep_files(args.sweeps_dir, args.max_sweeps)
    tfiles = peer_common.time_files(args.sweeps_dir, files) if args.deskew else None
    rec = peer_common.Recorder(args.out_prefix, "KISS-ICP", args.threads)
    zeros = None
    tmin, tmax, spans, flat = np.inf, -np.inf, [], 0
    for k, fn in enumerate(files):
        pts = peer_common.load_sweep(fn)
        offset = 0.0  # of the pose's instant from the sweep's stamp
        if args.deskew:
            ts = peer_common.load_times(tfiles[k], len(pts))
            if len(ts) and ts.max() > ts.min():
                tmin, tmax = min(tmin, ts.min()), max(tmax, ts.max())
                spans.append(ts.max() - ts.min())
                offset = float(ts.max())
            else:
                flat += 1
                ts = np.zeros(0)
            if k == 0:
                print(f"per-point times of sweep 0: {len(ts)} for {len(pts)} points, "
                      f"{ts.min() if len(ts) else float('nan'):.6f} .. "
                      f"{ts.max() if len(ts) else float('nan'):.6f} s after its stamp", flush=True)
        else:
            if zeros is None or len(zeros) != len(pts):
                zeros = np.zeros(len(pts))  # per-point times; unused with deskew off
            ts = zeros
        t0 = time.perf_counter()
        odom.register_frame(pts, ts)
        ms = 1e3 * (time.perf_counter() - t0)
        rec.add(stamps[k] + offset, odom.last_pose, ms)
    extra = {}
    if args.deskew:
        extra = {"time_min_s": tmin if spans else None, "time_max_s": tmax if spans else None,
                 "time_span_mean_s": float(np.mean(spans)) if spans else None,
                 "sweeps_without_time_spread": flat,
                 "pose_stamps": "stamp + max(per-point time): the instant KISS-ICP deskews to"}
        print(f"per-point times over {len(spans)} sweeps: {extra['time_min_s']} .. "
              f"{extra['time_max_s']} s (mean span {extra['time_span_mean_s']} s); "
              f"{flat} sweeps without a spread of times", flush=True)
    rec.close(voxel_size_m=cfg.mapping.voxel_size, max_range_m=cfg.data.max_range,
              deskew=args.deskew, **extra)


if __name__ == "__main__":
    main()
