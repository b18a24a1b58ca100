#!/usr/bin/python3
"""Tests of scripts/ll3d_accuracy_report and scripts/ll3d_trajectory.py (no pytest).

Run: /usr/bin/python3 test/python/test_accuracy_report.py
Exits non-zero on failure; the last line is 'N passed, N failed'.
"""

import json
import math
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import traceback

import numpy as np

HERE = os.path.dirname(os.path.realpath(__file__))
SCRIPTS = os.path.normpath(os.path.join(HERE, "..", "..", "scripts"))
TOOL = os.path.join(SCRIPTS, "ll3d_accuracy_report")
PYTHON = "/usr/bin/python3"
sys.path.insert(0, SCRIPTS)
import ll3d_trajectory as tr  # noqa: E402

TMP = tempfile.mkdtemp(prefix="ll3d_accuracy_test_")
TESTS = []


def test(fn):
    TESTS.append(fn)
    return fn


# ---------------------------------------------------------------- helpers


def Rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def Ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def Rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def to_grid(world_poses, ref=None):
    """EST-like grid_from_cloud = G world_from_cloud with an arbitrary rigid G (unknown grid
    origin / yaw, plus a tilt) = X ref^-1, so that the grid starts near the first pose as the
    aligner's does; computed as X (ref^-1 T) to avoid rounding of 1e6 m UTM coordinates."""
    X = tr.make_pose(Rz(1.234) @ Ry(-0.3) @ Rx(0.7), [-51.25, 32.5, -7.75])
    ref = world_poses[0] if ref is None else ref
    return np.einsum("ij,njk->nik", X, tr.between(ref, world_poses))


def curvy_drive(n=1500, dt=0.1, speed=8.0, level=False):
    """GT world_from_cloud: a winding, hilly drive (~1200 m); level=True: yaw only."""
    t = np.arange(n) * dt
    yaw = 0.4 + 0.9 * np.sin(t / 25.0) + 0.002 * t
    pitch = np.zeros(n) if level else 0.04 * np.sin(t / 9.0)
    roll = np.zeros(n) if level else 0.02 * np.cos(t / 7.0)
    poses = np.zeros((n, 4, 4))
    p = np.array([431000.0, 5412000.0, 250.0])
    for i in range(n):
        R = Rz(yaw[i]) @ Ry(pitch[i]) @ Rx(roll[i])
        poses[i] = tr.make_pose(R, p)
        p = p + R @ np.array([speed * dt, 0.0, 0.0])
    return 1.6e9 + t, poses


def write_tum(name, stamps, poses):
    path = os.path.join(TMP, name)
    with open(path, "w") as f:
        f.write(tr.format_tum(stamps, poses))
    return path


def run_tool(*args):
    r = subprocess.run([PYTHON, TOOL] + list(args), capture_output=True, text=True, timeout=300)
    return r.returncode, r.stdout, r.stderr


def run_json(est_path, gt_path, *extra):
    out = os.path.join(TMP, os.path.basename(est_path) + ".json")
    rc, so, se = run_tool("--est", est_path, "--gt", gt_path, "--json", out, *extra)
    assert rc == 0, "exit %d\nstdout:\n%s\nstderr:\n%s" % (rc, so, se)
    with open(out) as f:
        return json.load(f), so


def check_close(name, value, expected, tol):
    assert value is not None, "%s is None" % name
    assert abs(value - expected) <= tol, "%s = %.12g, expected %.12g +- %g" % (name, value, expected, tol)


def error_values(rep):
    rel, ate, fp = rep["relative"], rep["ate"], rep["first_pose_aligned"]
    vals = {"relative trans %": rel["trans_err_pct"], "relative rot deg/100m": rel["rot_err_deg_per_100m"],
            "ATE rmse": ate["rmse_m"], "ATE max": ate["max_m"]}
    for r in rel["per_length"]:
        vals["trans %% @%g" % r["length_m"]] = r["trans_err_pct"]
        vals["rot @%g" % r["length_m"]] = r["rot_err_deg_per_100m"]
    for k in ("final_z_err_m", "max_abs_z_err_m", "final_trans_err_m", "max_trans_err_m",
              "max_pitch_err_deg", "max_roll_err_deg", "max_attitude_err_deg"):
        vals[k] = fp[k]
    return vals


