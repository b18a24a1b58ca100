#!/usr/bin/python3
"""The peer comparison benchmark behind `./run bench`: ll3d_aligner against the odometries a user
would pick instead (KISS-ICP, small_gicp, PCL's point-to-plane ICP / GICP / NDT), each run as its
users run it, one after the other, on the very same sweeps, in one invocation on this machine.

Inputs: the simulated drives named by --drives (default `default,hard,hard-raw`; ground truth for
each), and the real KITTI sweeps in ../shared/data/kitti_00_scans (no ground truth: each system's
steps are compared with the consensus of the peers). A drive is generated once by
`ll3d_simulate_drive --drive NAME` and cached as .cache/drive_NAME.bag / drive_NAME_truth.tum,
except `default`, which is cached as `./run demo` caches it (.cache/drive_seed1_300.bag and
drive_seed1_300_truth.tum; --sweeps changes its length, and only its). The named drives (see
`ll3d_simulate_drive --help`): default (300 sweeps: a town with a hill, turns and an open
stretch), hard (400 sweeps: that route with traffic, high vegetation, beam calibration error and
a 150 m open field), hard-raw (hard with raw, motion-distorted sweeps), hard-short, raw,
standstill, cold-start-10, cold-start-20, drops, gnss, traffic, vegetation, calibration, field.
The bags are dumped once to .npy (dump_bag.py) for the peers; ll3d_aligner reads the bags with
its own tool, ll3d_align_bag.

Systems: ll3d_aligner with 1 and 2 threads on every drive and on KITTI, and on every simulated
drive also without gravity (points only) and with the INS motion hint (--odom-frame local_utm);
KISS-ICP and small_gicp with 1 and 2 threads and the three PCL peers everywhere. Raw drives (the
name is `raw` or ends in `-raw`): each point fired at stamp + its `time` field during the spin;
KISS-ICP then runs with its deskew on, fed those per-point times, and its poses are stamped at the
instant it deskews to (see run_kiss_icp.py); small_gicp and PCL have no deskew and take the raw
sweeps as they are.

Per system and drive: median and p95 ms per sweep (timed inside each system's own loop around its
per-sweep call, i.e. registration + map update, without file reading), sweeps/s at the median,
sweeps/s end to end (reading included), peak RSS of its process, threads; accuracy on each
simulated drive from scripts/ll3d_accuracy_report; ratios against KISS-ICP on the same drive from
the same run. Outputs: a speed and an accuracy table per simulated drive and the KITTI table on
the terminal and in .cache/bench/peers.md, .cache/bench/peers.png (a row of panels per drive),
.cache/bench/peers.json (all figures).

--max-sweeps N (a smoke test) gives every system the first N sweeps of each simulated drive (not
of KITTI): the peers read only the first N dumped sweeps, ll3d_aligner a bag of the first N sweeps
and the tf up to them (dump_bag.py --trim, written for the run and removed after it, ~3 MB a
sweep), so that every system is timed and scored on the same sweeps; the accuracy is against the
truth up to the Nth sweep.

Usage: /usr/bin/python3 benchmarks/peers/run_peers.py --ws WS [options]   (`./run bench [options]`)
e.g.   ./run bench --drives default,hard-raw --max-sweeps 30 --only ours_t1,kiss_t1
"""
import argparse
import json
import math
import os
import platform
import re
import shlex
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.realpath(__file__))))
HERE = os.path.join(ROOT, "benchmarks", "peers")
CACHE = os.path.join(ROOT, ".cache")
OUT = os.path.join(CACHE, "bench")
VENV = os.path.join(CACHE, "peers-venv")
# The shared data directory, as the tests find it: $LL3D_DATA_DIR, else ../shared/data.
KITTI_DIR = os.path.join(
    os.environ.get("LL3D_DATA_DIR") or os.path.normpath(os.path.join(ROOT, "..", "shared", "data")),
    "kitti_00_scans")
# The peers' versions measured here; pinned so that a rerun measures the same code.
PIP_PACKAGES = ["kiss-icp==1.3.0", "small_gicp==1.0.1"]
# One run per algorithm forms the consensus on the real sweeps (the 2-thread runs repeat them).
CONSENSUS = ["kiss_t1", "sgicp_t1", "pcl_icp", "pcl_gicp", "pcl_ndt"]


def log(msg):
    print(f"[bench] {msg}", flush=True)


# ---------------------------------------------------------------------------------------------
# machine and measurement helpers


def machine_info():
    model = "?"
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    mem = "?"
    with open("/proc/meminfo") as f:
        for line in f:
            if line.startswith("MemTotal:"):
                mem = "%.1f GiB" % (int(line.split()[1]) / 1024.0 ** 2)
    return {"nproc": len(os.sched_getaffinity(0)), "cpu": model, "memory": mem,
            "kernel": platform.release(), "loadavg_start": os.getloadavg()}


