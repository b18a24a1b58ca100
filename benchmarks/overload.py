#!/usr/bin/python3
"""Overload benchmark (issue 6): the cached sample drive through the nodelet at several
`rosbag play -r` rates.

Per rate: a roscore of its own on a free port, the nodelet (aligner.launch with its own manager,
publish_child_frame local_utm, odom_frame local_utm, use_sim_time as in ./run demo),
benchmarks/overload_monitor (built here with g++), `rosbag play --clock -r RATE`, VmRSS of the
nodelet manager sampled every 0.5 s from /proc/PID/status. Reported:
  - sweeps in the bag / received by the nodelet ("metaspins received": what got through roscpp's
    subscriber queue of queue_size) / processed / dropped in the mailbox (aligner busy) / tf out;
  - latency stamp -> tf, wall clock: the monitor's arrival time of grid -> local_utm at stamp S
    minus the arrival time of the first /clock >= S (rosbag play --hz 1000 runs the clock up to
    a message's time, then publishes the message: the metaspin's publication, +- 1 ms);
  - the nodelet's own "latency p50/p99 [s]" (ROS time = sim time: rate x wall);
  - peak and final RSS of the manager, RSS after the first 10 % of the play;
  - the nodelet's counters: sweeps aligned / rejected, resets (all; time jump), time gaps bridged.
Usage: benchmarks/overload.py --ws WS [--bag B] [--rates 1 5 20] [--md OUT.md]
"""
import argparse
import bisect
import json
import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def free_port():
    for _ in range(100):
        p = random.randint(20000, 40000)
        with socket.socket() as s:
            try:
                s.bind(("localhost", p))
                return p
            except OSError:
                continue
    raise RuntimeError("no free port")


def children(pid):
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid:
            out.append(int(d))
    return out


def descendants(pid):
    todo, out = [pid], []
    while todo:
        p = todo.pop()
        for c in children(p):
            out.append(c)
            todo.append(c)
    return out