# ---------------------------------------------------------------- end-to-end tests


@test
def identical_trajectories_have_zero_error():
    s, gt = curvy_drive()
    g = write_tum("ident_gt.tum", s, gt)
    e = write_tum("ident_est.tum", s, gt)
    rep, out = run_json(e, g)
    assert rep["poses"] == {"est": 1500, "gt": 1500, "matched": 1500}, rep["poses"]
    assert rep["distance_m"] > 1000 and not rep["relative"]["fractional_lengths"]
    assert rep["relative"]["lengths_m"][0] == 100.0 and rep["relative"]["segments"] > 0
    for k, v in error_values(rep).items():
        check_close(k, v, 0.0, 1e-9)
    assert "relative translation error" in out and "ATE RMSE" in out


@test
def rigid_grid_transform_gives_zero_error():
    s, gt = curvy_drive()
    est = to_grid(gt)
    # EST stamps jittered within --max-dt, and a few extra EST poses without truth.
    jitter = 0.008 * np.sin(np.arange(len(s)) * 1.7)
    es = np.concatenate([s[:1] - 5.0, s + jitter])
    ep = np.concatenate([est[:1], est])
    g = write_tum("rigid_gt.tum", s, gt)
    e = write_tum("rigid_est.tum", es, ep)
    rep, _ = run_json(e, g, "--step", "1")
    assert rep["poses"]["matched"] == 1500 and rep["poses"]["est"] == 1501, rep["poses"]
    assert rep["relative"]["step"] == 1
    for k, v in error_values(rep).items():
        check_close(k, v, 0.0, 1e-9)


@test
def scale_error_gives_one_percent():
    n, ds = 2001, 0.5  # straight 1000 m
    s = 1.7e9 + np.arange(n) * 0.05
    R = Rz(0.5) @ Ry(0.02)
    p0 = np.array([100.0, -200.0, 30.0])
    d = R @ np.array([1.0, 0.0, 0.0])
    gt = np.array([tr.make_pose(R, p0 + i * ds * d) for i in range(n)])
    est_w = np.array([tr.make_pose(R, p0 + 1.01 * (T[:3, 3] - p0)) for T in gt])
    est = to_grid(est_w, gt[0])
    rep, out = run_json(write_tum("scale_est.tum", s, est), write_tum("scale_gt.tum", s, gt))
    rel = rep["relative"]
    check_close("distance", rep["distance_m"], 1000.0, 1e-6)
    assert rel["lengths_m"] == [100.0 * k for k in range(1, 9)], rel["lengths_m"]
    check_close("relative trans %", rel["trans_err_pct"], 1.0, 0.01)
    check_close("relative rot", rel["rot_err_deg_per_100m"], 0.0, 1e-9)
    for r in rel["per_length"]:
        assert r["segments"] > 0, r
        check_close("trans %% @%g" % r["length_m"], r["trans_err_pct"], 1.0, 0.01)
    # first-pose aligned: the end is 1 % of 1000 m off, along the (slightly climbing) line
    check_close("final trans err", rep["first_pose_aligned"]["final_trans_err_m"], 10.0, 1e-6)
    check_close("final z err", rep["first_pose_aligned"]["final_z_err_m"], 10.0 * d[2], 1e-6)
    check_close("max pitch err", rep["first_pose_aligned"]["max_pitch_err_deg"], 0.0, 1e-9)


@test
def pitch_drift_is_reported_exactly():
    s, gt = curvy_drive(n=800, level=True)
    theta_max = math.radians(2.5)
    theta = theta_max * np.arange(len(s)) / (len(s) - 1)
    est_w = np.array([T @ tr.make_pose(Ry(a), [0, 0, 0]) for T, a in zip(gt, theta)])
    est = to_grid(est_w, gt[0])
    rep, _ = run_json(write_tum("pitch_est.tum", s, est), write_tum("pitch_gt.tum", s, gt))
    fp = rep["first_pose_aligned"]
    check_close("max pitch err", fp["max_pitch_err_deg"], 2.5, 1e-6)
    check_close("max roll err", fp["max_roll_err_deg"], 0.0, 1e-6)
    check_close("max attitude err", fp["max_attitude_err_deg"], 2.5, 1e-6)
    check_close("max trans err", fp["max_trans_err_m"], 0.0, 1e-6)  # tilt only, positions exact
    assert rep["relative"]["rot_err_deg_per_100m"] > 0