def cpu_busy_seconds():
    """CPU seconds the whole machine has been busy (all cores, steal included), from /proc/stat."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    # user nice system idle iowait irq softirq steal ...
    busy = v[0] + v[1] + v[2] + v[5] + v[6] + (v[7] if len(v) > 7 else 0)
    return busy / os.sysconf("SC_CLK_TCK")


def run_measured(cmd, log_path, env=None):
    """Runs cmd to completion with its output in log_path. Returns exit code, wall s, peak RSS MiB
    (getrusage of the child), CPU s of the child, and the average number of cores that the rest of
    the machine kept busy meanwhile (how loaded the machine was during this measurement)."""
    busy0 = cpu_busy_seconds()
    t0 = time.monotonic()
    with open(log_path, "w") as lf:
        lf.write("$ " + " ".join(shlex.quote(c) for c in cmd) + "\n")
        lf.flush()
        p = subprocess.Popen(cmd, stdout=lf, stderr=subprocess.STDOUT, env=env)
        _, status, ru = os.wait4(p.pid, 0)
    wall = time.monotonic() - t0
    busy = cpu_busy_seconds() - busy0
    p.returncode = os.waitstatus_to_exitcode(status)
    cpu = ru.ru_utime + ru.ru_stime
    return {"rc": p.returncode, "wall_s": wall, "peak_rss_mib": ru.ru_maxrss / 1024.0, "cpu_s": cpu,
            "others_cores": max(0.0, (busy - cpu) / wall) if wall > 0 else float("nan")}


def tail(path, n=15):
    try:
        with open(path) as f:
            return "".join(f.readlines()[-n:])
    except OSError:
        return ""


# ---------------------------------------------------------------------------------------------
# inputs


DEFAULT_DRIVES = "default,hard,hard-raw"
# What each named drive is (ll3d_aligner/sim/drive.hpp), for the table titles.
DRIVE_TEXT = {
    "default": "town, hill, turns, open stretch",
    "hard": "traffic, high vegetation, beam calibration error, 150 m open field",
    "hard-raw": "hard, raw motion-distorted sweeps",
    "hard-short": "the first 200 sweeps of hard",
    "raw": "default, raw motion-distorted sweeps",
    "standstill": "default from standstill",
    "cold-start-10": "default started at 10 m/s",
    "cold-start-20": "default started at 20 m/s",
    "drops": "default, every 2nd sweep dropped and random gaps",
    "gnss": "default with a poor GNSS-like prior",
    "traffic": "default with moving traffic",
    "vegetation": "default with high vegetation",
    "calibration": "default with beam calibration error",
    "field": "default with a 150 m open field",
}


def is_raw(name):
    """Raw drives: motion-distorted sweeps, each point at stamp + its `time` field."""
    return name == "raw" or name.endswith("-raw")


def drive_names(bin_dir):
    """The names ll3d_simulate_drive knows (from its usage text), or None when it does not say."""
    r = subprocess.run([os.path.join(bin_dir, "ll3d_simulate_drive"), "--help"], capture_output=True,
                       text=True)
    m = re.search(r"named drives \(([^)]*)\)", r.stdout + r.stderr)
    return [n.strip() for n in m.group(1).split(",")] if m else None


def drive_files(name, sweeps):
    """The cached bag and truth of a drive: `default` as `./run demo` caches it."""
    stem = f"drive_seed1_{sweeps}" if name == "default" else f"drive_{name}"
    return os.path.join(CACHE, stem + ".bag"), os.path.join(CACHE, stem + "_truth.tum")


def ensure_drive(bin_dir, name, sweeps):
    """A simulated drive, generated once and cached (bag, truth)."""
    bag, truth = drive_files(name, sweeps)
    if not all(os.path.exists(p) and os.path.getsize(p) > 0 for p in (bag, truth)):
        extra = ["--sweeps", str(sweeps)] if name == "default" else ["--drive", name]
        log(f"generating the simulated drive {name} ({' '.join(extra)}: 1-2 min and ~1 GB, "
            f"cached in {CACHE})")
        subprocess.run([os.path.join(bin_dir, "ll3d_simulate_drive"), "--bag", bag + ".tmp",
                        "--truth", truth + ".tmp"] + extra, check=True)
        os.replace(truth + ".tmp", truth)
        os.replace(bag + ".tmp", bag)
    return bag, truth


def ensure_kitti_bag(bin_dir):
    bag = os.path.join(OUT, "kitti.bag")
    bins = sorted(f for f in os.listdir(KITTI_DIR) if f.endswith(".bin"))
    newest = max(os.path.getmtime(os.path.join(KITTI_DIR, f)) for f in bins)
    if not os.path.exists(bag) or os.path.getmtime(bag) < newest:
        subprocess.run([os.path.join(bin_dir, "ll3d_kitti_to_bag"), KITTI_DIR, bag], check=True,
                       stdout=subprocess.DEVNULL)
    return bag, len(bins)


def dump(bag, out_dir, max_sweeps=-1):
    """The sweeps of a bag as .npy (dump_bag.py, cached); returns the directory and its info.json."""
    subprocess.run(["/usr/bin/python3", os.path.join(HERE, "dump_bag.py"), bag, out_dir,
                    "--max-sweeps", str(max_sweeps)], check=True, stdout=subprocess.DEVNULL)
    with open(os.path.join(out_dir, "info.json")) as fh:
        info = json.load(fh)
    return out_dir, info


def trim_bag(bag, n, out):
    """The first n sweeps of a bag and its tf up to them, for ll3d_align_bag (--max-sweeps)."""
    subprocess.run(["/usr/bin/python3", os.path.join(HERE, "dump_bag.py"), "--trim", str(n), bag, out],
                   check=True, stdout=subprocess.DEVNULL)
    return out


def trim_truth(src, dst, last_stamp):
    """The truth up to the last sweep measured (by stamp: a drive's truth may hold dropped sweeps)."""
    with open(src) as f, open(dst, "w") as g:
        for line in f:
            v = line.split()
            if v and not v[0].startswith("#") and float(v[0]) > last_stamp + 1e-3:
                break
            g.write(line)
    return dst


def ensure_venv():
    """The peers' venv (.cache/peers-venv) with the pinned PyPI packages. Returns (python, versions)
    or (None, reason)."""
    py = os.path.join(VENV, "bin", "python")
    probe = ("import importlib.metadata as m, json; import kiss_icp, small_gicp; "
             "print(json.dumps({p: m.version(p) for p in ['kiss-icp', 'small_gicp', 'numpy']}))")

    def versions():
        r = subprocess.run([py, "-c", probe], capture_output=True, text=True)
        return json.loads(r.stdout) if r.returncode == 0 else None

    v = versions() if os.path.exists(py) else None
    want = dict(p.split("==") for p in PIP_PACKAGES)
    if v is None or any(v.get(k) != want[k] for k in want):
        log(f"creating the peers' venv {VENV}: pip install {' '.join(PIP_PACKAGES)}")
        if subprocess.run(["/usr/bin/python3", "-m", "venv", VENV]).returncode != 0:
            # Debian ships venv's ensurepip in a package of its own.
            subprocess.run([os.path.join(ROOT, "run"), "deps", "python3-venv"])
            if subprocess.run(["/usr/bin/python3", "-m", "venv", VENV]).returncode != 0:
                return None, "python3 -m venv failed"
        r = subprocess.run([py, "-m", "pip", "install", "-q", "--disable-pip-version-check"] +
                           PIP_PACKAGES)
        if r.returncode != 0:
            return None, "pip install %s failed (no PyPI access?)" % " ".join(PIP_PACKAGES)
        v = versions()
        if v is None:
            return None, "the venv cannot import kiss_icp / small_gicp"
    return py, v


def source_state():
    """The commit measured and the files that differ from it (the tree is shared while it runs)."""
    def git(*a):
        r = subprocess.run(["git", "-C", ROOT] + list(a), capture_output=True, text=True)
        return r.stdout.strip() if r.returncode == 0 else ""
    dirty = git("diff", "--name-only", "HEAD").split()
    return {"commit": git("rev-parse", "--short", "HEAD"), "modified": dirty}


def refresh_build(ws, targets):
    """Brings the tools measured up to date right before measuring. Other engineers edit the same
    tree: a header that changes during `./run build` leaves objects of two layouts in one binary
    (seen here as heap corruption at exit). make rebuilds what is older than its sources."""
    build = os.path.join(ws, "build", "ll3d_aligner")
    log_path = os.path.join(OUT, "refresh_build.log")
    with open(log_path, "w") as lf:
        r = subprocess.run(["cmake", "--build", build, "--target"] + targets, stdout=lf, stderr=lf)
    if r.returncode != 0:
        raise SystemExit(f"[bench] bringing {' '.join(targets)} up to date failed: {log_path}\n" +
                         tail(log_path, 20))
    rebuilt = sum(1 for line in open(log_path) if "Building CXX" in line)
    if rebuilt:
        log(f"the sources changed after the build: rebuilt {rebuilt} objects ({log_path})")


def ensure_pcl_peers(ws):
    """ll3d_pcl_peers (benchmarks/peers/CMakeLists.txt), built here: it is excluded from the
    package's default build. A build tree configured before that file existed does not know the
    target: configure it again first."""
    build = os.path.join(ws, "build", "ll3d_aligner")
    exe = os.path.join(build, "devel", "lib", "ll3d_aligner", "ll3d_pcl_peers")
    log_path = os.path.join(OUT, "pcl_peers_build.log")
    with open(log_path, "w") as lf:
        def make():
            return subprocess.run(["cmake", "--build", build, "--target", "ll3d_pcl_peers"],
                                  stdout=lf, stderr=lf).returncode == 0
        if not os.access(exe, os.X_OK):
            log("building ll3d_pcl_peers (PCL's registration templates: a minute or two)")
        ok = make() or (subprocess.run(["cmake", build], stdout=lf, stderr=lf).returncode == 0 and
                        make())
    if ok and os.access(exe, os.X_OK):
        return exe, None
    return None, "building ll3d_pcl_peers failed (see %s)" % log_path


# ---------------------------------------------------------------------------------------------
# trajectories


def read_tum(path):
    """Stamps and 4x4 poses of a TUM file."""
    stamps, poses = [], []
    with open(path) as f:
        for line in f:
            v = line.split()
            if not v or v[0].startswith("#"):
                continue
            t, x, y, z, qx, qy, qz, qw = map(float, v[:8])
            T = np.identity(4)
            T[:3, :3] = quat_to_matrix(qx, qy, qz, qw)
            T[:3, 3] = (x, y, z)
            stamps.append(t)
            poses.append(T)
    return np.array(stamps), poses


def quat_to_matrix(x, y, z, w):
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def rot_log(R):
    """Rotation vector (axis * angle, rad) of a rotation matrix."""
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    a = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if a < 1e-9:
        return 0.5 * w
    return a / (2.0 * math.sin(a)) * w  # the steps here are far from 180 degrees


def rot_exp(v):
    a = np.linalg.norm(v)
    K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    if a < 1e-12:
        return np.identity(3) + K
    return np.identity(3) + math.sin(a) / a * K + (1 - math.cos(a)) / a ** 2 * K @ K


def steps(poses):
    return [np.linalg.inv(a) @ b for a, b in zip(poses[:-1], poses[1:])]


def consensus_step(step_list):
    """Component-wise median of translations and of rotation vectors of a few step transforms."""
    C = np.identity(4)
    C[:3, 3] = np.median([s[:3, 3] for s in step_list], axis=0)
    C[:3, :3] = rot_exp(np.median([rot_log(s[:3, :3]) for s in step_list], axis=0))
    return C


def trim_tum(src, dst, n):
    with open(src) as f, open(dst, "w") as g:
        k = 0
        for line in f:
            if line.strip() and not line.startswith("#"):
                if k == n:
                    break
                k += 1
            g.write(line)


def accuracy(est, truth, json_path, log_path):
    r = subprocess.run(["/usr/bin/python3", os.path.join(ROOT, "scripts", "ll3d_accuracy_report"),
                        "--est", est, "--gt", truth, "--json", json_path], capture_output=True,
                       text=True)
    with open(log_path, "w") as f:
        f.write(r.stdout + r.stderr)
    if r.returncode != 0:
        return None
    with open(json_path) as f:
        j = json.load(f)
    ap = j["first_pose_aligned"]
    return {"trans_err_pct": j["relative"]["trans_err_pct"],
            "rot_err_deg_per_100m": j["relative"]["rot_err_deg_per_100m"],
            "ate_rmse_m": j["ate"]["rmse_m"], "final_z_err_m": ap["final_z_err_m"],
            "max_abs_z_err_m": ap["max_abs_z_err_m"], "max_pitch_err_deg": ap["max_pitch_err_deg"],
            "max_roll_err_deg": ap["max_roll_err_deg"], "final_trans_err_m": ap["final_trans_err_m"],
            "distance_m": j["distance_m"], "poses": j["poses"]["matched"]}


# ---------------------------------------------------------------------------------------------
# the systems

OURS_RE = re.compile(r"(\d+) sweeps in ([\d.]+) s \(([\d.]+) sweeps/s\); per sweep median ([\d.]+) ms, "
                     r"p95 ([\d.]+) ms[^;]*; aligned (\d+), rejected by the quality gate (\d+).*grid resets (\d+)")


def systems(args, bin_dir, venv_py, pcl_bin):
    """(key, label, threads, datasets, command(dataset, prefix) -> argv, kind, note): datasets is a
    subset of ("sim", "kitti"); label and note are strings or functions of the dataset."""
    cfg = os.path.join(ROOT, "config", "aligner.yaml")
    s = []

    def capped(d):  # the option that gives a peer the first d["n"] sweeps, when it is needed
        return ["--max-sweeps", str(d["n"])] if d.get("limited") else []

    def no_deskew(note):
        return lambda d: note + ("; raw drives: it has no deskew, so the raw sweeps as they are"
                                 if d.get("raw") else "")

    def ours(key, label, threads, datasets, extra, note):
        def cmd(d, prefix):
            return [os.path.join(bin_dir, "ll3d_align_bag"), d.get("ours_bag") or d["bag"], "--out",
                    prefix + ".tum", "--params", cfg, "--set", f"threads={threads}", "--quiet"] + extra + (
                        # raw driver output: deskewed from its time field, as a user would run it
                        ["--set", "deskew=auto"] if d.get("raw") else [])
        s.append((key, label, threads, datasets, cmd, "ours", note))

    ours("ours_t1", "ll3d_aligner, constant velocity", 1, ["sim", "kitti"], [],
         "headline: no odometry, like the peers; gravity direction from the bag's INS tf")
    ours("ours_t2", "ll3d_aligner, constant velocity", 2, ["sim", "kitti"], [], "")
    ours("ours_nograv", "ll3d_aligner, constant velocity, no gravity", 1, ["sim"],
         ["--no-gravity"], "exactly the peers' input (points only); on KITTI the bag has no tf anyway")
    ours("ours_ins", "ll3d_aligner + INS motion hint", 1, ["sim"], ["--odom-frame", "local_utm"],
         "uses the INS motion between sweeps as prediction (the peers get none)")
    if venv_py:
        for t in (1, 2):
            def kiss(d, prefix, t=t):
                return ([venv_py, os.path.join(HERE, "run_kiss_icp.py"), d["sweeps"], prefix,
                         "--threads", str(t)] + (["--deskew"] if d.get("raw") else []) + capped(d))
            s.append((f"kiss_t{t}", lambda d: "KISS-ICP" + (", deskew" if d.get("raw") else ""), t,
                      ["sim", "kitti"], kiss, "py",
                      lambda d: "default config, max_range 100 m (voxel 1 m), " +
                      ("deskew on with the per-point times of the raw sweeps (its poses stamped at "
                       "the sweep's last point, the instant it deskews to)" if d.get("raw") else
                       "deskew off (the sweeps are deskewed)")))
        for t in (1, 2):
            s.append((f"sgicp_t{t}", "small_gicp VGICP scan-to-model", t, ["sim", "kitti"],
                      lambda d, prefix, t=t: [venv_py, os.path.join(HERE, "run_small_gicp.py"),
                                              d["sweeps"], prefix, "--threads", str(t)] + capped(d),
                      "py",
                      no_deskew("its odometry example: 0.25 m downsample, 1 m Gaussian voxel map")))
    if pcl_bin:
        for key, m, label in (("pcl_icp", "icp_pt2pl", "PCL point-to-plane ICP"),
                              ("pcl_gicp", "gicp", "PCL GICP"), ("pcl_ndt", "ndt", "PCL NDT")):
            def cmd(d, prefix, m=m):
                c = [pcl_bin, m, d["sweeps"], prefix + ".tum", prefix + ".times", "--leaf",
                     str(args.pcl_leaf), "--max-seconds", str(args.pcl_max_seconds)]
                caps = [n for n in (args.pcl_max_sweeps, d["n"] if d.get("limited") else -1) if n >= 0]
                if caps:
                    c += ["--max-sweeps", str(min(caps))]
                return c
            s.append((key, label, 1, ["sim", "kitti"], cmd, "pcl",
                      no_deskew(f"scan-to-scan, {args.pcl_leaf} m voxel grid, constant-velocity guess" +
                                (" (target at full resolution, 1 m cells)" if m == "ndt" else ""))))
    return s


def at(v, d):
    """A label or note of systems(): a string, or a function of the dataset."""
    return v(d) if callable(v) else v


def run_system(entry, d, rdir):
    key, label, threads, datasets, cmd, kind, note = entry
    label, note = at(label, d), at(note, d)
    prefix = os.path.join(rdir, key)
    for ext in (".tum", ".times", ".json"):
        if os.path.exists(prefix + ext):
            os.remove(prefix + ext)
    argv = cmd(d, prefix)
    m = run_measured(argv, prefix + ".log")
    res = {"key": key, "label": label, "threads": threads, "kind": kind, "note": note,
           "dataset": d["name"], "command": " ".join(shlex.quote(a) for a in argv), **m}
    if m["rc"] != 0:
        res["error"] = f"exit {m['rc']}: " + tail(prefix + ".log", 5).strip().replace("\n", " | ")
        return res
    if kind == "ours":
        out = open(prefix + ".log").read()
        g = OURS_RE.search(out)
        if not g:
            res["error"] = "could not read ll3d_align_bag's summary line"
            return res
        res.update(sweeps=int(g.group(1)), e2e_sweeps_per_s=float(g.group(3)),
                   median_ms=float(g.group(4)), p95_ms=float(g.group(5)),
                   gate_rejected=int(g.group(7)), resets=int(g.group(8)))
    else:
        ms = np.loadtxt(prefix + ".times", ndmin=1)
        res.update(sweeps=len(ms), median_ms=float(np.median(ms)),
                   p95_ms=float(np.percentile(ms, 95)), mean_ms=float(np.mean(ms)))
        if kind == "py":
            with open(prefix + ".json") as f:
                info = json.load(f)
            res["e2e_sweeps_per_s"] = info["sweeps"] / info["loop_wall_s"]
            res["rss_before_loop_mib"] = info["rss_before_loop_mib"]
            if info.get("deskew"):
                res["deskew"] = {k: info.get(k) for k in ("time_min_s", "time_max_s",
                                                          "time_span_mean_s",
                                                          "sweeps_without_time_spread")}
        else:
            info = json.loads(open(prefix + ".log").read().splitlines()[-1])
            res["e2e_sweeps_per_s"] = info["sweeps"] / info["loop_wall_s"]
            res["points_after_downsample"] = info["points_after_downsample_mean"]
            res["not_converged"] = info["not_converged"]
    res["sweeps_per_s"] = 1000.0 / res["median_ms"]
    res["capped"] = res["sweeps"] < d["n"]
    res["tum"] = prefix + ".tum"
    return res


# ---------------------------------------------------------------------------------------------
# analysis and output


def add_ratios(results, datasets):
    """Speed and error against KISS-ICP on the same dataset of the same run (same thread count
    where it exists)."""
    for ds, d in datasets.items():
        rows = [r for r in results if r["dataset"] == ds and "error" not in r]
        kiss = {r["threads"]: r for r in rows if r["key"].startswith("kiss_")}
        for r in rows:
            k = kiss.get(r["threads"]) or kiss.get(1)
            if not k:
                continue
            r["speed_x_kiss"] = k["median_ms"] / r["median_ms"]
            r["vs_kiss_threads"] = k["threads"]
            if not d.get("sim") or not r.get("acc") or not k.get("acc"):
                continue
            kacc = k["acc"]
            if r["capped"]:  # KISS-ICP on the same first sweeps, so that the ratio compares alike
                trimmed = os.path.join(d["rdir"], f"{k['key']}_first{r['sweeps']}.tum")
                trim_tum(k["tum"], trimmed, r["sweeps"])
                kacc = accuracy(trimmed, d["truth_eval"], trimmed[:-4] + ".acc.json",
                                trimmed[:-4] + ".acc.log") or kacc
            if kacc["trans_err_pct"]:
                r["err_x_kiss"] = r["acc"]["trans_err_pct"] / kacc["trans_err_pct"]


def kitti_agreement(results):
    rows = [r for r in results if r["dataset"] == "kitti" and "error" not in r]
    traj = {}
    for r in rows:
        _, poses = read_tum(r["tum"])
        traj[r["key"]] = steps(poses)
    peers = [k for k in CONSENSUS if k in traj]
    for r in rows:
        # Leave-one-out: a peer is compared with the consensus of the other peers.
        algo = r["key"] if r["key"] in CONSENSUS else r["key"].replace("_t2", "_t1")
        others = [k for k in peers if k != algo]
        st = traj[r["key"]]
        n = min([len(st)] + [len(traj[k]) for k in others])
        if len(others) < 2 or n == 0:
            continue
        dt, dr = [], []
        for i in range(n):
            C = consensus_step([traj[k][i] for k in others])
            E = np.linalg.inv(C) @ st[i]
            dt.append(100.0 * np.linalg.norm(st[i][:3, 3] - C[:3, 3]))
            dr.append(math.degrees(np.linalg.norm(rot_log(E[:3, :3]))))
        r["kitti"] = {"steps": n, "consensus_of": others, "trans_cm_mean": float(np.mean(dt)),
                      "trans_cm_max": float(np.max(dt)), "rot_deg_mean": float(np.mean(dr)),
                      "rot_deg_max": float(np.max(dr)),
                      "step_m_mean": float(np.mean([np.linalg.norm(s[:3, 3]) for s in st[:n]]))}


def f(v, spec, suffix=""):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v, spec) + suffix


