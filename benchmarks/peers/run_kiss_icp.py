"""KISS-ICP (pip `kiss-icp`, its own pipeline class, default settings, deskew off: the sweeps are
already deskewed) over the sweeps of dump_bag.py; writes a TUM trajectory and prints the time per
sweep. Run it with a venv's python:  python run_kiss_icp.py SWEEPS_DIR OUT.tum THREADS
(the venv: python3 -m venv V && V/bin/pip install kiss-icp scipy)."""
import glob
import sys
import time

import numpy as np
from kiss_icp.config import load_config
from kiss_icp.kiss_icp import KissICP
from scipy.spatial.transform import Rotation


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    cfg = load_config(None)  # max_range 100 m (the data's), voxel 1.0 m = max_range / 100
    cfg.data.deskew = False
    cfg.registration.max_num_threads = int(sys.argv[3])
    odom = KissICP(cfg)
    files = sorted(glob.glob(sys.argv[1] + "/0*.npy"))
    stamps = np.load(sys.argv[1] + "/stamps.npy")
    ms = []
    with open(sys.argv[2], "w") as f:
        for k, fn in enumerate(files):
            pts = np.load(fn)
            t0 = time.perf_counter()
            odom.register_frame(pts, np.zeros(len(pts)))
            ms.append(1e3 * (time.perf_counter() - t0))
            T = odom.last_pose
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            f.write(f"{stamps[k]:.9f} {T[0, 3]} {T[1, 3]} {T[2, 3]} {q[0]} {q[1]} {q[2]} {q[3]}\n")
    ms = np.array(ms[1:])
    print(f"KISS-ICP (threads {sys.argv[3]}): {len(files)} sweeps, median {np.median(ms):.2f} ms, "
          f"p95 {np.percentile(ms, 95):.2f} ms, {1000 / np.mean(ms):.1f} sweeps/s")


if __name__ == "__main__":
    main()