@test
def roll_drift_and_signed_pitch_directly():
    s, gt = curvy_drive(n=300, level=True)
    k = np.arange(len(s)) / (len(s) - 1)
    est = np.array([T @ tr.make_pose(Ry(-0.03 * a) @ Rx(0.05 * a), [0, 0, 0]) for T, a in zip(gt, k)])
    _, arr = tr.first_pose_errors(gt, to_grid(est, gt[0]))
    check_close("final pitch err", arr["pitch_err_deg"][-1], math.degrees(-0.03), 1e-9)
    check_close("final roll err", arr["roll_err_deg"][-1], math.degrees(0.05), 1e-9)


@test
def levelled_frame_tilt_is_the_frame_own():
    # EST in a level grid (z up, any yaw and origin): no tilt error either way. EST in a grid
    # tilted by eps about the world's x (a first gravity sample off by eps): the first-pose
    # aligned errors are still 0 (a rigid grid transform), the levelled ones are the grid's tilt
    # as each pose sees it.
    s, gt = curvy_drive(n=600)
    level = tr.make_pose(Rz(1.234), [-51.25, 32.5, -7.75])
    rep, out = run_json(write_tum("level_est.tum", s, np.einsum("ij,njk->nik", level, gt)),
                        write_tum("level_gt.tum", s, gt))
    for k, v in rep["levelled"].items():
        check_close("level " + k, v, 0.0, 1e-9)
    assert "EST's frame taken as level" in out
    eps = math.radians(0.05)
    tilted = tr.make_pose(Rx(eps), [0, 0, 0]) @ level
    est = np.einsum("ij,njk->nik", tilted, gt)
    rep, _ = run_json(write_tum("tilted_est.tum", s, est), write_tum("tilted_gt.tum", s, gt))
    for k in ("max_pitch_err_deg", "max_roll_err_deg"):
        check_close("first-pose aligned " + k, rep["first_pose_aligned"][k], 0.0, 1e-9)
    lv = rep["levelled"]
    pe, re = tr.pitch_roll(est[0, :3, :3])
    pg, rg = tr.pitch_roll(gt[0, :3, :3])
    check_close("first pitch", lv["first_pitch_err_deg"], math.degrees(pe - pg), 1e-12)
    check_close("first roll", lv["first_roll_err_deg"], math.degrees(re - rg), 1e-12)
    tilt = max(lv["max_pitch_err_deg"], lv["max_roll_err_deg"])
    assert 0.9 * 0.05 < tilt < 0.05 + 1e-6, lv  # the heading swings: each axis sees most of it


@test
def malformed_line_is_named():
    s, gt = curvy_drive(n=50)
    g = write_tum("bad_gt.tum", s, gt)
    good = tr.format_tum(s, gt).splitlines()  # line 1 is a comment
    cases = {
        "fields": (good[:3] + ["1.0 2.0 3.0 4.0 0 0 0"] + good[3:], 4, "expected 8 fields"),
        "number": (good[:7] + [good[7].replace(" ", " x", 1)] + good[8:], 8, "non-numeric"),
        "quat": (good[:5] + [" ".join(good[5].split()[:4] + ["0", "0", "0", "0"])] + good[6:], 6, "quaternion"),
        "nan": (good[:2] + ["", "# ok", " ".join(good[2].split()[:1] + ["nan"] + good[2].split()[2:])]
                + good[3:], 5, "non-finite"),
    }
    for name, (lines, lineno, what) in cases.items():
        path = os.path.join(TMP, "bad_%s.tum" % name)
        with open(path, "w") as f:
            f.write("\n".join(lines) + "\n")
        rc, so, se = run_tool("--est", path, "--gt", g)
        assert rc != 0, "%s: exit 0" % name
        assert ("%s:%d:" % (path, lineno)) in se and what in se, "%s: stderr %r" % (name, se)
        assert "Traceback" not in se, se