def label_of(r):
    s = r["label"]
    if r.get("capped"):
        s += f" (first {r['sweeps']} sweeps)"
    return s


def drive_title(d):
    """`NAME` (what it is; N sweeps, ~K points each[, raw]) of a simulated drive of a run."""
    n = f"first {d['n']} of {d['n_total']} sweeps" if d.get("limited") else f"{d['n']} sweeps"
    pts = f", ~{d['points_mean'] / 1000:.0f}k points each" if d.get("points_mean") else ""
    what = DRIVE_TEXT.get(d["name"])
    return f"`{d['name']}` ({(what + '; ') if what else ''}{n}{pts})"


def run_drives(run):
    """The simulated drives of a run (a peers.json before --drives had one, dataset "drive")."""
    if run.get("drives"):
        return run["drives"]
    return [{"name": "drive", "n": run.get("sweeps", 300), "n_total": run.get("sweeps", 300),
             "points_mean": 120000.0, "raw": False}]


def tables(results, drives):
    """(title, header, rows): speed and accuracy per simulated drive, then the KITTI table."""
    out = []
    for d in drives:
        drive = [r for r in results if r["dataset"] == d["name"]]
        speed = []
        for r in drive:
            if "error" in r:
                speed.append([label_of(r), str(r["threads"]), "failed: " + r["error"][:60]] + [""] * 7)
                continue
            speed.append([label_of(r), str(r["threads"]), f(r["median_ms"], ".1f"),
                          f(r["p95_ms"], ".1f"), f(r["sweeps_per_s"], ".1f"),
                          f(r.get("e2e_sweeps_per_s"), ".1f"), f(r["peak_rss_mib"], ".0f"),
                          f(r.get("speed_x_kiss"), ".2f", "×"), f(r["cpu_s"] / r["wall_s"], ".2f"),
                          f(r["others_cores"], ".2f")])
        acc = []
        for r in drive:
            a = r.get("acc")
            if not a:
                continue
            acc.append([label_of(r), str(r["threads"]), f(a["trans_err_pct"], ".3f"),
                        f(a["rot_err_deg_per_100m"], ".3f"), f(a["ate_rmse_m"], ".3f"),
                        f(a["final_z_err_m"], "+.3f"), f(a["max_abs_z_err_m"], ".3f"),
                        f(a["max_pitch_err_deg"], ".3f"), f(a["max_roll_err_deg"], ".3f"),
                        f(r.get("err_x_kiss"), ".2f", "×")])
        raw = (", raw (motion-distorted) sweeps"
               if d.get("raw") and "raw" not in DRIVE_TEXT.get(d["name"], "") else "")
        out += [
            (f"Speed — simulated drive {drive_title(d)}{raw}",
             ["system", "threads", "median ms", "p95 ms", "sweeps/s", "sweeps/s e2e", "peak RSS MiB",
              "speed ×KISS", "cores busy", "others' load"], speed),
            (f"Accuracy — simulated drive `{d['name']}` against ground truth" +
             (", raw sweeps" if d.get("raw") else ""),
             ["system", "threads", "rel. trans %", "rot °/100 m", "ATE RMSE m", "final z err m",
              "max |z err| m", "max pitch °", "max roll °", "error ×KISS"], acc),
        ]
    kt = []
    for r in results:
        if r["dataset"] != "kitti":
            continue
        if "error" in r:
            kt.append([label_of(r), str(r["threads"]), "failed: " + r["error"][:60]] + [""] * 6)
            continue
        k = r.get("kitti") or {}
        kt.append([r["label"], str(r["threads"]), f(r["median_ms"], ".1f"), f(r["p95_ms"], ".1f"),
                   f(r["peak_rss_mib"], ".0f"), f(r.get("speed_x_kiss"), ".2f", "×"),
                   f(k.get("step_m_mean"), ".3f"),
                   f(k.get("trans_cm_mean"), ".1f") + " / " + f(k.get("trans_cm_max"), ".1f"),
                   f(k.get("rot_deg_mean"), ".3f") + " / " + f(k.get("rot_deg_max"), ".3f")])
    if kt:
        out.append(("Real KITTI sweeps (00, 000000–000005, 124k points): speed and agreement of each "
                    "step with the peers' consensus",
                    ["system", "threads", "median ms", "p95 ms", "peak RSS MiB", "speed ×KISS",
                     "step m", "Δtrans cm mean / max", "Δrot ° mean / max"], kt))
    return out


