#!/usr/bin/python3
"""The peer comparison benchmark behind `./run bench`: ll3d_aligner against the odometries a user
would pick instead (KISS-ICP, small_gicp, PCL's point-to-plane ICP / GICP / NDT), each run as its
users run it, one after the other, on the very same sweeps, in one invocation on this machine.

Inputs: the simulated sample drive (300 sweeps with ground truth; generated once and cached as
`./run demo` does) and the real KITTI sweeps in ../shared/data/kitti_00_scans (no ground truth:
each system's steps are compared with the consensus of the peers). The bags are dumped once to
.npy (dump_bag.py) for the peers; ll3d_aligner reads the bags with its own tool, ll3d_align_bag.

Per system: median and p95 ms per sweep (timed inside each system's own loop around its per-sweep
call, i.e. registration + map update, without file reading), sweeps/s at the median, sweeps/s end
to end (reading included), peak RSS of its process, threads; accuracy on the drive from
scripts/ll3d_accuracy_report; ratios against KISS-ICP from the same run. Outputs: tables on the
terminal, .cache/bench/peers.md, .cache/bench/peers.png, .cache/bench/peers.json.

Usage: /usr/bin/python3 benchmarks/peers/run_peers.py --ws WS [options]   (`./run bench [options]`)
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


def ensure_drive(bin_dir, sweeps):
    """The sample drive, cached exactly as `./run demo` caches it."""
    bag = os.path.join(CACHE, f"drive_seed1_{sweeps}.bag")
    truth = os.path.join(CACHE, f"drive_seed1_{sweeps}_truth.tum")
    if not all(os.path.exists(p) and os.path.getsize(p) > 0 for p in (bag, truth)):
        log(f"generating the sample drive ({sweeps} sweeps, ~1 min, cached in {CACHE})")
        subprocess.run([os.path.join(bin_dir, "ll3d_simulate_drive"), "--bag", bag + ".tmp",
                        "--truth", truth, "--sweeps", str(sweeps)], check=True)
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


def dump(bag, out_dir):
    subprocess.run(["/usr/bin/python3", os.path.join(HERE, "dump_bag.py"), bag, out_dir], check=True,
                   stdout=subprocess.DEVNULL)
    return out_dir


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
                     r"p95 ([\d.]+) ms; aligned (\d+), rejected by the quality gate (\d+).*grid resets (\d+)")


def systems(args, bin_dir, venv_py, pcl_bin):
    """(key, label, threads, datasets, command(dataset) -> argv, kind, note)."""
    cfg = os.path.join(ROOT, "config", "aligner.yaml")
    s = []

    def ours(key, label, threads, datasets, extra, note):
        def cmd(d, prefix):
            return [os.path.join(bin_dir, "ll3d_align_bag"), d["bag"], "--out", prefix + ".tum",
                    "--params", cfg, "--set", f"threads={threads}", "--quiet"] + extra
        s.append((key, label, threads, datasets, cmd, "ours", note))

    ours("ours_t1", "ll3d_aligner, constant velocity", 1, ["drive", "kitti"], [],
         "headline: no odometry, like the peers; gravity direction from the bag's INS tf")
    ours("ours_t2", "ll3d_aligner, constant velocity", 2, ["drive", "kitti"], [], "")
    ours("ours_nograv", "ll3d_aligner, constant velocity, no gravity", 1, ["drive"],
         ["--no-gravity"], "exactly the peers' input (points only); on KITTI the bag has no tf anyway")
    ours("ours_ins", "ll3d_aligner + INS motion hint", 1, ["drive"], ["--odom-frame", "local_utm"],
         "uses the INS motion between sweeps as prediction (the peers get none)")
    if venv_py:
        for t in (1, 2):
            s.append((f"kiss_t{t}", "KISS-ICP", t, ["drive", "kitti"],
                      lambda d, prefix, t=t: [venv_py, os.path.join(HERE, "run_kiss_icp.py"),
                                              d["sweeps"], prefix, "--threads", str(t)],
                      "py", "default config, max_range 100 m (voxel 1 m), deskew off"))
        for t in (1, 2):
            s.append((f"sgicp_t{t}", "small_gicp VGICP scan-to-model", t, ["drive", "kitti"],
                      lambda d, prefix, t=t: [venv_py, os.path.join(HERE, "run_small_gicp.py"),
                                              d["sweeps"], prefix, "--threads", str(t)],
                      "py", "its odometry example: 0.25 m downsample, 1 m Gaussian voxel map"))
    if pcl_bin:
        for key, m, label in (("pcl_icp", "icp_pt2pl", "PCL point-to-plane ICP"),
                              ("pcl_gicp", "gicp", "PCL GICP"), ("pcl_ndt", "ndt", "PCL NDT")):
            def cmd(d, prefix, m=m):
                c = [pcl_bin, m, d["sweeps"], prefix + ".tum", prefix + ".times", "--leaf",
                     str(args.pcl_leaf), "--max-seconds", str(args.pcl_max_seconds)]
                if args.pcl_max_sweeps >= 0:
                    c += ["--max-sweeps", str(args.pcl_max_sweeps)]
                return c
            s.append((key, label, 1, ["drive", "kitti"], cmd, "pcl",
                      f"scan-to-scan, {args.pcl_leaf} m voxel grid, constant-velocity guess" +
                      (" (target at full resolution, 1 m cells)" if m == "ndt" else "")))
    return s


def run_system(entry, d, rdir):
    key, label, threads, datasets, cmd, kind, note = entry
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


def add_ratios(results, drive_truth, rdir):
    """Speed and error against KISS-ICP of the same run (same thread count where it exists)."""
    for ds in ("drive", "kitti"):
        rows = [r for r in results if r["dataset"] == ds and "error" not in r]
        kiss = {r["threads"]: r for r in rows if r["key"].startswith("kiss_")}
        for r in rows:
            k = kiss.get(r["threads"]) or kiss.get(1)
            if not k:
                continue
            r["speed_x_kiss"] = k["median_ms"] / r["median_ms"]
            r["vs_kiss_threads"] = k["threads"]
            if ds != "drive" or not r.get("acc") or not k.get("acc"):
                continue
            kacc = k["acc"]
            if r["capped"]:  # KISS-ICP on the same first sweeps, so that the ratio compares alike
                trimmed = os.path.join(rdir, f"{k['key']}_first{r['sweeps']}.tum")
                trim_tum(k["tum"], trimmed, r["sweeps"])
                kacc = accuracy(trimmed, drive_truth, trimmed[:-4] + ".acc.json",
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


def tables(results, drive_n):
    """(title, header, rows) of the three tables."""
    drive = [r for r in results if r["dataset"] == "drive"]
    kitti = [r for r in results if r["dataset"] == "kitti"]
    speed = []
    for r in drive:
        if "error" in r:
            speed.append([label_of(r), str(r["threads"]), "failed: " + r["error"][:60]] + [""] * 7)
            continue
        speed.append([label_of(r), str(r["threads"]), f(r["median_ms"], ".1f"), f(r["p95_ms"], ".1f"),
                      f(r["sweeps_per_s"], ".1f"), f(r.get("e2e_sweeps_per_s"), ".1f"),
                      f(r["peak_rss_mib"], ".0f"), f(r.get("speed_x_kiss"), ".2f", "×"),
                      f(r["cpu_s"] / r["wall_s"], ".2f"), f(r["others_cores"], ".2f")])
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
    kt = []
    for r in kitti:
        if "error" in r:
            kt.append([label_of(r), str(r["threads"]), "failed: " + r["error"][:60]] + [""] * 6)
            continue
        k = r.get("kitti") or {}
        kt.append([r["label"], str(r["threads"]), f(r["median_ms"], ".1f"), f(r["p95_ms"], ".1f"),
                   f(r["peak_rss_mib"], ".0f"), f(r.get("speed_x_kiss"), ".2f", "×"),
                   f(k.get("step_m_mean"), ".3f"),
                   f(k.get("trans_cm_mean"), ".1f") + " / " + f(k.get("trans_cm_max"), ".1f"),
                   f(k.get("rot_deg_mean"), ".3f") + " / " + f(k.get("rot_deg_max"), ".3f")])
    return [
        (f"Speed — simulated drive ({drive_n} sweeps, ~120k points each)",
         ["system", "threads", "median ms", "p95 ms", "sweeps/s", "sweeps/s e2e", "peak RSS MiB",
          "speed ×KISS", "cores busy", "others' load"], speed),
        ("Accuracy — simulated drive against ground truth",
         ["system", "threads", "rel. trans %", "rot °/100 m", "ATE RMSE m", "final z err m",
          "max |z err| m", "max pitch °", "max roll °", "error ×KISS"], acc),
        ("Real KITTI sweeps (00, 000000–000005, 124k points): speed and agreement of each step "
         "with the peers' consensus",
         ["system", "threads", "median ms", "p95 ms", "peak RSS MiB", "speed ×KISS",
          "step m", "Δtrans cm mean / max", "Δrot ° mean / max"], kt),
    ]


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
- **Accuracy.** `scripts/ll3d_accuracy_report` on each trajectory: relative errors over 100 and
  200 m segments (KITTI devkit), ATE after an SE(3) fit, z / pitch / roll errors after aligning the
  first pose. *error ×KISS* = relative translation error / KISS-ICP's (same threads), over the
  same first sweeps when a run was capped.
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


def plot(results, path, title):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drive = [r for r in results if r["dataset"] == "drive" and "error" not in r]
    kitti = {r["key"]: r for r in results if r["dataset"] == "kitti" and "error" not in r}
    names = [f"{label_of(r)} ({r['threads']}t)" for r in drive]
    colors = ["tab:red" if r["kind"] == "ours" else "tab:blue" if r["kind"] == "py" else "tab:green"
              for r in drive]
    y = np.arange(len(drive))
    fig, axs = plt.subplots(2, 2, figsize=(16, 10), dpi=100, layout="constrained")

    ax = axs[0, 0]
    med = [r["median_ms"] for r in drive]
    p95 = [r["p95_ms"] for r in drive]
    ax.barh(y, med, color=colors, alpha=0.85, label="median")
    ax.plot(p95, y, "k|", ms=14, mew=2, label="p95")
    kt = [kitti.get(r["key"], {}).get("median_ms", np.nan) for r in drive]
    ax.plot(kt, y, "D", color="orange", ms=6, label="median on the KITTI sweeps")
    ax.set_xscale("log")
    ax.set_yticks(y, names, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("ms per sweep (log), simulated drive")
    ax.set_title("Time per sweep (registration + map update)")
    ax.grid(True, axis="x", which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.17), ncol=3)

    def accbar(ax, key, xlabel, t):
        v = [r.get("acc", {}).get(key, np.nan) if r.get("acc") else np.nan for r in drive]
        ax.barh(y, np.abs(v), color=colors, alpha=0.85)
        ax.set_xscale("log")
        ax.set_yticks(y, names, fontsize=8)
        ax.invert_yaxis()
        ax.set_xlabel(xlabel)
        ax.set_title(t)
        ax.grid(True, axis="x", which="both", alpha=0.3)

    accbar(axs[0, 1], "trans_err_pct", "relative translation error % (log)",
           "Relative translation error, simulated drive")
    accbar(axs[1, 0], "final_z_err_m", "|final z error| m (log)", "Final height error, simulated drive")
    ax = axs[1, 1]
    v = [max(r["acc"]["max_pitch_err_deg"], r["acc"]["max_roll_err_deg"]) if r.get("acc") else np.nan
         for r in drive]
    ax.barh(y, v, color=colors, alpha=0.85)
    ax.set_xscale("log")
    ax.set_yticks(y, names, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("max(max |pitch error|, max |roll error|) ° (log)")
    ax.set_title("Tilt error, simulated drive")
    ax.grid(True, axis="x", which="both", alpha=0.3)
    fig.suptitle(title, fontsize=11)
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
    tabs = tables(results, run["sweeps"])
    print()
    print(head.replace("`", ""))
    for t in tabs:
        print()
        print(text_table(*t))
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
        plot(results, os.path.join(OUT, "peers.png"),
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
    ap.add_argument("--sweeps", type=int, default=300, help="sweeps of the simulated drive (300)")
    ap.add_argument("--pcl-leaf", type=float, default=0.5, help="PCL peers' voxel-grid leaf, m (0.5)")
    ap.add_argument("--pcl-max-sweeps", type=int, default=-1,
                    help="cap the PCL peers at the first N sweeps (default: all)")
    ap.add_argument("--pcl-max-seconds", type=float, default=240.0,
                    help="stop a PCL peer once its timed total exceeds this (s, default 240)")
    ap.add_argument("--only", default="", help="comma-separated system keys to run (default: all)")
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
    cmdline = ("LL3D_WS=%s " % os.environ["LL3D_WS"] if os.environ.get("LL3D_WS") else "") + \
        "./run bench" + "".join(" " + shlex.quote(a) for a in sys.argv[1:] if a != "--ws" and a != args.ws)
    mach = machine_info()
    log(f"command: {cmdline}")
    log(f"machine: {mach['nproc']} cores ({mach['cpu']}), {mach['memory']}, Linux {mach['kernel']}, "
        f"load average {mach['loadavg_start'][0]:.2f}")

    drive_bag, truth = ensure_drive(bin_dir, args.sweeps)
    kitti_bag, kitti_n = ensure_kitti_bag(bin_dir)
    log("dumping the sweeps to .npy for the peers (once)")
    datasets = {
        "drive": {"name": "drive", "bag": drive_bag, "n": args.sweeps,
                  "sweeps": dump(drive_bag, os.path.join(OUT, f"sweeps_drive{args.sweeps}"))},
        "kitti": {"name": "kitti", "bag": kitti_bag, "n": kitti_n,
                  "sweeps": dump(kitti_bag, os.path.join(OUT, "sweeps_kitti"))},
    }
    missing = {}
    venv_py, versions = ensure_venv()
    if venv_py is None:
        missing["KISS-ICP, small_gicp"] = versions
        versions = {}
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
    refresh_build(ws, ["ll3d_align_bag"])
    src = source_state()
    log(f"measuring commit {src['commit']}" +
        (f" with uncommitted changes in {', '.join(src['modified'])}" if src["modified"] else ""))

    entries = systems(args, bin_dir, venv_py, pcl_bin)
    if args.only:
        keep = set(args.only.split(","))
        entries = [e for e in entries if e[0] in keep]
    results = []
    for ds in ("drive", "kitti"):
        d = datasets[ds]
        rdir = os.path.join(OUT, "runs", ds)
        os.makedirs(rdir, exist_ok=True)
        for e in entries:
            if ds not in e[3]:
                continue
            log(f"{ds}: {e[1]}, {e[2]} thread(s) ...")
            r = run_system(e, d, rdir)
            if "error" in r:
                log(f"  FAILED: {r['error']}")
            else:
                msg = (f"  {r['sweeps']} sweeps, median {r['median_ms']:.1f} ms, p95 {r['p95_ms']:.1f} ms, "
                       f"peak RSS {r['peak_rss_mib']:.0f} MiB, others' load {r['others_cores']:.2f} cores")
                if ds == "drive":
                    r["acc"] = accuracy(r["tum"], truth, os.path.join(rdir, e[0] + ".acc.json"),
                                        os.path.join(rdir, e[0] + ".acc.log"))
                    if r["acc"]:
                        msg += f", rel. trans {r['acc']['trans_err_pct']:.3f} %"
                log(msg)
            results.append(r)
    add_ratios(results, truth, os.path.join(OUT, "runs", "drive"))
    kitti_agreement(results)

    mach["loadavg_end"] = os.getloadavg()
    others = [r["others_cores"] for r in results if "others_cores" in r]
    mach["others_cores_mean"] = float(np.mean(others)) if others else float("nan")
    run = {"machine": mach, "command": cmdline, "source": src, "versions": versions,
           "missing": missing, "sweeps": args.sweeps, "elapsed_s": time.monotonic() - t_start,
           "date": time.strftime("%Y-%m-%d %H:%M"), "results": results}
    with open(os.path.join(OUT, "peers.json"), "w") as fh:
        json.dump(run, fh, indent=1, default=str)
    report(run)
    return 0 if not any("error" in r for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