@test
def missing_file_and_too_few_matches_fail_clearly():
    s, gt = curvy_drive(n=50)
    g = write_tum("few_gt.tum", s, gt)
    rc, _, se = run_tool("--est", os.path.join(TMP, "does_not_exist.tum"), "--gt", g)
    assert rc != 0 and "does_not_exist.tum" in se and "Traceback" not in se, se
    e = write_tum("few_est.tum", s + 0.05, gt)  # no stamp within 0.02 s
    rc, _, se = run_tool("--est", e, "--gt", g)
    assert rc != 0 and "matched" in se and "at least 2" in se and "Traceback" not in se, se
    e1 = write_tum("one_est.tum", np.concatenate([s[:1], s[1:] + 0.05]), gt)
    rc, _, se = run_tool("--est", e1, "--gt", g)
    assert rc != 0 and "only 1 pose" in se, se
    rc, _, se = run_tool("--est", e, "--gt", g, "--max-dt", "0.051")
    assert rc == 0, se


@test
def png_is_written():
    s, gt = curvy_drive()
    rng = np.random.default_rng(3)
    # a drifting odometry: GT increments with a small yaw / pitch bias, 0.3 % scale error, noise
    step_err = tr.make_pose(Rz(2e-5) @ Ry(-4e-6), [0, 0, 0])
    est_w = [gt[0]]
    for i in range(1, len(s)):
        inc = tr.between(gt[i - 1], gt[i])
        inc[:3, 3] = 1.003 * inc[:3, 3] + rng.normal(0, 0.002, 3)
        est_w.append(est_w[-1] @ inc @ step_err)
    est_w = np.array(est_w)
    est = to_grid(est_w, gt[0])
    png = os.path.join(TMP, "report.png")
    rep, out = run_json(write_tum("png_est.tum", s, est), write_tum("png_gt.tum", s, gt),
                        "--png", png, "--title", "synthetic drive (test)")
    with open(png, "rb") as f:
        head = f.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR", head
    w, h = struct.unpack(">II", head[16:24])
    assert w >= 800 and h >= 500, (w, h)
    assert os.path.getsize(png) > 30000, os.path.getsize(png)
    assert rep["relative"]["trans_err_pct"] > 0 and rep["ate"]["rmse_m"] > 0
    print("    png: %dx%d, %d bytes" % (w, h, os.path.getsize(png)))


# ---------------------------------------------------------------- unit tests of the math


@test
def short_drive_uses_fractional_lengths():
    s, gt = curvy_drive(n=100)  # ~80 m
    rep, out = tr.evaluate(s, gt, s, gt)[0], None
    rel = rep["relative"]
    assert rel["fractional_lengths"] and len(rel["lengths_m"]) == 5
    check_close("10 %", rel["lengths_m"][0], 0.1 * rep["distance_m"], 1e-9)
    assert all(r["segments"] > 0 for r in rel["per_length"])
    assert tr.segment_lengths(250.0) == ([100.0, 200.0], False)
    assert tr.segment_lengths(800.0)[0][-1] == 700.0


@test
def kitti_segment_end_and_definition():
    # straight 10 m steps, a 1 m lateral offset appearing at the end of one segment only
    n = 31
    gt = np.array([tr.make_pose(np.eye(3), [10.0 * i, 0, 0]) for i in range(n)])
    est = gt.copy()
    est[10:, 1, 3] += 1.0  # from frame 10 on, EST is 1 m to the left
    rel = tr.relative_errors(gt, est, lengths=[100.0], step=10)
    # first frames 0, 10, 20 (30 has no end); last = first + 10 (path length reaches exactly 100 m):
    # only segment 0->10 sees the 1 m offset -> 1 %, the others 0 %
    assert rel["per_length"][0]["segments"] == 3, rel
    check_close("trans %", rel["trans_err_pct"], (1.0 + 0.0 + 0.0) / 3, 1e-12)
    rel1 = tr.relative_errors(gt, est, lengths=[100.0, 200.0], step=1)
    assert [r["segments"] for r in rel1["per_length"]] == [21, 11], rel1
    check_close("trans % @100 step 1", rel1["per_length"][0]["trans_err_pct"], 10 * 1.0 / 21, 1e-12)
    check_close("rot", rel["rot_err_deg_per_100m"], 0.0, 1e-12)


