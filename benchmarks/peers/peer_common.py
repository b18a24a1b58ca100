"""What the Python peers (run_kiss_icp.py, run_small_gicp.py) share: reading the sweeps that
dump_bag.py wrote (SWEEPS_DIR/NNNNNN.npy, stamps.npy, and time/NNNNNN.npy with the per-point
times when the bag had them), and writing the outputs that run_peers.py reads. Plain numpy, no
ROS, so that it runs in the peers' venv.

Outputs of a peer run, all in OUT_PREFIX*:
  OUT_PREFIX.tum        'stamp tx ty tz qx qy qz qw' per sweep, world_from_cloud, first sweep at
                        the origin (the accuracy report aligns the frames itself)
  OUT_PREFIX.times      milliseconds per sweep, one a line, timed around the peer's own per-sweep
                        call(s) only (registration + map update), not around reading the file
  OUT_PREFIX.json       sweeps, loop wall time (reading included), threads, RSS before the loop
"""
import glob
import json
import os
import time

import numpy as np


def sweep_files(sweeps_dir, max_sweeps=None):
    """The sweep files in order and their stamps (s)."""
    files = sorted(glob.glob(os.path.join(sweeps_dir, "[0-9]*.npy")))
    stamps = np.load(os.path.join(sweeps_dir, "stamps.npy"))
    if len(files) != len(stamps):
        raise SystemExit(f"{sweeps_dir}: {len(files)} sweeps but {len(stamps)} stamps")
    if max_sweeps is not None and max_sweeps >= 0:
        files = files[:max_sweeps]
    return files, stamps


def time_files(sweeps_dir, files):
    """The per-point time files (s after the sweep's stamp) of `files`, in the same order."""
    out = [os.path.join(sweeps_dir, "time", os.path.basename(f)) for f in files]
    missing = [f for f in out if not os.path.exists(f)]
    if missing:
        raise SystemExit(f"{sweeps_dir}: no per-point times ({missing[0]}): the bag's sweeps have no "
                         "'time' field, or dump_bag.py predates them")
    return out


def load_times(path, n):
    """Per-point times of a sweep of n points, float64 (what KISS-ICP's own readers pass)."""
    t = np.ascontiguousarray(np.load(path), dtype=np.float64).ravel()
    if len(t) != n:
        raise SystemExit(f"{path}: {len(t)} times for {n} points")
    return t


def load_sweep(path):
    """N x 3 float64, C-contiguous (what both peers' bindings take without another copy)."""
    return np.ascontiguousarray(np.load(path), dtype=np.float64)


def rss_mib():
    """Resident set size of this process now (MiB), from /proc."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def quaternion_xyzw(R):
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method: the largest of the
    four candidate divisors keeps it well conditioned)."""
    t = np.trace(R)
    cands = [t, R[0, 0], R[1, 1], R[2, 2]]
    k = int(np.argmax(cands))
    if k == 0:
        w = 0.5 * np.sqrt(1.0 + t)
        s = 0.25 / w
        x, y, z = (R[2, 1] - R[1, 2]) * s, (R[0, 2] - R[2, 0]) * s, (R[1, 0] - R[0, 1]) * s
    elif k == 1:
        x = 0.5 * np.sqrt(1.0 + 2.0 * R[0, 0] - t)
        s = 0.25 / x
        w, y, z = (R[2, 1] - R[1, 2]) * s, (R[0, 1] + R[1, 0]) * s, (R[0, 2] + R[2, 0]) * s
    elif k == 2:
        y = 0.5 * np.sqrt(1.0 + 2.0 * R[1, 1] - t)
        s = 0.25 / y
        w, x, z = (R[0, 2] - R[2, 0]) * s, (R[0, 1] + R[1, 0]) * s, (R[1, 2] + R[2, 1]) * s
    else:
        z = 0.5 * np.sqrt(1.0 + 2.0 * R[2, 2] - t)
        s = 0.25 / z
        w, x, y = (R[1, 0] - R[0, 1]) * s, (R[0, 2] + R[2, 0]) * s, (R[1, 2] + R[2, 1]) * s
    q = np.array([x, y, z, w])
    return q / np.linalg.norm(q)


class Recorder:
    """Collects a peer's poses and per-sweep times and writes them as described above."""

    def __init__(self, out_prefix, name, threads):
        self.out_prefix = out_prefix
        self.info = {"system": name, "threads": threads, "rss_before_loop_mib": rss_mib()}
        self.tum = open(out_prefix + ".tum", "w")
        self.times = open(out_prefix + ".times", "w")
        self.t_start = time.perf_counter()
        self.n = 0

    def add(self, stamp, T, ms):
        q = quaternion_xyzw(T[:3, :3])
        self.tum.write(f"{stamp:.9f} {T[0, 3]:.9f} {T[1, 3]:.9f} {T[2, 3]:.9f} "
                       f"{q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n")
        self.times.write(f"{ms:.6f}\n")
        self.n += 1

    def close(self, **extra):
        self.tum.close()
        self.times.close()
        self.info.update(sweeps=self.n, loop_wall_s=time.perf_counter() - self.t_start, **extra)
        with open(self.out_prefix + ".json", "w") as f:
            json.dump(self.info, f, indent=1)
        ms = np.loadtxt(self.out_prefix + ".times", ndmin=1)
        print(f"{self.info['system']} (threads {self.info['threads']}): {self.n} sweeps, "
              f"median {np.median(ms):.2f} ms, p95 {np.percentile(ms, 95):.2f} ms")
