#!/usr/bin/python3
"""Dumps the x/y/z (float32 at offsets 0/4/8, as ll3d_simulate_drive and ll3d_kitti_to_bag write
them) of every /metaspin of a bag to OUT/NNNNNN.npy (float32, N x 3: lossless, half the size of
float64) and the stamps to OUT/stamps.npy (float64), so that the peers, installed in a venv
without rosbag, and the PCL peers read the very same sweeps. Skips the work when OUT/done names
the same bag (size and modification time).
Usage: /usr/bin/python3 dump_bag.py IN.bag OUT_DIR"""
import os
import sys

import numpy as np
import rosbag


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    src, out = sys.argv[1], sys.argv[2]
    st = os.stat(src)
    key = f"{os.path.realpath(src)} {st.st_size} {st.st_mtime_ns}\n"
    done = os.path.join(out, "done")
    if os.path.exists(done) and open(done).read() == key:
        print(f"{out}: up to date")
        return
    os.makedirs(out, exist_ok=True)
    if os.path.exists(done):
        os.remove(done)
    for f in os.listdir(out):
        if f.endswith(".npy"):
            os.remove(os.path.join(out, f))
    stamps = []
    with rosbag.Bag(src) as bag:
        for n, (_, m, _) in enumerate(bag.read_messages(topics=["/metaspin"])):
            names = [f.name for f in m.fields[:3]]
            offsets = [f.offset for f in m.fields[:3]]
            if names != ["x", "y", "z"] or offsets != [0, 4, 8] or any(f.datatype != 7 for f in m.fields[:3]):
                sys.exit(f"{src}: message {n}: expected float32 x y z at offsets 0 4 8")
            a = np.frombuffer(bytes(m.data), dtype=np.uint8).reshape(-1, m.point_step)
            xyz = np.ascontiguousarray(a[:, :12]).view(np.float32).reshape(-1, 3)
            xyz = xyz[np.isfinite(xyz).all(axis=1)]  # as the aligner's reader skips them
            np.save(os.path.join(out, f"{n:06d}.npy"), xyz)
            stamps.append(m.header.stamp.to_sec())
    np.save(os.path.join(out, "stamps.npy"), np.array(stamps))
    with open(done, "w") as f:
        f.write(key)
    print(f"{len(stamps)} sweeps -> {out}")


if __name__ == "__main__":
    main()