@test
def rotation_angle_is_accurate():
    for a in (0.0, 1e-10, 1e-6, 0.3, 3.0, math.pi - 1e-7):
        R = Rz(0.3) @ Rx(a) @ Rz(0.3).T
        check_close("angle %g" % a, float(tr.rotation_angle(R)), a, 1e-12)


@test
def pitch_roll_match_zyx_euler():
    for y, p, r in ((0.3, 0.2, -0.1), (-2.9, -0.7, 1.2), (1.0, 0.0, 0.0), (0.0, 1.3, -2.8)):
        pp, rr = tr.pitch_roll(Rz(y) @ Ry(p) @ Rx(r))
        check_close("pitch", float(pp), p, 1e-12)
        check_close("roll", float(rr), r, 1e-12)


@test
def quaternion_round_trip_and_umeyama():
    rng = np.random.default_rng(1)
    for _ in range(50):
        R = Rz(rng.uniform(-3, 3)) @ Ry(rng.uniform(-1.5, 1.5)) @ Rx(rng.uniform(-3, 3))
        assert np.allclose(tr.quat_to_rot(*tr.rot_to_quat(R)), R, atol=1e-14)
    pts = rng.normal(0, 50, (40, 3))
    R = Rz(0.7) @ Rx(-0.4)
    t = np.array([5.0, -3.0, 1.0])
    Rf, tf = tr.umeyama_rigid(pts, pts @ R.T + t)
    assert np.allclose(Rf, R, atol=1e-12) and np.allclose(tf, t, atol=1e-10)


@test
def association_nearest_one_to_one():
    gt = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    est = np.array([-0.5, 0.004, 0.011, 0.19, 0.31, 0.35, 9.0])
    ei, gi = tr.associate(est, gt, 0.02)
    assert ei.tolist() == [1, 3, 4] and gi.tolist() == [0, 2, 3], (ei, gi)


@test
def parse_comments_blank_and_unsorted():
    text = "# header\n\n2.0 1 2 3 0 0 0 1  # trailing\n1.0 0 0 0 0 0 0.7071067811865476 0.7071067811865476\n"
    s, p = tr.parse_tum_text(text, "x.tum")
    assert s.tolist() == [1.0, 2.0] and np.allclose(p[1][:3, 3], [1, 2, 3])
    assert np.allclose(p[0][:3, :3], Rz(math.pi / 2), atol=1e-12)
    try:
        tr.parse_tum_text("1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", "d.tum")
    except tr.TrajectoryError as e:
        assert "d.tum:2" in str(e), e
    else:
        raise AssertionError("duplicate stamp accepted")


@test
def constant_z_drift_first_pose():
    s, gt = curvy_drive(n=600)
    dist = tr.path_distances(gt)
    est_w = gt.copy()
    est_w[:, 2, 3] += 0.002 * dist  # 2 mm per m climb error
    est = to_grid(est_w, gt[0])
    fp, _ = tr.first_pose_errors(gt, est)
    check_close("final z", fp["final_z_err_m"], 0.002 * dist[-1], 1e-8)
    check_close("max |z|", fp["max_abs_z_err_m"], 0.002 * dist[-1], 1e-8)


