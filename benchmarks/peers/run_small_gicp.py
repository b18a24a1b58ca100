"""small_gicp (pip `small_gicp`) as a LiDAR odometry over the sweeps of dump_bag.py, the way its
own KITTI odometry example builds one, with its defaults:
  scan-to-model (default): each sweep is downsampled (0.25 m voxel grid, covariances from 10
      neighbours: `preprocess_points`) and registered by VGICP to a `GaussianVoxelMap` (1 m voxels,
      LRU horizon 100, clear cycle 10) from a constant-velocity guess; then inserted into it.
  scan-to-scan (--mode scan): GICP of each downsampled sweep against the previous one.
Timed: preprocessing + registration + map insertion, once per sweep. small_gicp has no deskew:
raw (motion-distorted) sweeps are taken as they are, each pose at the sweep's stamp.

Run it with the venv's python (see run_peers.py):
  V/bin/python run_small_gicp.py SWEEPS_DIR OUT_PREFIX --threads N [--mode model|scan]
Outputs: see peer_common.py."""
import argparse
import time

import numpy as np
import small_gicp

import peer_common


class ScanToModel:
    """VGICP against a Gaussian voxel map of past sweeps (world frame)."""

    def __init__(self, threads):
        self.threads = threads
        self.world_from_cloud = np.identity(4)
        self.delta = np.identity(4)  # previous_from_current of the last step
        self.voxelmap = small_gicp.GaussianVoxelMap(1.0)
        self.voxelmap.set_lru(horizon=100, clear_cycle=10)

    def step(self, points):
        cloud, _ = small_gicp.preprocess_points(points, 0.25, num_threads=self.threads)
        if self.voxelmap.size() > 0:
            guess = self.world_from_cloud @ self.delta
            r = small_gicp.align(self.voxelmap, cloud, guess, num_threads=self.threads)
            self.delta = np.linalg.inv(self.world_from_cloud) @ r.T_target_source
            self.world_from_cloud = r.T_target_source
        self.voxelmap.insert(cloud, self.world_from_cloud)
        return self.world_from_cloud


class ScanToScan:
    """GICP against the previous sweep (its covariances and k-d tree kept from its own step)."""

    def __init__(self, threads):
        self.threads = threads
        self.world_from_cloud = np.identity(4)
        self.delta = np.identity(4)
        self.previous = None

    def step(self, points):
        cloud, tree = small_gicp.preprocess_points(points, 0.25, num_threads=self.threads)
        if self.previous is not None:
            r = small_gicp.align(self.previous[0], cloud, self.previous[1], self.delta,
                                 num_threads=self.threads)
            self.delta = r.T_target_source
            self.world_from_cloud = self.world_from_cloud @ self.delta
        self.previous = (cloud, tree)
        return self.world_from_cloud


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("sweeps_dir")
    ap.add_argument("out_prefix")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--mode", choices=["model", "scan"], default="model")
    ap.add_argument("--max-sweeps", type=int, default=-1)
    args = ap.parse_args()

    odom = ScanToModel(args.threads) if args.mode == "model" else ScanToScan(args.threads)
    files, stamps = peer_common.sweep_files(args.sweeps_dir, args.max_sweeps)
    name = "small_gicp VGICP scan-to-model" if args.mode == "model" else "small_gicp GICP scan-to-scan"
    rec = peer_common.Recorder(args.out_prefix, name, args.threads)
    for k, fn in enumerate(files):
        pts = peer_common.load_sweep(fn)
        t0 = time.perf_counter()
        T = odom.step(pts)
        ms = 1e3 * (time.perf_counter() - t0)
        rec.add(stamps[k], T, ms)
    rec.close(mode=args.mode, downsampling_m=0.25)


if __name__ == "__main__":
    main()