def cmdline(pid):
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def rss_kib(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def quantile(v, q):
    v = sorted(v)
    if not v:
        return float("nan")
    k = min(len(v) - 1, max(0, int(-(-q * len(v) // 1)) - 1))
    return v[k]


def build_monitor(ws):
    src = os.path.join(HERE, "overload_monitor.cpp")
    exe = os.path.join(ws, "overload_monitor")
    if os.path.exists(exe) and os.path.getmtime(exe) > os.path.getmtime(src):
        return exe
    pc = subprocess.check_output(
        ["pkg-config", "--cflags", "--libs", "roscpp", "sensor_msgs", "tf2_msgs",
         "diagnostic_msgs", "rosgraph_msgs"], text=True).split()
    subprocess.check_call(["g++", "-std=c++17", "-O2", "-Wall", "-Wextra", src, "-o", exe] + pc)
    return exe


LAUNCH = """<?xml version="1.0"?>
<launch>
  <param name="use_sim_time" value="true"/>
  <include file="$(find ll3d_aligner)/launch/aligner.launch">
    <arg name="input" value="/metaspin"/>
    <arg name="publish_child_frame" value="local_utm"/>
    <arg name="output" value="log"/>
  </include>
  <param name="ll3d_aligner/odom_frame" value="local_utm"/>
</launch>
"""


def run_rate(rate, bag, ws, env, monitor, workdir, n_bag):
    port = free_port()
    env = dict(env, ROS_MASTER_URI=f"http://localhost:{port}")
    log = open(os.path.join(workdir, f"rate{rate:g}.log"), "w")
    launch = os.path.join(workdir, "overload.launch")
    with open(launch, "w") as f:
        f.write(LAUNCH)
    procs = []

    def start(cmd):
        p = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT,
                             start_new_session=True)
        procs.append(p)
        return p

    result = {"rate": rate, "port": port}
    try:
        core = start(["roscore", "-p", str(port)])
        time.sleep(3.0)
        rl = start(["roslaunch", "-p", str(port), launch])
        # The nodelet manager: a descendant of roslaunch named ll3d_aligner_manager.
        mgr = None
        end = time.time() + 60
        while mgr is None and time.time() < end:
            time.sleep(0.5)
            for c in descendants(rl.pid):
                cl = cmdline(c)
                if "__name:=ll3d_aligner_manager" in cl and " manager" in cl:
                    mgr = c
        if mgr is None:
            raise RuntimeError("nodelet manager not found")
        out = os.path.join(workdir, f"monitor_rate{rate:g}.txt")
        # --idle must exceed rosbag play's --delay 2: it may publish one /clock before the delay.
        start([monitor, out, "--idle", "5.0"])
        # Until the nodelet subscribes (the manager node owns the nodelet's subscription); the
        # monitor's /clock and /tf connections have had the same time.
        end = time.time() + 60
        while time.time() < end:
            r = subprocess.run(["rostopic", "info", "/metaspin"], env=env, capture_output=True,
                               text=True)
            d = subprocess.run(["rostopic", "info", "/diagnostics"], env=env,
                               capture_output=True, text=True)
            if "ll3d_aligner_manager" in r.stdout and "overload_monitor" in d.stdout:
                break
            time.sleep(1.0)
        time.sleep(2.0)
        samples = []  # (wall, KiB)
        stop = threading.Event()

        def sampler():
            while not stop.is_set():
                v = rss_kib(mgr)
                if v is not None:
                    samples.append((time.time(), v))
                stop.wait(0.5)

        th = threading.Thread(target=sampler, daemon=True)
        th.start()
        rss_before = rss_kib(mgr)
        load_before = os.getloadavg()
        t0 = time.time()
        play = subprocess.run(["rosbag", "play", "--clock", "--hz", "1000", "--quiet", "--wait-for-subscribers",
                               "--delay", "2", "-r",
                               str(rate), bag], env=env, stdout=log, stderr=subprocess.STDOUT)
        t1 = time.time()
        # The monitor exits by itself after the bag (clock idle 5 s, then 3 s of its own clock).
        mon = procs[-1]
        try:
            mon.wait(timeout=30)
        except subprocess.TimeoutExpired:
            pass
        time.sleep(0.5)
        stop.set()
        th.join()
        load_after = os.getloadavg()
        # The nodelet's warnings (resets, skipped sweeps) from this master's rosout.log.
        run_id = subprocess.run(["rosparam", "get", "/run_id"], env=env, capture_output=True,
                                text=True).stdout.strip()
        warnings = []
        try:
            with open(os.path.expanduser(f"~/.ros/log/{run_id}/rosout.log")) as f:
                for line in f:
                    if "grid reset" in line or "skipped" in line or "not inserted" in line:
                        warnings.append(line.split("] ", 1)[-1].strip()[:200])
        except OSError:
            pass
        clock, tfs, diag = [], {}, {}
        with open(out) as f:
            for line in f:
                kind, rest = line.rstrip("\n").split(" ", 1)
                if kind == "diag":
                    k, v = rest.split("\t", 1)
                    diag[k] = v
                elif kind == "clock":
                    s, w = rest.split()
                    clock.append((float(s), float(w)))
                else:
                    s, w = rest.split()
                    tfs[float(s)] = float(w)
        # Publication wall time of the metaspin stamped S: arrival of the first /clock >= S
        # (rosbag play runs the clock up to a message's time, then publishes it; --hz 1000).
        sims = [c[0] for c in clock]
        lat = []
        for s, w in tfs.items():
            i = bisect.bisect_left(sims, s - 1e-6)
            if i < len(clock):
                lat.append(w - clock[i][1])
        play_wall = t1 - t0 - 2.0
        t_play = [w for w, _ in samples if t0 + 2.0 <= w <= t1]
        rss_play = [v for w, v in samples if t0 + 2.0 <= w <= t1 + 5.0]
        early = [v for w, v in samples if t0 + 2.0 <= w <= t0 + 2.0 + 0.1 * play_wall]
        result.update({
            "bag_sweeps": n_bag,
            "play_rc": play.returncode,
            "play_wall_s": play_wall,
            "clock_msgs": len(clock),
            "received": diag.get("metaspins received"),
            "processed": diag.get("sweeps processed"),
            "dropped_busy": diag.get("frames dropped (aligner busy)"),
            "aligned": diag.get("sweeps aligned"),
            "rejected": diag.get("sweeps rejected"),
            "resets": diag.get("resets"),
            "resets_time_jump": diag.get("resets (time jump)"),
            "time_gaps_bridged": diag.get("time gaps bridged"),
            "tf_out": len(tfs),
            "lat_wall_p50_ms": 1e3 * quantile(lat, 0.5),
            "lat_wall_p99_ms": 1e3 * quantile(lat, 0.99),
            "lat_wall_max_ms": 1e3 * max(lat) if lat else float("nan"),
            "lat_matched": len(lat),
            "diag_latency_p50_s": diag.get("latency p50 [s]"),
            "diag_latency_p99_s": diag.get("latency p99 [s]"),
            "rss_before_mib": (rss_before or 0) / 1024.0,
            "rss_early_max_mib": max(early) / 1024.0 if early else float("nan"),
            "rss_peak_mib": max(rss_play) / 1024.0 if rss_play else float("nan"),
            "rss_end_mib": rss_play[-1] / 1024.0 if rss_play else float("nan"),
            "rss_samples": len(t_play),
            "load_before": load_before,
            "load_after": load_after,
            "clock_interval_wall_ms": 1e3 * play_wall / max(1, len(clock)),
            "nodelet_warnings": warnings,
            "rss_series_mib": [(round(w - t0 - 2.0, 1), round(v / 1024.0, 1)) for w, v in samples],
        })
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
        for p in reversed(procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        log.close()
    return result


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ws", required=True)
    ap.add_argument("--bag", default=os.path.join(ROOT, ".cache", "drive_seed1_300.bag"))
    ap.add_argument("--rates", type=float, nargs="+", default=[1, 5, 20])
    ap.add_argument("--json", default="")
    a = ap.parse_args()
    env = dict(os.environ)
    env["PATH"] = "/usr/bin:/bin:" + env.get("PATH", "")
    # The workspace's environment (ROS_PACKAGE_PATH etc.).
    setup = f"source {a.ws}/install/setup.bash"
    if not os.path.exists(f"{a.ws}/install/ll3d_aligner/lib"):  # built but not installed yet
        setup = (f"source {a.ws}/build/ll3d_aligner/devel/setup.bash && "
                 f"export ROS_PACKAGE_PATH={ROOT}:$ROS_PACKAGE_PATH")
    dump = subprocess.check_output(["bash", "-c", f"{setup} && env -0"], env=env)
    for kv in dump.split(b"\0"):
        if b"=" in kv:
            k, v = kv.split(b"=", 1)
            env[k.decode()] = v.decode()
    monitor = build_monitor(a.ws)
    workdir = os.path.join(a.ws, "overload")
    os.makedirs(workdir, exist_ok=True)
    info = subprocess.run(["rosbag", "info", "--yaml", "--key=topics", a.bag], env=env,
                          capture_output=True, text=True).stdout
    n_bag = None
    lines = info.splitlines()
    for i, line in enumerate(lines):
        if "topic: /metaspin" in line:
            for l2 in lines[i:i + 4]:
                if "messages:" in l2:
                    n_bag = int(l2.split(":")[1])
    results = []
    for r in a.rates:
        print(f"[overload] rate {r:g} ...", flush=True)
        res = run_rate(r, a.bag, a.ws, env, monitor, workdir, n_bag)
        print(json.dumps(res), flush=True)
        results.append(res)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=1)
    print("| -r | play wall [s] | bag / received / processed / dropped (busy) / tf out | "
          "latency wall p50 / p99 / max [ms] | nodelet latency p50 / p99 [sim s] | "
          "RSS start / peak / end [MiB] | aligned / rejected / resets / time gaps bridged | "
          "load 1 min before / after |")
    print("|---|---|---|---|---|---|---|---|")
    for x in results:
        if x["clock_msgs"] < 10:
            # Seen at -r 20: rosbag play, far behind its schedule, published (almost) no /clock;
            # the nodelet's tf waits are in ROS time and stall, the latency has no reference.
            print(f"| {x['rate']:g} | INVALID: only {x['clock_msgs']} /clock messages reached "
                  f"the monitor (received {x['received']}, processed {x['processed']}) |")
            continue
        print(f"| {x['rate']:g} | {x['play_wall_s']:.1f} | {x['bag_sweeps']} / {x['received']} / "
              f"{x['processed']} / {x['dropped_busy']} / {x['tf_out']} | "
              f"{x['lat_wall_p50_ms']:.0f} / {x['lat_wall_p99_ms']:.0f} / "
              f"{x['lat_wall_max_ms']:.0f} | {x['diag_latency_p50_s']} / "
              f"{x['diag_latency_p99_s']} | {x['rss_before_mib']:.1f} / {x['rss_peak_mib']:.1f}"
              f" / {x['rss_end_mib']:.1f} | {x['aligned']} / {x['rejected']} / {x['resets']} / "
              f"{x['time_gaps_bridged']} | {x['load_before'][0]:.2f} / "
              f"{x['load_after'][0]:.2f} |")


if __name__ == "__main__":
    sys.exit(main())
