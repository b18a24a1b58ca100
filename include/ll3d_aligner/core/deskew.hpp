// Motion compensation of a raw LiDAR sweep ("deskewing"): every point moved from the sensor frame
// at the instant it was measured to the sensor frame at one reference instant, under a constant
// twist over the sweep. Plus per-point times from the azimuth for clouds without a time field.
// ROS-free.
//
// Conventions (those of MotionModel): the twist is (ω, v), angular [rad/s] then linear [m/s]
// velocity of the sensor, both in the sensor (cloud) frame. Times are seconds relative to the
// reference instant (negative: before it). Under a constant twist the sensor frame at τ is, in
// the sensor frame at the reference instant,
//   T(τ) = (Exp(ω τ), R_mid(τ) · v τ),  R_mid(τ) = Exp(ω τ / 2),
// the motion law of MotionModel::predict (a constant turn is an arc), so that the pose the
// tracker predicts for τ and the deskew agree. A point p measured at τ (in the sensor frame at τ)
// is, in the sensor frame at the reference instant, T(τ)·p.
#pragma once

#include <cstddef>
#include <vector>

#include "ll3d_aligner/core/motion_model.hpp"
#include "ll3d_aligner/core/types.hpp"

namespace ll3d_aligner {

/// T(τ) above: the sensor frame at τ in the sensor frame at the reference instant (τ = 0), under
/// the constant twist `twist` = (ω, v) [rad/s, m/s; sensor frame].
Eigen::Isometry3d constantTwistMotion(const Vector6d& twist, double tau);

struct DeskewOptions {
  /// Width of the time bins [s]. The finite times' range [t_min, t_max] is cut into bins of this
  /// width, T is evaluated once per bin, at its centre, and every point whose time falls in the
  /// bin is moved by it. A point at τ is then off its exact position T(τ)·p by at most
  ///   (q/2) · (|ω| |p| + |v| (1 + |ω| τ_max / 2)),  τ_max = max(|t_min|, |t_max|) + q/2
  /// (plus float rounding, ~1e-7·|p|; DeskewStats::error_bound evaluates the bound for the
  /// sweep): with the default 50 µs, 1 rad/s, 20 m/s and points out to 100 m, 3 mm; at
  /// 0.3 rad/s, 10 m/s and 30 m, 0.5 mm.
  /// 0: exact, T evaluated at every point's own time (once per run of equal times: a spinning
  /// LiDAR's column shares one time).
  double time_quantum = 5e-5;
  /// At most this many bins (> 0; capped at 2^20, ~50 MB of table): a wider time range widens
  /// the bins (the effective width is reported in DeskewStats::time_quantum, and the bound with
  /// it). With no more bins than points every bin is evaluated up front (a product per bin, an
  /// Exp every 64); otherwise only the bins used, on first use: the cost follows the times present.
  std::size_t max_bins = 1u << 16;
};

/// What deskew did.
struct DeskewStats {
  std::size_t moved = 0;              ///< finite points moved (with a finite time)
  std::size_t non_finite_points = 0;  ///< points with a finite time but a non-finite coordinate
  std::size_t non_finite_times = 0;   ///< points left unchanged: a non-finite time
  double time_min = 0.0;              ///< range of the finite times used [s]
  double time_max = 0.0;              ///< [s]
  std::size_t transforms = 0;         ///< evaluations of T (bins evaluated, or runs in exact mode)
  double time_quantum = 0.0;          ///< effective bin width [s] (0: exact)
  double max_range = 0.0;             ///< largest |p| of the moved points [m]
  double error_bound = 0.0;           ///< bound on |moved − T(τ)·p| over the moved points [m]
};

/// Moves every point of `points` (a raw sweep, each point in the sensor frame at its own time)
/// to the sensor frame at the reference instant: points[i] ← T(times[i])·points[i], with T of
/// `twist` (see above) and `times[i]` in seconds relative to the reference instant (any sign, any
/// order). A point whose time is not finite is left unchanged; a point with a non-finite
/// coordinate stays non-finite (it is transformed too, and IEEE arithmetic keeps every coordinate
/// of R·p + t non-finite: NaN or ±inf), so it is still skipped downstream. With
/// `options.time_quantum` > 0 the transforms are binned in time (error bound above), else exact.
/// Returns false, with `points` unchanged, when times.size() != points->size(), when the twist is
/// not finite, or when the options are invalid (negative or non-finite quantum, max_bins 0).
/// Cost: one pass over the times for their range, T evaluated once per bin, then per point its
/// bin and one 3x3 product (KITTI's 124k points with azimuth times: bench_core --micro 1).
bool deskew(PointVector* points, const std::vector<float>& times, const Vector6d& twist,
            const DeskewOptions& options = DeskewOptions(), DeskewStats* stats = nullptr);

/// The direction a spinning LiDAR turns, seen from above (from +z of the cloud frame).
/// Counter-clockwise: the azimuth atan2(y, x) of the firing direction grows with time (the
/// simulator, sim::simulateSweep: column a fires at period·a/columns towards azimuth
/// a·2π/columns). Clockwise: it decreases (Velodyne in the ROS frame of velodyne_pointcloud: the
/// packet azimuth grows with time and x = d·cos(azimuth), y = −d·sin(azimuth); KISS-ICP's time
/// from azimuth for KITTI's HDL-64E assumes the same; Ouster and Hesai spin the same way).
enum class SpinDirection { kCounterClockwise, kClockwise };

/// Per-point times of a spinning LiDAR's sweep from the points' azimuths, for a cloud without a
/// time field (as KISS-ICP does): times[i] = (azimuth of points[i] about the cloud's z axis,
/// measured in the spin direction from the azimuth of the first point with a finite position
/// off the z axis) / 2π · period, in [0, period). Assumptions: the sensor turns at a constant
/// rate, once per `period` [s], about the cloud frame's z axis, in direction `spin`, and the
/// sweep starts at its first point (time 0 is the first point's instant: the header stamp when
/// the driver stamps the start of the spin and the cloud keeps the firing order). Points past
/// 360° of the first one (a sweep that overlaps itself) get times near 0, not near `period`.
/// Non-finite points get a NaN time (deskew leaves them unchanged); points on the z axis get the
/// time of azimuth 0. `times` is resized to points.size(); all NaN if no point is off the z
/// axis or `period` is not a positive finite number.
void timesFromAzimuth(const PointVector& points, double period, SpinDirection spin,
                      std::vector<float>* times);

}  // namespace ll3d_aligner
