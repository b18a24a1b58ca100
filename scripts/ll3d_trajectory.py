"""Trajectory math for ll3d_accuracy_report (numpy only, no ROS).

Poses are 4x4 homogeneous matrices (numpy arrays of shape (N, 4, 4)).
EST poses are grid_from_cloud, GT poses are world_from_cloud; the two are
related by an unknown rigid transform world_from_grid.
"""

import math

import numpy as np

KITTI_LENGTHS = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
FRACTIONS = (0.1, 0.2, 0.3, 0.4, 0.5)


class TrajectoryError(ValueError):
    """Bad input (file, line, association); the message is meant for the user."""


# ---------------------------------------------------------------- parsing


def quat_to_rot(qx, qy, qz, qw):
    """Rotation matrix of a (not necessarily unit) quaternion, Hamilton convention."""
    q = np.array([qw, qx, qy, qz], dtype=float)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rot_to_quat(R):
    """(qx, qy, qz, qw) of a rotation matrix, qw >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, x, y, z = (R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w, x, y, z = (R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w, x, y, z = (R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    return x, y, z, w


def make_pose(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def parse_tum_text(text, name="<input>"):
    """Parse TUM text into (stamps (N,), poses (N,4,4)), sorted by stamp.

    Raises TrajectoryError naming the file and 1-based line for malformed lines.
    """
    stamps, poses, lines = [], [], []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = line.replace(",", " ").split()
        where = "%s:%d" % (name, lineno)
        if len(fields) != 8:
            raise TrajectoryError("%s: expected 8 fields 'stamp tx ty tz qx qy qz qw', got %d: %r"
                                  % (where, len(fields), raw.strip()))
        try:
            v = [float(f) for f in fields]
        except ValueError:
            raise TrajectoryError("%s: non-numeric field in %r" % (where, raw.strip())) from None
        if not all(math.isfinite(x) for x in v):
            raise TrajectoryError("%s: non-finite value in %r" % (where, raw.strip()))
        qn = math.sqrt(sum(x * x for x in v[4:8]))
        if not 0.5 < qn < 1.5:
            raise TrajectoryError("%s: quaternion (qx qy qz qw) has norm %.6g, expected 1" % (where, qn))
        stamps.append(v[0])
        poses.append(make_pose(quat_to_rot(*v[4:8]), v[1:4]))
        lines.append(lineno)
    if not stamps:
        raise TrajectoryError("%s: no poses found" % name)
    stamps = np.array(stamps)
    order = np.argsort(stamps, kind="stable")
    stamps = stamps[order]
    dup = np.nonzero(np.diff(stamps) == 0)[0]
    if dup.size:
        a, b = sorted((lines[order[dup[0]]], lines[order[dup[0] + 1]]))
        raise TrajectoryError("%s:%d: duplicate timestamp %.9f (also on line %d)"
                              % (name, b, stamps[dup[0]], a))
    return stamps, np.array(poses)[order]


def read_tum(path):
    try:
        with open(path, "r") as f:
            text = f.read()
    except OSError as e:
        raise TrajectoryError("cannot read %s: %s" % (path, e.strerror or e)) from None
    except UnicodeDecodeError:
        raise TrajectoryError("%s: not a text file" % path) from None
    return parse_tum_text(text, path)


def format_tum(stamps, poses):
    out = ["# stamp tx ty tz qx qy qz qw"]
    for s, T in zip(stamps, poses):
        q = rot_to_quat(T[:3, :3])
        out.append(" ".join("%.17g" % x for x in (s, T[0, 3], T[1, 3], T[2, 3]) + tuple(q)))
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- association


def associate(est_stamps, gt_stamps, max_dt):
    """Nearest-stamp association, one-to-one, |dt| <= max_dt.

    Returns (est_idx, gt_idx), increasing in time. Each EST stamp takes its nearest GT
    stamp; when several EST stamps take the same GT stamp only the closest is kept.
    """
    est_stamps = np.asarray(est_stamps, float)
    gt_stamps = np.asarray(gt_stamps, float)
    j = np.searchsorted(gt_stamps, est_stamps)
    lo = np.clip(j - 1, 0, len(gt_stamps) - 1)
    hi = np.clip(j, 0, len(gt_stamps) - 1)
    pick = np.where(np.abs(gt_stamps[lo] - est_stamps) <= np.abs(gt_stamps[hi] - est_stamps), lo, hi)
    dt = np.abs(gt_stamps[pick] - est_stamps)
    ok = dt <= max_dt
    best = {}
    for i in np.nonzero(ok)[0]:
        g = int(pick[i])
        if g not in best or dt[i] < dt[best[g]]:
            best[g] = int(i)
    est_idx = np.array(sorted(best.values()), dtype=int)
    gt_idx = pick[est_idx].astype(int)
    return est_idx, gt_idx


# ---------------------------------------------------------------- basic geometry


def inv(T):
    """Inverse of one pose or a stack of poses."""
    T = np.asarray(T)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Ri = np.swapaxes(R, -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Ri
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Ri, t)
    out[..., 3, 3] = 1.0
    return out


def between(Ta, Tb):
    """Ta^-1 Tb for poses or stacks of poses, from the position difference t_b - t_a
    (no cancellation of large UTM coordinates as in inv(Ta) @ Tb)."""
    Ta = np.asarray(Ta)
    Tb = np.asarray(Tb)
    RaT = np.swapaxes(Ta[..., :3, :3], -1, -2)
    out = np.zeros(np.broadcast_shapes(Ta.shape, Tb.shape))
    out[..., :3, :3] = RaT @ Tb[..., :3, :3]
    out[..., :3, 3] = np.einsum("...ij,...j->...i", RaT, Tb[..., :3, 3] - Ta[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def rotation_angle(R):
    """Rotation angle(s) in radians, atan2 form (accurate near 0 and pi)."""
    R = np.asarray(R)
    c = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = 0.5 * np.linalg.norm(v, axis=-1)
    return np.arctan2(s, c)


def rot_log(R):
    """Rotation vector (axis * angle, |angle| <= pi) of one rotation matrix."""
    R = np.asarray(R, float)
    angle = float(rotation_angle(R))
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-7:
        return 0.5 * v
    if math.pi - angle < 1e-6:  # near pi: the axis from the symmetric part
        B = 0.5 * (R + np.eye(3))
        axis = B[:, int(np.argmax(np.diag(B)))]
        axis = axis / np.linalg.norm(axis)
        return angle * axis
    return angle / (2.0 * math.sin(angle)) * v


def rot_exp(w):
    """Rotation matrix of a rotation vector (Rodrigues)."""
    w = np.asarray(w, float)
    a = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if a < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(a) / a * K + (1.0 - math.cos(a)) / (a * a) * K @ K


def path_distances(poses):
    """Cumulative path length (m) at each pose, from the positions."""
    p = np.asarray(poses)[:, :3, 3]
    d = np.linalg.norm(np.diff(p, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(d)])


def pitch_roll(R, up=(0.0, 0.0, 1.0)):
    """Pitch and roll (rad) of world_from_sensor rotation(s) R.

    The world up axis is expressed in the sensor frame, u = R^T up; then
    pitch = atan2(-u_x, hypot(u_y, u_z)) (about the sensor y axis, nose down positive as
    in ZYX / aerospace convention) and roll = atan2(u_y, u_z) (about the sensor x axis).
    These equal the pitch and roll of the ZYX Euler decomposition R = Rz(yaw) Ry(pitch) Rx(roll),
    and do not depend on yaw.
    """
    R = np.asarray(R)
    u = np.einsum("...ji,j->...i", R, np.asarray(up, float))
    pitch = np.arctan2(-u[..., 0], np.hypot(u[..., 1], u[..., 2]))
    roll = np.arctan2(u[..., 1], u[..., 2])
    return pitch, roll


def wrap_angle(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


# ---------------------------------------------------------------- metrics


def segment_lengths(total_distance):
    """(lengths, fractional): KITTI lengths shorter than the drive, else 10..50 % of it."""
    lengths = [L for L in KITTI_LENGTHS if L < total_distance]
    if lengths:
        return lengths, False
    if total_distance <= 0:
        return [], True
    return [f * total_distance for f in FRACTIONS], True


def relative_errors(gt, est, lengths=None, step=10, distances=None):
    """KITTI devkit relative errors.

    For every first frame f = 0, step, 2 step, ... and every length L: last frame l is the
    first frame with dist[l] >= dist[f] + L (dist = path length of GT); E = (GT_f^-1 GT_l)^-1
    (EST_f^-1 EST_l); t_err = |t(E)| / L, r_err = angle(E) / L.

    Returns dict with per-length lists and pooled means; errors as % and deg/100 m.
    """
    gt = np.asarray(gt)
    est = np.asarray(est)
    dist = path_distances(gt) if distances is None else np.asarray(distances)
    fractional = False
    if lengths is None:
        lengths, fractional = segment_lengths(dist[-1])
    firsts = np.arange(0, len(gt), max(1, int(step)))
    per_length = []
    all_t, all_r = [], []
    for L in lengths:
        lasts = np.searchsorted(dist, dist[firsts] + L - 1e-9 * max(1.0, L), side="left")
        ok = lasts < len(gt)
        f, l = firsts[ok], lasts[ok]
        if f.size:
            E = between(between(gt[f], gt[l]), between(est[f], est[l]))
            t_err = np.linalg.norm(E[:, :3, 3], axis=1) / L * 100.0
            r_err = np.degrees(rotation_angle(E[:, :3, :3])) / L * 100.0
        else:
            t_err = r_err = np.zeros(0)
        all_t.append(t_err)
        all_r.append(r_err)
        per_length.append({
            "length_m": float(L),
            "segments": int(f.size),
            "trans_err_pct": float(t_err.mean()) if t_err.size else None,
            "rot_err_deg_per_100m": float(r_err.mean()) if r_err.size else None,
        })
    all_t = np.concatenate(all_t) if all_t else np.zeros(0)
    all_r = np.concatenate(all_r) if all_r else np.zeros(0)
    return {
        "lengths_m": [float(L) for L in lengths],
        "fractional_lengths": bool(fractional),
        "step": int(step),
        "per_length": per_length,
        "segments": int(all_t.size),
        "trans_err_pct": float(all_t.mean()) if all_t.size else None,
        "rot_err_deg_per_100m": float(all_r.mean()) if all_r.size else None,
    }


def umeyama_rigid(src, dst):
    """R, t minimising sum |dst - (R src + t)|^2 (Umeyama 1991 without scale)."""
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    # Means of offsets from the first point: numpy's column mean of 1e6 m UTM coordinates is
    # not pairwise-summed and loses ~1e-8 m.
    ms = src[0] + (src - src[0]).mean(0)
    md = dst[0] + (dst - dst[0]).mean(0)
    H = (dst - md).T @ (src - ms) / len(src)
    U, _, Vt = np.linalg.svd(H)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    return R, md - R @ ms


def ate(gt, est):
    """ATE after SE(3) position alignment: dict(rmse_m, max_m, mean_m), plus aligned errors."""
    # Positions relative to the first one (the metric is translation invariant): keeps
    # 1e6 m UTM coordinates from costing precision in the means and in R p.
    pg = np.asarray(gt)[:, :3, 3]
    pe = np.asarray(est)[:, :3, 3]
    pg = pg - pg[0]
    pe = pe - pe[0]
    R, _ = umeyama_rigid(pe, pg)
    err = np.linalg.norm((pg - pg.mean(0)) - (pe - pe.mean(0)) @ R.T, axis=1)
    return {"rmse_m": float(np.sqrt(np.mean(err ** 2))), "max_m": float(err.max()),
            "mean_m": float(err.mean())}, err


def first_pose_aligned(gt, est):
    """EST in the world frame via world_from_grid = GT_0 EST_0^-1."""
    est = np.asarray(est)
    # = GT_0 (EST_0^-1 EST_i), which is the same pose, with better rounding.
    return np.einsum("ij,njk->nik", np.asarray(gt)[0], between(est[0], est))


def tilt_errors(gt, est):
    """Pitch and roll errors [deg] of the poses EST against GT, each frame's z taken as up:
    pitch_roll(EST) - pitch_roll(GT), wrapped to +-180 deg."""
    pe, re = pitch_roll(np.asarray(est)[:, :3, :3])
    pg, rg = pitch_roll(np.asarray(gt)[:, :3, :3])
    return np.degrees(wrap_angle(pe - pg)), np.degrees(wrap_angle(re - rg))


def first_pose_errors(gt, est):
    """Per-pose errors of EST (first-pose aligned) vs GT. Returns (summary dict, arrays dict)."""
    gt = np.asarray(gt)
    est_w = first_pose_aligned(gt, est)
    # est_w - gt positions, formed from differences to the first pose (UTM-sized rounding-free)
    dp = (np.einsum("ij,nj->ni", gt[0, :3, :3], between(np.asarray(est)[0], est)[:, :3, 3])
          - (gt[:, :3, 3] - gt[0, :3, 3]))
    trans = np.linalg.norm(dp, axis=1)
    z = dp[:, 2]
    dpitch, droll = tilt_errors(gt, est_w)
    att = np.degrees(rotation_angle(np.einsum("nji,njk->nik", gt[:, :3, :3], est_w[:, :3, :3])))
    summary = {
        "final_z_err_m": float(z[-1]),
        "max_abs_z_err_m": float(np.abs(z).max()),
        "final_trans_err_m": float(trans[-1]),
        "max_trans_err_m": float(trans.max()),
        "max_pitch_err_deg": float(np.abs(dpitch).max()),
        "max_roll_err_deg": float(np.abs(droll).max()),
        "max_attitude_err_deg": float(att.max()),
    }
    arrays = {"est_world": est_w, "trans_err": trans, "z_err": z, "pitch_err_deg": dpitch,
              "roll_err_deg": droll}
    return summary, arrays


def levelled_tilt_errors(gt, est):
    """Pitch and roll errors of EST against GT with EST's own frame taken as level (its z up, as
    GT's world frame), no alignment: for an estimator whose frame is levelled by gravity
    (ll3d_aligner with a gravity_frame: the grid's z is the gravity reference's up), whose first
    pose then carries that reference's noise. first_pose_errors instead aligns EST's first pose
    to GT's, which adds the first pose's own tilt error to every pose. Pitch and roll do not
    depend on the heading of EST's or GT's world frame (a rotation of it about its z). Returns
    (summary dict, arrays dict)."""
    dpitch, droll = tilt_errors(gt, est)
    summary = {
        "max_pitch_err_deg": float(np.abs(dpitch).max()),
        "max_roll_err_deg": float(np.abs(droll).max()),
        "first_pitch_err_deg": float(dpitch[0]),
        "first_roll_err_deg": float(droll[0]),
    }
    return summary, {"levelled_pitch_err_deg": dpitch, "levelled_roll_err_deg": droll}


def step_errors(stamps, gt, est, worst=5):
    """Errors of each step between consecutive matched poses: E = (GT_{k-1}^-1 GT_k)^-1
    (EST_{k-1}^-1 EST_k); |t(E)| [m] and angle(E) [deg]. Returns (summary dict with the median,
    p95 and max of each and the `worst` steps by translation, arrays dict)."""
    dg = between(gt[:-1], gt[1:])
    de = between(est[:-1], est[1:])
    E = between(dg, de)  # dg^-1 de
    et = np.linalg.norm(E[:, :3, 3], axis=1)
    er = np.degrees(rotation_angle(E[:, :3, :3]))
    if len(et) == 0:
        return {"steps": 0}, {"step_trans_err": et, "step_rot_err": er}
    order = np.argsort(-et)[:worst]
    summary = {
        "steps": int(len(et)),
        "trans_median_m": float(np.median(et)), "trans_p95_m": float(np.percentile(et, 95)),
        "trans_max_m": float(et.max()),
        "rot_median_deg": float(np.median(er)), "rot_p95_deg": float(np.percentile(er, 95)),
        "rot_max_deg": float(er.max()),
        "worst": [{"stamp": float(stamps[k + 1]), "trans_m": float(et[k]), "rot_deg": float(er[k])}
                  for k in order],
    }
    return summary, {"step_trans_err": et, "step_rot_err": er}


def evaluate(est_stamps, est_poses, gt_stamps, gt_poses, max_dt=0.02, step=10):
    """All metrics. Returns (report dict, data dict for plotting)."""
    ei, gi = associate(est_stamps, gt_stamps, max_dt)
    if len(ei) < 2:
        raise TrajectoryError("only %d pose(s) matched by timestamp within --max-dt %.6g s "
                              "(EST %d poses, %.3f..%.3f s; GT %d poses, %.3f..%.3f s); need at least 2"
                              % (len(ei), max_dt, len(est_stamps), est_stamps[0], est_stamps[-1],
                                 len(gt_stamps), gt_stamps[0], gt_stamps[-1]))
    est = np.asarray(est_poses)[ei]
    gt = np.asarray(gt_poses)[gi]
    stamps = np.asarray(gt_stamps)[gi]
    dist = path_distances(gt)
    rel = relative_errors(gt, est, step=step, distances=dist)
    ate_summary, ate_err = ate(gt, est)
    fp_summary, fp = first_pose_errors(gt, est)
    lv_summary, lv = levelled_tilt_errors(gt, est)
    steps_summary, steps = step_errors(stamps, gt, est)
    report = {
        "poses": {"est": int(len(est_stamps)), "gt": int(len(gt_stamps)), "matched": int(len(ei))},
        "max_dt_s": float(max_dt),
        "max_matched_dt_s": float(np.abs(np.asarray(est_stamps)[ei] - stamps).max()),
        "duration_s": float(stamps[-1] - stamps[0]),
        "distance_m": float(dist[-1]),
        "relative": rel,
        "ate": ate_summary,
        "first_pose_aligned": fp_summary,
        "levelled": lv_summary,
        "steps": steps_summary,
    }
    data = {"stamps": stamps, "gt": gt, "est": est, "distance": dist, "ate_err": ate_err}
    data.update(fp)
    data.update(lv)
    data.update(steps)
    return report, data


# ---------------------------------------------------------------- covariance calibration

# 95 % quantiles of chi^2 with 3 and 6 degrees of freedom.
CHI2_95 = {3: 7.814727903251178, 6: 12.591587243743977}


def _sym6(values):
    """The symmetric 6x6 matrix whose upper triangle, row by row, is `values` (21 numbers)."""
    C = np.zeros((6, 6))
    C[np.triu_indices(6)] = values
    return C + C.T - np.diag(np.diag(C))


def _split_nees(e, C):
    """(e^T C^-1 e, the same over the first three components, over the last three), or None when
    C (or a block) is singular."""
    try:
        return (float(e @ np.linalg.solve(C, e)),
                float(e[:3] @ np.linalg.solve(C[:3, :3], e[:3])),
                float(e[3:] @ np.linalg.solve(C[3:, 3:], e[3:])))
    except np.linalg.LinAlgError:
        return None


def _nees_summary(x, dof):
    """Count, mean, median and the share above the chi^2 95 % quantile of NEES values `x`."""
    if not x:
        return {"steps": 0, "mean": None, "median": None, "above_95": None, "dof": dof}
    x = np.asarray(x)
    return {"steps": int(len(x)), "mean": float(x.mean()), "median": float(np.median(x)),
            "above_95": float(np.mean(x > CHI2_95[dof])), "dof": dof}


def read_step_covariances(path):
    """The `step_cov` column of an `ll3d_align_bag --trace` CSV: {stamp: 6x6 covariance of the
    pose given the previous sweep's, (dtheta, dp) in the grid frame}, for the rows that have one
    (non-zero: aligned sweeps)."""
    import csv
    out = {}
    try:
        f = open(path, newline="")
    except OSError as e:
        raise TrajectoryError("cannot read %s: %s" % (path, e.strerror))
    with f:
        rows = csv.DictReader(f)
        if rows.fieldnames is None or "stamp" not in rows.fieldnames or "step_cov" not in rows.fieldnames:
            raise TrajectoryError("%s: no stamp and step_cov columns (a trace of ll3d_align_bag --trace "
                                  "of this version is needed)" % path)
        for n, r in enumerate(rows, 2):
            vals = (r["step_cov"] or "").split()
            try:
                stamp = float(r["stamp"])
                v = [float(x) for x in vals]
            except ValueError:
                raise TrajectoryError("%s:%d: not a number in stamp or step_cov" % (path, n))
            if len(v) != 21:
                raise TrajectoryError("%s:%d: step_cov has %d values, expected 21" % (path, n, len(v)))
            C = _sym6(v)
            if np.all(np.isfinite(C)) and np.any(C):
                out[stamp] = C
    return out


def read_twists(path):
    """The `twist` and `twist_cov` columns of an `ll3d_align_bag --trace` CSV: {stamp: (twist (6,),
    covariance (6, 6))}, twist = (omega, v) of the cloud frame in its own axes, for the rows whose
    covariance is finite and non-zero. {} for a trace without the columns (an older version)."""
    import csv
    out = {}
    try:
        f = open(path, newline="")
    except OSError as e:
        raise TrajectoryError("cannot read %s: %s" % (path, e.strerror))
    with f:
        rows = csv.DictReader(f)
        if rows.fieldnames is None or "twist" not in rows.fieldnames or "twist_cov" not in rows.fieldnames:
            return out
        for n, r in enumerate(rows, 2):
            try:
                stamp = float(r["stamp"])
                w = np.array([float(x) for x in (r["twist"] or "").split()])
                v = [float(x) for x in (r["twist_cov"] or "").split()]
            except ValueError:
                raise TrajectoryError("%s:%d: not a number in twist or twist_cov" % (path, n))
            if len(w) != 6 or len(v) != 21:
                raise TrajectoryError("%s:%d: twist has %d values (6), twist_cov %d (21)" % (path, n, len(w), len(v)))
            C = _sym6(v)
            if np.all(np.isfinite(C)) and np.any(C) and np.all(np.isfinite(w)):
                out[stamp] = (w, C)
    return out


def true_twists(gt_stamps, gt_poses):
    """The body twist (omega, v) of each interior GT pose k by central difference over k-1, k+1:
    omega = Log(R_{k-1}^T R_{k+1}) / (t_{k+1} - t_{k-1}), v = R_k^T (p_{k+1} - p_{k-1}) /
    (t_{k+1} - t_{k-1}) (exact for a constant twist up to (omega dt)^2 / 6 in v)."""
    out = {}
    for k in range(1, len(gt_stamps) - 1):
        span = gt_stamps[k + 1] - gt_stamps[k - 1]
        if not span > 0:
            continue
        Ra, Rk, Rb = gt_poses[k - 1][:3, :3], gt_poses[k][:3, :3], gt_poses[k + 1][:3, :3]
        w = rot_log(Ra.T @ Rb) / span
        v = Rk.T @ (gt_poses[k + 1][:3, 3] - gt_poses[k - 1][:3, 3]) / span
        out[k] = np.concatenate([w, v])
    return out


def twist_nees(gt_stamps, gt_poses, twists, max_dt=0.02):
    """How honest the twist covariances are: for each traced twist whose stamp matches an interior
    GT pose within max_dt, e = true - estimated (true_twists), NEES = e^T C^-1 e; 6 dof, angular
    and linear alone 3 (summaries as step_nees)."""
    truth = true_twists(gt_stamps, gt_poses)
    gs = np.asarray(gt_stamps)
    full, ang, lin = [], [], []
    for stamp, (w, C) in sorted(twists.items()):
        k = int(np.argmin(np.abs(gs - stamp)))
        if abs(gs[k] - stamp) > max_dt or k not in truth:
            continue
        n = _split_nees(truth[k] - w, C)
        if n is None:
            continue
        full.append(n[0])
        ang.append(n[1])
        lin.append(n[2])

    return {"twist": _nees_summary(full, 6), "angular": _nees_summary(ang, 3),
            "linear": _nees_summary(lin, 3)}


def step_nees(est_stamps, est_poses, gt_stamps, gt_poses, cov_by_stamp, max_dt=0.02):
    """How honest the step covariances are. For each pair of consecutive EST poses (k-1, k),
    both matched to GT, with a covariance C_k for pose k: the reference ref = EST_{k-1}
    (GT_{k-1}^-1 GT_k) (the true step from the estimated previous pose), the error
    e = (Log(R_ref R_k^T), t_ref - t_k) in the grid frame (C's convention: R = Exp(dtheta) R^,
    t = t^ + dp), and NEES = e^T C^-1 e. An honest Gaussian covariance gives a mean of 6, a
    median of 5.35 and 5 % of the steps above 12.59 (chi^2, 6 dof); rotation and translation
    alone 3, 2.37 and 7.81 (3 dof). Far below: pessimistic; far above: overconfident."""
    ei, gi = associate(est_stamps, gt_stamps, max_dt)
    est = np.asarray(est_poses)[ei]
    gt = np.asarray(gt_poses)[gi]
    stamps = np.asarray(est_stamps)[ei]
    keys = np.array(sorted(cov_by_stamp))
    full, rot, trans = [], [], []
    for m in range(1, len(ei)):
        if ei[m] != ei[m - 1] + 1 or len(keys) == 0:
            continue
        j = int(np.argmin(np.abs(keys - stamps[m])))
        if abs(keys[j] - stamps[m]) > max_dt:
            continue
        C = cov_by_stamp[keys[j]]
        ref = est[m - 1] @ between(gt[m - 1], gt[m])
        e = np.concatenate([rot_log(ref[:3, :3] @ est[m][:3, :3].T), ref[:3, 3] - est[m][:3, 3]])
        n = _split_nees(e, C)
        if n is None:
            continue
        full.append(n[0])
        rot.append(n[1])
        trans.append(n[2])

    return {"pose": _nees_summary(full, 6), "rotation": _nees_summary(rot, 3),
            "translation": _nees_summary(trans, 3)}