def nees_fixture(n=40):
    """GT, an EST whose step k has the error e_k = A u_k (grid frame, (dtheta, dp)) from the true
    step, and a trace whose step_cov is C = A A^T: NEES_k = |u_k|^2 exactly."""
    s, gt = curvy_drive(n=n)
    rng = np.random.default_rng(7)
    A = np.tril(rng.normal(size=(6, 6))) * 1e-3 + np.diag([2e-3, 1e-3, 3e-3, 5e-3, 4e-3, 6e-3])
    C = A @ A.T
    est = np.zeros_like(gt)
    est[0] = to_grid(gt[:1], gt[0])[0]
    expected = []
    for k in range(1, n):
        ref = est[k - 1] @ tr.between(gt[k - 1], gt[k])
        u = rng.normal(size=6)
        e = A @ u
        expected.append(float(u @ u))
        est[k] = tr.make_pose(tr.rot_exp(e[:3]).T @ ref[:3, :3], ref[:3, 3] - e[3:])
    iu = np.triu_indices(6)
    trace = os.path.join(TMP, "trace.csv")
    with open(trace, "w") as f:
        f.write("stamp,status,step_cov,message\n")
        for k in range(n):
            c = np.zeros((6, 6)) if k == 0 else C
            f.write("%.9f,%d,%s,%s\n" % (s[k], 0 if k == 0 else 1, " ".join("%.17g" % v for v in c[iu]),
                                         "started" if k == 0 else ""))
    return s, gt, est, C, expected, trace


@test
def step_nees_is_exact():
    s, gt, est, C, expected, trace = nees_fixture()
    covs = tr.read_step_covariances(trace)
    assert len(covs) == len(s) - 1, len(covs)  # the zero row (the start) is not a covariance
    assert np.allclose(covs[min(covs)], C, rtol=1e-12, atol=0), "C read back"
    r = tr.step_nees(s, est, s, gt, covs)
    assert r["pose"]["steps"] == len(expected), r
    check_close("mean NEES", r["pose"]["mean"], float(np.mean(expected)), 1e-6)
    check_close("median NEES", r["pose"]["median"], float(np.median(expected)), 1e-6)
    check_close("share above 12.59", r["pose"]["above_95"], float(np.mean(np.array(expected) > 12.591587243743977)), 1e-12)
    assert r["rotation"]["dof"] == 3 and r["rotation"]["steps"] == len(expected)
    # The same errors with a 4x wider covariance: NEES / 4.
    r4 = tr.step_nees(s, est, s, gt, {k: 4.0 * v for k, v in covs.items()})
    check_close("mean NEES, 4 C", r4["pose"]["mean"], float(np.mean(expected)) / 4.0, 1e-6)


@test
def trace_option_reports_the_nees():
    s, gt, est, C, expected, trace = nees_fixture()
    est_p = write_tum("nees_est.tum", s, est)
    gt_p = write_tum("nees_gt.tum", s, gt)
    rep, so = run_json(est_p, gt_p, "--trace", trace)
    check_close("json mean NEES", rep["covariance"]["pose"]["mean"], float(np.mean(expected)), 1e-5)
    assert "step covariance (NEES" in so, so
    bad = os.path.join(TMP, "bad_trace.csv")
    with open(bad, "w") as f:
        f.write("stamp,status,message\n1,1,\n")
    rc, so, se = run_tool("--est", est_p, "--gt", gt_p, "--trace", bad)
    assert rc == 1 and "step_cov" in se, (rc, se)
    with open(bad, "w") as f:
        f.write("stamp,step_cov\n1,1 2 3\n")
    rc, so, se = run_tool("--est", est_p, "--gt", gt_p, "--trace", bad)
    assert rc == 1 and "bad_trace.csv:2" in se and "21" in se, (rc, se)


