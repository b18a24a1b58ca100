#!/usr/bin/python3
"""Dumps the x/y/z (float32 at offsets 0/4/8, as ll3d_simulate_drive and ll3d_kitti_to_bag write
them) of every /metaspin of a bag to OUT/NNNNNN.npy, and the stamps to OUT/stamps.npy, so that
peers installed in a venv (no rosbag there) read the very same sweeps.
Usage: /usr/bin/python3 dump_bag.py IN.bag OUT_DIR"""
import os
import sys

import numpy as np
import rosbag


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    out = sys.argv[2]
    os.makedirs(out, exist_ok=True)
    stamps = []
    with rosbag.Bag(sys.argv[1]) as bag:
        for n, (_, m, _) in enumerate(bag.read_messages(topics=["/metaspin"])):
            a = np.frombuffer(bytes(m.data), dtype=np.uint8).reshape(-1, m.point_step)
            xyz = np.stack([a[:, o:o + 4].copy().view(np.float32)[:, 0] for o in (0, 4, 8)], axis=1)
            np.save(os.path.join(out, f"{n:06d}.npy"), xyz.astype(np.float64))
            stamps.append(m.header.stamp.to_sec())
    np.save(os.path.join(out, "stamps.npy"), np.array(stamps))
    print(f"{len(stamps)} sweeps -> {out}")


if __name__ == "__main__":
    main()
