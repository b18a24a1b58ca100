#!/usr/bin/python3
"""Dumps the x/y/z (float32 at offsets 0/4/8, as ll3d_simulate_drive and ll3d_kitti_to_bag write
them) of every /metaspin of a bag to OUT/NNNNNN.npy (float32, N x 3: lossless, half the size of
float64) and the stamps (header, s) to OUT/stamps.npy (float64), so that the peers, installed in
a venv without rosbag, and the PCL peers read the very same sweeps. When the sweeps have a
per-point `time` field (FLOAT32 or FLOAT64, seconds after the header stamp; ll3d_simulate_drive
writes one, its raw drives fill it), it goes to OUT/time/NNNNNN.npy, one value per row of
NNNNNN.npy (same order, same points skipped). OUT/info.json: sweeps dumped, sweeps in the bag,
mean points per sweep, and the range of the per-point times. Skips the work when OUT/done names
the same bag (size and modification time) and at least the sweeps asked for.

Usage: /usr/bin/python3 dump_bag.py IN.bag OUT_DIR [--max-sweeps N]   (only the first N sweeps)
       /usr/bin/python3 dump_bag.py --trim N IN.bag OUT.bag
         writes a bag of the first N /metaspin messages of IN.bag with its /tf and /tf_static up to
         1 s after the last of them (raw copies, nothing decoded): the same first N sweeps for a
         tool that reads bags (run_peers.py --max-sweeps)."""
import argparse
import json
import os
import sys

import numpy as np
import rosbag

FORMAT = 2  # of OUT/done; 1 (a plain text line) had no per-point times
TIME_FIELDS = ("time", "t", "timestamp")  # the names KISS-ICP's own PointCloud2 reader takes
NP_TYPES = {7: np.float32, 8: np.float64}  # sensor_msgs/PointField FLOAT32, FLOAT64


def dump(src, out, max_sweeps):
    st = os.stat(src)
    key = {"format": FORMAT, "bag": os.path.realpath(src), "size": st.st_size,
           "mtime_ns": st.st_mtime_ns}
    done = os.path.join(out, "done")
    try:
        with open(done) as f:
            have = json.load(f)
    except (OSError, ValueError):
        have = None
    if have and all(have.get(k) == v for k, v in key.items()):
        complete = have["max_sweeps"] < 0 or have["sweeps"] < have["max_sweeps"]
        if complete or 0 <= max_sweeps <= have["sweeps"]:
            print(f"{out}: up to date ({have['sweeps']} sweeps)")
            return
    os.makedirs(out, exist_ok=True)
    if os.path.exists(done):
        os.remove(done)
    tdir = os.path.join(out, "time")
    for d in (out, tdir):
        if os.path.isdir(d):
            for f in os.listdir(d):
                if f.endswith(".npy"):
                    os.remove(os.path.join(d, f))
    stamps, npoints = [], []
    tmin, tmax, with_time = np.inf, -np.inf, None
    with rosbag.Bag(src) as bag:
        in_bag = bag.get_message_count(topic_filters=["/metaspin"])
        for n, (_, m, _) in enumerate(bag.read_messages(topics=["/metaspin"])):
            if 0 <= max_sweeps <= n:
                break
            names = [f.name for f in m.fields[:3]]
            offsets = [f.offset for f in m.fields[:3]]
            if names != ["x", "y", "z"] or offsets != [0, 4, 8] or any(f.datatype != 7 for f in m.fields[:3]):
                sys.exit(f"{src}: message {n}: expected float32 x y z at offsets 0 4 8")
            tf = next((f for f in m.fields if f.name in TIME_FIELDS), None)
            if tf is not None and (tf.datatype not in NP_TYPES or tf.count != 1):
                sys.exit(f"{src}: message {n}: field '{tf.name}' is not one FLOAT32 or FLOAT64")
            if with_time is None:
                with_time = tf is not None
            elif with_time != (tf is not None):
                sys.exit(f"{src}: message {n}: some sweeps have a per-point time field, others not")
            a = np.frombuffer(bytes(m.data), dtype=np.uint8).reshape(-1, m.point_step)
            xyz = np.ascontiguousarray(a[:, :12]).view(np.float32).reshape(-1, 3)
            keep = np.isfinite(xyz).all(axis=1)  # as the aligner's reader skips them
            xyz = xyz[keep]
            np.save(os.path.join(out, f"{n:06d}.npy"), xyz)
            if tf is not None:
                dt = np.dtype(NP_TYPES[tf.datatype])
                t = np.ascontiguousarray(a[:, tf.offset:tf.offset + dt.itemsize]).view(dt).ravel()
                t = t[keep]
                os.makedirs(tdir, exist_ok=True)
                np.save(os.path.join(tdir, f"{n:06d}.npy"), t)
                if len(t):
                    tmin, tmax = min(tmin, float(t.min())), max(tmax, float(t.max()))
            stamps.append(m.header.stamp.to_sec())
            npoints.append(len(xyz))
    np.save(os.path.join(out, "stamps.npy"), np.array(stamps))
    info = {"bag": os.path.realpath(src), "sweeps": len(stamps), "bag_sweeps": in_bag,
            "points_mean": float(np.mean(npoints)) if npoints else 0.0,
            "time_field": bool(with_time),
            "time_min_s": tmin if with_time and np.isfinite(tmin) else None,
            "time_max_s": tmax if with_time and np.isfinite(tmax) else None}
    with open(os.path.join(out, "info.json"), "w") as f:
        json.dump(info, f, indent=1)
    with open(done, "w") as f:
        json.dump(dict(key, max_sweeps=max_sweeps, sweeps=len(stamps)), f)
    print(f"{len(stamps)} sweeps -> {out}" +
          (f" (per-point times {tmin:.6f} .. {tmax:.6f} s)" if with_time else ""))


def trim(n, src, dst, topic="/metaspin", margin_s=1.0):
    kept, cutoff = 0, None
    with rosbag.Bag(src) as bag, rosbag.Bag(dst + ".tmp", "w") as o:
        for top, raw, t in bag.read_messages(raw=True):
            if cutoff is not None and t.to_sec() > cutoff:
                break
            if top == topic:
                if kept == n:
                    continue
                kept += 1
                if kept == n:
                    cutoff = t.to_sec() + margin_s
            elif top not in ("/tf", "/tf_static"):
                continue
            o.write(top, raw, t, raw=True)
    os.replace(dst + ".tmp", dst)
    print(f"{kept} sweeps of {src} -> {dst}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trim", type=int, metavar="N", help="write a bag of the first N sweeps instead")
    ap.add_argument("--max-sweeps", type=int, default=-1, help="dump only the first N sweeps")
    ap.add_argument("src")
    ap.add_argument("dst")
    args = ap.parse_args()
    if args.trim is not None:
        trim(args.trim, args.src, args.dst)
    else:
        dump(args.src, args.dst, args.max_sweeps)


if __name__ == "__main__":
    main()