@test
def twist_nees_is_exact():
    """A GT of constant body twist (a helix: omega, v fixed), an estimated twist off by A u_k with
    covariance A A^T: NEES_k = |u_k|^2 (central differences are exact for the rotation, and for v
    within (omega dt)^2 / 6 relative)."""
    n, dt = 30, 0.1
    w0, v0 = np.array([0.01, -0.02, 0.3]), np.array([10.0, 0.0, 0.1])
    s = np.arange(n) * dt
    gt = [np.eye(4)]
    # A constant body twist over dt: the SE(3) exponential, translation J_l(w dt) v dt.
    phi = w0 * dt
    a = np.linalg.norm(phi)
    K = np.array([[0, -phi[2], phi[1]], [phi[2], 0, -phi[0]], [-phi[1], phi[0], 0]])
    J = np.eye(3) + (1 - np.cos(a)) / a ** 2 * K + (a - np.sin(a)) / a ** 3 * K @ K
    step = tr.make_pose(tr.rot_exp(phi), J @ v0 * dt)
    for _ in range(n - 1):
        gt.append(gt[-1] @ step)
    truth = tr.true_twists(s, gt)
    assert len(truth) == n - 2
    w_true = truth[5]
    assert np.allclose(w_true[:3], w0, atol=1e-12), w_true
    # v by the central difference of a constant-twist arc: the chord of 2 steps, v0 within
    # (|w| dt)^2 / 6 relative
    assert np.allclose(w_true[3:], v0, rtol=0, atol=np.linalg.norm(v0) * (a * a / 6 + 1e-9)), w_true
    rng = np.random.default_rng(3)
    A = np.tril(rng.normal(size=(6, 6))) * 1e-3 + np.diag([1e-3, 1e-3, 2e-3, 5e-2, 2e-2, 1e-2])
    C = A @ A.T
    iu = np.triu_indices(6)
    trace = os.path.join(TMP, "twist_trace.csv")
    expected = []
    with open(trace, "w") as f:
        f.write("stamp,status,twist,twist_cov,message\n")
        for k in range(1, n - 1):
            u = rng.normal(size=6)
            expected.append(float(u @ u))
            w = truth[k] - A @ u
            f.write("%.9f,1,%s,%s,\n" % (s[k], " ".join("%.17g" % x for x in w),
                                        " ".join("%.17g" % x for x in C[iu])))
    tw = tr.read_twists(trace)
    assert len(tw) == n - 2, len(tw)
    r = tr.twist_nees(s, gt, tw)
    assert r["twist"]["steps"] == n - 2, r
    check_close("mean twist NEES", r["twist"]["mean"], float(np.mean(expected)), 1e-6)
    assert r["angular"]["dof"] == 3 and r["linear"]["steps"] == n - 2
    # An older trace without the columns: no twist check, no error.
    old = os.path.join(TMP, "old_trace.csv")
    with open(old, "w") as f:
        f.write("stamp,status,step_cov,message\n1,1,%s,\n" % " ".join(["0"] * 21))
    assert tr.read_twists(old) == {}


@test
def step_errors_are_exact():
    s, gt = curvy_drive(n=50)
    est = to_grid(gt, gt[0])
    # One step wrong by a known motion: step 19 -> 20 is the true step followed by D (0.03 m along
    # x, 0.2 deg of yaw), every later step true.
    D = tr.make_pose(Rz(math.radians(0.2)), [0.03, 0.0, 0.0])
    est[20:] = np.einsum("ij,njk->nik", est[19] @ tr.between(est[19], est[20]) @ D,
                         tr.between(est[20], est[20:]))
    r, _ = tr.step_errors(s, gt, est)
    assert r["steps"] == 49, r
    check_close("max step translation", r["trans_max_m"], 0.03, 1e-9)
    check_close("max step rotation", r["rot_max_deg"], 0.2, 1e-9)
    check_close("median step translation", r["trans_median_m"], 0.0, 1e-9)
    assert r["worst"][0]["stamp"] == s[20], r["worst"][0]
    rep, so = run_json(write_tum("step_est.tum", s, est), write_tum("step_gt.tum", s, gt))
    check_close("json max step", rep["steps"]["trans_max_m"], 0.03, 1e-6)
    assert "step errors (49 steps)" in so, so


def main():
    passed = failed = 0
    for fn in TESTS:
        try:
            fn()
        except Exception:
            failed += 1
            print("FAIL %s" % fn.__name__)
            traceback.print_exc(file=sys.stdout)
        else:
            passed += 1
            print("ok   %s" % fn.__name__)
    if failed:
        print("inputs and outputs kept in %s" % TMP)
    else:
        shutil.rmtree(TMP, ignore_errors=True)
    print("%d passed, %d failed" % (passed, failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