def text_table(title, header, rows):
    w = [max(len(str(x)) for x in col) for col in zip(header, *rows)] if rows else [len(h) for h in header]
    out = [title, "-" * len(title)]
    out.append("  ".join(h.ljust(w[i]) if i == 0 else h.rjust(w[i]) for i, h in enumerate(header)))
    for r in rows:
        out.append("  ".join(str(x).ljust(w[i]) if i == 0 else str(x).rjust(w[i])
                             for i, x in enumerate(r)))
    return "\n".join(out)


def md_table(title, header, rows):
    def row(cells):  # a '|' inside a cell (|z err|) would end the cell
        return "| " + " | ".join(str(x).replace("|", "\\|") for x in cells) + " |"
    out = [f"### {title}", "", row(header),
           "|" + "|".join("---" if i == 0 else "--:" for i in range(len(header))) + "|"]
    out += [row(r) for r in rows]
    return "\n".join(out)


NOTES = """\
- **Timing.** ms per sweep is timed inside each system's own loop around its per-sweep call
  (ll3d_align_bag: `Tracker::process`; KISS-ICP: `register_frame`; small_gicp: preprocess + align +
  insert; PCL: downsample + normals + align + target update), without reading the input.
  *sweeps/s* = 1000 / median (the median resists the other load of a shared machine);
  *sweeps/s e2e* = sweeps / wall time of the whole loop including reading the input (the bag for
  ll3d_align_bag, .npy files for the peers). *speed ×KISS* = KISS-ICP's median / this median, with
  the KISS-ICP run of the same thread count (1 thread where there is none).
- **Memory.** Peak RSS of each system's process (getrusage); the Python peers include the
  interpreter and numpy (their RSS before the first sweep is in peers.json, `rss_before_loop_mib`).
- **cores busy** = CPU time / wall time of the process (what the thread setting really used);
  **others' load** = cores the rest of the machine kept busy during that run (/proc/stat), i.e.
  how shared the 2 cores were while it was measured.
- **Accuracy.** `scripts/ll3d_accuracy_report` on each trajectory against the drive's truth:
  relative errors over 100 and 200 m segments (KITTI devkit; 10–50 % of the drive when it is
  shorter), ATE after an SE(3) fit, z / pitch / roll errors after aligning the first pose.
  *error ×KISS* = relative translation error / KISS-ICP's on the same drive (same threads), over
  the same first sweeps when a run was capped.
- **Drives.** Each simulated drive has its own tables; the named drives are those of
  `ll3d_simulate_drive --drive NAME` (`ll3d_aligner/sim/drive.hpp`). `--max-sweeps N` gives every
  system the first N sweeps of each simulated drive (the peers the first N dumped sweeps,
  ll3d_aligner a bag of them with their tf) and scores them against the truth up to there.
- **Raw drives** (`raw`, `…-raw`): every point is in the sensor frame of the instant it fired,
  stamp + its `time` field (0–0.1 s, the spin). KISS-ICP runs with its deskew on and gets those
  per-point times, as its own ROS readers pass them: it moves the points into the frame of the
  sweep's latest point using its last step, so its pose of a sweep is stamped at stamp + the
  sweep's largest time (≈ the next spin's start) for the accuracy report. small_gicp and the PCL
  peers have no deskew and take the raw sweeps as they are (their poses at the stamp).
- **Fairness.** Every peer gets the points only and predicts by constant velocity. ll3d_aligner's
  headline rows also read the gravity direction from the bag's INS tf for its pitch/roll regularizer
  (the design of the package); the *no gravity* row takes points only, exactly like the peers; the
  *INS motion hint* row also uses the INS motion between sweeps. The KITTI bag has no tf, so there
  ll3d_aligner runs without gravity, on the points only. `threads` of ll3d_aligner acts on
  association passes of ≥ 20k points only, so with the default 10k-point alignment subset 2 threads
  change nothing.
- **KITTI.** No ground truth: for each step k→k+1 the consensus is the component-wise median of
  the translation and rotation vector of the peers' steps (KISS-ICP, small_gicp, PCL ICP / GICP /
  NDT, one run each; a peer is compared with the consensus of the *other* peers). Δtrans = |t − t_c|,
  Δrot = angle(R_c⁻¹ R). Six sweeps: a sanity check of agreement, not an accuracy figure, and the
  first sweep of each system (map initialisation) is in its ms figures.
"""


def plot(results, drives, path, title):
    """A row of four panels per simulated drive: time per sweep (with the KITTI median), relative
    translation error, final height error, tilt error; one colour per kind of system."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kitti = {r["key"]: r for r in results if r["dataset"] == "kitti" and "error" not in r}
    rows = [(d, [r for r in results if r["dataset"] == d["name"] and "error" not in r])
            for d in drives]
    rows = [(d, rs) for d, rs in rows if rs]
    if not rows:
        return
    heights = [1.2 + 0.3 * len(rs) for _, rs in rows]
    fig, axs = plt.subplots(len(rows), 4, figsize=(22, 1.0 + sum(heights)), dpi=90,
                            layout="constrained", squeeze=False,
                            gridspec_kw={"height_ratios": heights})
    for i, (d, drive) in enumerate(rows):
        names = [f"{label_of(r)} ({r['threads']}t)" for r in drive]
        colors = ["tab:red" if r["kind"] == "ours" else "tab:blue" if r["kind"] == "py" else
                  "tab:green" for r in drive]
        y = np.arange(len(drive))
        n = f"first {d['n']} of {d['n_total']}" if d.get("limited") else f"{d['n']}"
        tag = f"{d['name']} ({n} sweeps{', raw' if d.get('raw') else ''})"

        def panel(ax, v, xlabel, t):
            ax.barh(y, v, color=colors, alpha=0.85)
            ax.set_xscale("log")
            ax.set_yticks(y, names if ax is axs[i, 0] else [""] * len(y), fontsize=8)
            ax.invert_yaxis()
            ax.set_xlabel(xlabel, fontsize=9)
            ax.set_title(f"{tag}: {t}", fontsize=10)
            ax.grid(True, axis="x", which="both", alpha=0.3)

        def acc(key):
            return [abs(r["acc"][key]) if r.get("acc") else np.nan for r in drive]

        ax = axs[i, 0]
        panel(ax, [r["median_ms"] for r in drive], "ms per sweep (log)", "time per sweep")
        ax.plot([r["p95_ms"] for r in drive], y, "k|", ms=12, mew=2)
        ax.plot([kitti.get(r["key"], {}).get("median_ms", np.nan) for r in drive], y, "D",
                color="orange", ms=5)
        panel(axs[i, 1], acc("trans_err_pct"), "relative translation error % (log)",
              "relative translation error")
        panel(axs[i, 2], acc("final_z_err_m"), "|final z error| m (log)", "final height error")
        panel(axs[i, 3], [max(r["acc"]["max_pitch_err_deg"], r["acc"]["max_roll_err_deg"])
                          if r.get("acc") else np.nan for r in drive],
              "max(max |pitch err|, max |roll err|) ° (log)", "tilt error")
    fig.suptitle(title + "\nred: ll3d_aligner, blue: Python peers (KISS-ICP, small_gicp), "
                 "green: PCL. Time per sweep: bar = median on the drive, | = p95, "
                 "orange \u25c6 = median on the KITTI sweeps", fontsize=11)
    fig.savefig(path)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------


def report(run):
    """The tables on the terminal, peers.md and peers.png, from the figures of one run (peers.json)."""
    mach, results, src, versions = run["machine"], run["results"], run["source"], run["versions"]
    missing, cmdline, elapsed = run["missing"], run["command"], run["elapsed_s"]
    o = mach["others_cores_mean"]
    busy = ("idle" if o < 0.1 else "lightly loaded" if o < 0.5 else
            "BUSY: the timings are inflated and the 2-thread figures unreliable")
    head = (f"Machine: {mach['nproc']} cores, {mach['cpu']}, {mach['memory']}, Linux {mach['kernel']}; "
            f"load average {mach['loadavg_start'][0]:.2f} at the start, {mach['loadavg_end'][0]:.2f} at "
            f"the end; other processes kept {o:.2f} of the {mach['nproc']} cores "
            f"busy on average during the measurements ({busy}). Measured: commit {src['commit']}" +
            (f" + uncommitted changes in {', '.join(src['modified'])}" if src["modified"] else "") +
            ". Peers: " + ", ".join(f"{k} {v}" for k, v in versions.items() if k != "numpy") +
            f". Command: `{cmdline}` ({elapsed / 60:.1f} min, {run['date']}).")
    drives = run_drives(run)
    head += " Simulated drives: " + "; ".join(
        f"{d['name']} ({d['n']}" + (f" of {d['n_total']}" if d.get("limited") else "") + " sweeps" +
        (", raw" if d.get("raw") else "") + ")" for d in drives) + "."
    tabs = tables(results, drives)
    print()
    print(head.replace("`", ""))
    for title, header, rows in tabs:
        print()
        print(text_table(title.replace("`", ""), header, rows))
    for what, why in missing.items():
        print(f"\nNOT RUN: {what}: {why}")
    md = ["# ll3d_aligner against its peers", "", head, ""]
    for t in tabs:
        md += [md_table(*t), ""]
    if missing:
        md += ["Not run: " + "; ".join(f"{k}: {v}" for k, v in missing.items()), ""]
    md += ["### Settings", ""]
    seen = set()
    for r in results:
        if r["note"] and (r["label"], r["note"]) not in seen:
            seen.add((r["label"], r["note"]))
            md.append(f"- {r['label']}: {r['note']}")
    md += ["", "### How to read it", "", NOTES]
    with open(os.path.join(OUT, "peers.md"), "w") as fh:
        fh.write("\n".join(md))
    try:
        plot(results, drives, os.path.join(OUT, "peers.png"),
             f"ll3d_aligner against its peers — {mach['nproc']} cores, {mach['cpu']}, other load "
             f"{o:.2f} cores — {cmdline}")
    except Exception as e:  # a missing matplotlib must not lose the tables
        log(f"plot failed: {e}")
    print()
    log(f"tables: {os.path.join(OUT, 'peers.md')}, plot: {os.path.join(OUT, 'peers.png')}, "
        f"all figures: {os.path.join(OUT, 'peers.json')}; {elapsed / 60:.1f} min")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ws", required=True, help="the colcon workspace ./run built into")
    ap.add_argument("--drives", default=DEFAULT_DRIVES,
                    help="comma-separated simulated drives, ll3d_simulate_drive's names "
                    f"({DEFAULT_DRIVES})")
    ap.add_argument("--sweeps", type=int, default=300,
                    help="sweeps of the `default` drive (300; cached as drive_seed1_N.bag like the "
                    "demo); the other drives have their own lengths")
    ap.add_argument("--max-sweeps", type=int, default=-1,
                    help="every system on the first N sweeps of each simulated drive only (a smoke "
                    "test; default: all)")
    ap.add_argument("--pcl-leaf", type=float, default=0.5, help="PCL peers' voxel-grid leaf, m (0.5)")
    ap.add_argument("--pcl-max-sweeps", type=int, default=-1,
                    help="cap the PCL peers at the first N sweeps (default: all)")
    ap.add_argument("--pcl-max-seconds", type=float, default=240.0,
                    help="stop a PCL peer once its timed total exceeds this (s, default 240)")
    ap.add_argument("--only", default="", help="comma-separated system keys to run (default: all)")
    ap.add_argument("--no-build", action="store_true",
                    help="measure the tools as they are built: no `cmake --build` of ll3d_align_bag "
                    "before measuring, and the PCL peers only if ll3d_pcl_peers is built already")
    ap.add_argument("--report-only", action="store_true",
                    help="measure nothing: print the tables and write peers.md/png again from the "
                    "figures of the last run (.cache/bench/peers.json)")
    args = ap.parse_args()
    if args.report_only:
        with open(os.path.join(OUT, "peers.json")) as fh:
            report(json.load(fh))
        return 0

    t_start = time.monotonic()
    os.makedirs(OUT, exist_ok=True)
    ws = os.path.abspath(args.ws)
    bin_dir = os.path.join(ws, "install", "ll3d_aligner", "lib", "ll3d_aligner")
    drive_list = [n.strip() for n in args.drives.split(",") if n.strip()]
    if len(set(drive_list)) != len(drive_list):
        ap.error(f"--drives names a drive twice: {args.drives}")
    known = drive_names(bin_dir)
    unknown = [n for n in drive_list if (known is not None and n not in known) or n == "kitti"]
    if unknown:
        ap.error(f"unknown drive(s) {', '.join(unknown)}; ll3d_simulate_drive knows: "
                 f"{', '.join(known or [])}")
    cmdline = ("LL3D_WS=%s " % os.environ["LL3D_WS"] if os.environ.get("LL3D_WS") else "") + \
        "./run bench" + "".join(" " + shlex.quote(a) for a in sys.argv[1:] if a != "--ws" and a != args.ws)
    mach = machine_info()
    log(f"command: {cmdline}")
    log(f"machine: {mach['nproc']} cores ({mach['cpu']}), {mach['memory']}, Linux {mach['kernel']}, "
        f"load average {mach['loadavg_start'][0]:.2f}")

    bags = {name: ensure_drive(bin_dir, name, args.sweeps) for name in drive_list}
    kitti_bag, kitti_n = ensure_kitti_bag(bin_dir)
    log("dumping the sweeps to .npy for the peers (once per bag, cached)")
    datasets = {}
    for name in drive_list:
        bag, truth = bags[name]
        stem = os.path.splitext(os.path.basename(bag))[0]
        sweeps_dir, info = dump(bag, os.path.join(OUT, "sweeps_" + stem), args.max_sweeps)
        total = info["bag_sweeps"]
        n = total if args.max_sweeps < 0 else min(total, args.max_sweeps)
        stamps = np.load(os.path.join(sweeps_dir, "stamps.npy"))
        if is_raw(name) and not info.get("time_field"):
            raise SystemExit(f"[bench] {bag}: a raw drive without per-point times")
        rdir = os.path.join(OUT, "runs", name)
        os.makedirs(rdir, exist_ok=True)
        d = {"name": name, "sim": True, "raw": is_raw(name), "bag": bag, "truth": truth,
             "sweeps": sweeps_dir, "n": n, "n_total": total, "limited": n < total,
             "points_mean": info.get("points_mean"),
             "time_range_s": [info.get("time_min_s"), info.get("time_max_s")], "rdir": rdir,
             "truth_eval": truth}
        if d["limited"]:
            d["truth_eval"] = trim_truth(truth, os.path.join(rdir, f"truth_first{n}.tum"),
                                         float(stamps[n - 1]))
        log(f"drive {name}: {d['n']}" + (" (--max-sweeps)" if d["limited"] else "") + " sweeps, " +
            f"~{(d['points_mean'] or 0) / 1000:.0f}k points each" +
            (f", raw: per-point times {d['time_range_s'][0]:.4f} .. {d['time_range_s'][1]:.4f} s"
             if d["raw"] else ""))
        datasets[name] = d
    kdir, kinfo = dump(kitti_bag, os.path.join(OUT, "sweeps_kitti"))
    datasets["kitti"] = {"name": "kitti", "sim": False, "raw": False, "bag": kitti_bag, "n": kitti_n,
                         "sweeps": kdir, "rdir": os.path.join(OUT, "runs", "kitti")}
    os.makedirs(datasets["kitti"]["rdir"], exist_ok=True)
    missing = {}
    venv_py, versions = ensure_venv()
    if venv_py is None:
        missing["KISS-ICP, small_gicp"] = versions
        versions = {}
    if args.no_build:
        exe = os.path.join(ws, "build", "ll3d_aligner", "devel", "lib", "ll3d_aligner", "ll3d_pcl_peers")
        pcl_bin, why = (exe, None) if os.access(exe, os.X_OK) else (None, "not built (--no-build)")
    else:
        pcl_bin, why = ensure_pcl_peers(ws)
    if pcl_bin is None:
        missing["PCL peers"] = why
    pcl_version = "?"
    for d in os.listdir("/usr/include"):
        if d.startswith("pcl-"):
            pcl_version = d[4:]
    versions["PCL"] = pcl_version
    for what, why in missing.items():
        log(f"NOT RUN: {what}: {why}")
    if not args.no_build:
        refresh_build(ws, ["ll3d_align_bag"])
    src = source_state()
    log(f"measuring commit {src['commit']}" +
        (f" with uncommitted changes in {', '.join(src['modified'])}" if src["modified"] else "") +
        (" (--no-build: the tools as built)" if args.no_build else ""))

    entries = systems(args, bin_dir, venv_py, pcl_bin)
    if args.only:
        keep = set(args.only.split(","))
        entries = [e for e in entries if e[0] in keep]
    results = []
    for ds, d in datasets.items():
        kind = "sim" if d["sim"] else "kitti"
        todo = [e for e in entries if kind in e[3]]
        if d.get("limited") and any(e[5] == "ours" for e in todo):
            # ll3d_align_bag has no sweep limit: a bag of the first n sweeps, for this drive's runs.
            d["ours_bag"] = trim_bag(d["bag"], d["n"], os.path.join(d["rdir"], f"first{d['n']}.bag"))
        try:
            for e in todo:
                log(f"{ds}: {at(e[1], d)}, {e[2]} thread(s) ...")
                r = run_system(e, d, d["rdir"])
                if "error" in r:
                    log(f"  FAILED: {r['error']}")
                else:
                    msg = (f"  {r['sweeps']} sweeps, median {r['median_ms']:.1f} ms, p95 "
                           f"{r['p95_ms']:.1f} ms, peak RSS {r['peak_rss_mib']:.0f} MiB, others' load "
                           f"{r['others_cores']:.2f} cores")
                    if r.get("deskew"):
                        k = r["deskew"]
                        msg += (f", deskew with per-point times {k['time_min_s']:.4f} .. "
                                f"{k['time_max_s']:.4f} s")
                    if d["sim"]:
                        r["acc"] = accuracy(r["tum"], d["truth_eval"],
                                            os.path.join(d["rdir"], e[0] + ".acc.json"),
                                            os.path.join(d["rdir"], e[0] + ".acc.log"))
                        if r["acc"]:
                            msg += f", rel. trans {r['acc']['trans_err_pct']:.3f} %"
                    log(msg)
                results.append(r)
        finally:
            if d.get("ours_bag"):
                os.remove(d.pop("ours_bag"))
    add_ratios(results, datasets)
    kitti_agreement(results)

    mach["loadavg_end"] = os.getloadavg()
    others = [r["others_cores"] for r in results if "others_cores" in r]
    mach["others_cores_mean"] = float(np.mean(others)) if others else float("nan")
    drives = [{k: datasets[n][k] for k in ("name", "raw", "n", "n_total", "limited", "points_mean",
                                           "time_range_s", "bag", "truth", "truth_eval")}
              for n in drive_list]
    run = {"machine": mach, "command": cmdline, "source": src, "versions": versions,
           "missing": missing, "sweeps": args.sweeps, "max_sweeps": args.max_sweeps, "drives": drives,
           "elapsed_s": time.monotonic() - t_start, "date": time.strftime("%Y-%m-%d %H:%M"),
           "results": results}
    with open(os.path.join(OUT, "peers.json"), "w") as fh:
        json.dump(run, fh, indent=1, default=str)
    report(run)
    return 0 if not any("error" in r for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
