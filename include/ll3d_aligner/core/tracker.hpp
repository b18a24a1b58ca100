// The per-sweep pipeline shared by the nodelet and the offline tools: motion prediction, alignment,
// quality gate, insertion into the bounded grid, and resets. ROS-free.
#pragma once

#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "ll3d_aligner/core/aligner.hpp"

namespace ll3d_aligner {

/// Parameters of the per-sweep pipeline.
struct TrackerParams {
  /// Quality gate: a sweep with |I|/N below this is not inserted (its prediction is used).
  double min_inlier_fraction = 0.3;
  /// Quality gate: reject a sweep whose |I|/N falls below this fraction of the running mean of
  /// the accepted sweeps' (a sweep that does not belong where it is put associates mostly ground).
  double min_relative_inlier_fraction = 0.7;
  /// Quality gate: reject a sweep whose associated points lie farther than this from their
  /// surfels, RMS [m] (a good fit is the sensor noise, a few cm; a wrong pose is ~l/2).
  double max_residual_rms = 0.15;
  /// Quality gate: reject a result farther than this from the prediction [m] ...
  double max_jump_translation = 2.0;
  /// ... or rotated more than this from it [rad].
  double max_jump_rotation = 0.17;
  /// Quality gate: reject a sweep whose ICP stopped on max_iterations.
  bool require_convergence = true;
  /// Coarse-to-fine: a sweep without a velocity estimate (the first after a start or a reset) is
  /// first aligned to the grid coarsened by 2^L, ..., 4, 2 (exact moment unions), widening the
  /// basin of the voxel-lookup association: with one sweep in the map, the l² term of eq. 5 makes
  /// local minima every few decimetres along a street (ring aliasing). 0 disables it.
  int coarse_levels = 3;
  /// Degeneracy: directions whose eigenvalue of the information matrix H/N (AlignResult::
  /// information; roughly the fraction of points constraining them) is below this are taken from
  /// the prediction instead of the alignment (a tunnel, an open field: no sliding). On the sample
  /// drive streets give ≥ 0.02, the open stretch 1e-4…1e-3. 0 disables it.
  double degeneracy_threshold = 0.005;
  /// After this many consecutive rejected sweeps the grid is rebuilt from the next sweep.
  int max_consecutive_failures = 10;
  /// Forward stamp gap [s]. A sweep stamped more than this after the previous one without a
  /// motion hint (a sensor dropout, sweeps the nodelet dropped under overload, a paused bag) keeps
  /// the grid; its velocity is treated as unknown (SweepResult::time_gap):
  /// - prediction: the last constant velocity extrapolated over the whole gap Δt (not capped at 3
  ///   sweep intervals), but over at most kGapHorizon·max_stamp_gap, to at most the grid's
  ///   half_extent_xy and at most half a turn: beyond those the extrapolation leaves the map
  ///   (nothing the alignment could check) or wraps the rotation, and a clock jump of hours would
  ///   fly kilometres;
  /// - alignment: coarse-to-fine (coarse_levels) from that prediction;
  /// - the gates relative to the recent sweeps are widened by
  ///   g = min(Δt, kGapHorizon·max_stamp_gap) / max_stamp_gap ≥ 1: the jump gate to
  ///   max_jump_translation·g and min(π, max_jump_rotation·g), since a velocity error δv grows the
  ///   prediction's error as δv·Δt (the defaults allow 2 m/s and 0.17 rad/s of it; a vehicle that
  ///   stopped from 10 m/s early in a 2.5 s gap is 25 m off: rejected); the relative inlier gate
  ///   to min_relative_inlier_fraction / g, since a sweep Δt·v away from the last one sees more
  ///   of what the map does not hold yet (|I|/N 0.37 against a recent 0.80 after 25 m on the
  ///   rostest's street). The absolute gates (min_inlier_fraction, max_residual_rms,
  ///   require_convergence) are unchanged; a rejected sweep is dead-reckoned (its velocity kept)
  ///   and counts towards max_consecutive_failures as any other;
  /// - the sweeps after it are aligned coarse-to-fine too, predicted from the mean velocity over
  ///   the gap, until one within max_stamp_gap of its predecessor is accepted (a new velocity).
  /// A shorter gap that is still longer than 3 of the last sweep intervals (Δt > 3·δt, δt the
  /// last accepted interval: sweeps dropped under overload, a 0.6 s gap at 10 Hz) without a motion
  /// hint. In one line: any forward gap > 3 sweep intervals without a hint is predicted over the
  /// whole gap and aligned coarse-to-fine from it; below max_stamp_gap the fine alignment from the
  /// prediction competes (the lower cost wins), the velocity stays known and the gates are not
  /// widened. In detail, for Δt in (3·δt, max_stamp_gap]:
  /// - prediction: the constant velocity over the whole gap, bounded as above (no cap at 3
  ///   intervals: at 10 m/s a 0.6 s gap capped lands 3 m short; over the whole gap test_tracker's
  ///   street predicts 0.07 m off at 0.6 s, 0.19 m at 1 s);
  /// - alignment: twice from the prediction, fine alone and coarse-to-fine (coarse_levels), the
  ///   result of lower AlignResult::regularized_cost (what both minimise) kept (fine alone when
  ///   coarse_levels is 0). Measured (test_tracker): from 1–1.9 m off along the street (braking
  ///   at 3.7 m/s² for 0.9 s is 1.5 m) the fine alignment alone stays 0.7–1.9 m off, often
  ///   "converged" at |I|/N 0.69–0.75 against a recent 0.84 and an RMS of 0.04 m, i.e. passing
  ///   every gate, where coarse-to-fine finds the pose (3–7 mm) from up to 1.5 m; but on the
  ///   rostests' street coarse-to-fine diverged (10 m off, |I|/N 0.01) from a prediction 5 cm
  ///   off, which the fine alignment gets right. In every case measured where one of the two was
  ///   right, it had the lower cost. Cost: one fine alignment more than coarse-to-fine (~2 ms
  ///   next to ~9 ms there), on such sweeps only;
  /// - gates: not widened. The same g = Δt / max_stamp_gap is ≤ 1 here, so the gates are
  ///   continuous at max_stamp_gap and never narrower for a longer gap (a factor relative to the
  ///   3-interval horizon would be ×3.3 just below max_stamp_gap and ×1 just above it); the
  ///   gate's 2 m is ½aΔt² of 4 m/s² over 1 s, and the right poses kept |I|/N ≥ 0.92 of the
  ///   recent mean up to 1 s, so a wider gate would only pass more of the aliases above;
  /// - velocity: known (SweepResult::time_gap stays false): an accepted sweep gives the mean
  ///   velocity over the gap and the next sweep is aligned as usual from it; a rejected one is
  ///   dead-reckoned with its velocity kept, as any rejected sweep. SweepResult::message names the
  ///   gap and which result was kept.
  /// A stamp going backwards always resets the grid; a repeated stamp is skipped.
  /// 0 disables the gap handling of both kinds (every prediction is then capped at 3 sweep
  /// intervals).
  double max_stamp_gap = 1.0;
};

/// Longest stretch of a forward gap (in multiples of max_stamp_gap) that the prediction
/// extrapolates and the gates widen for (TrackerParams::max_stamp_gap).
constexpr double kGapHorizon = 10.0;

std::string validate(const TrackerParams& p);

/// What happened to one sweep.
struct SweepResult {
  enum class Status { kStarted, kAligned, kRejected, kSkipped };
  Status status = Status::kSkipped;
  Eigen::Isometry3d grid_from_cloud = Eigen::Isometry3d::Identity();  ///< published pose
  Eigen::Isometry3d prediction = Eigen::Isometry3d::Identity();
  AlignResult alignment;     ///< valid for kAligned and kRejected
  std::size_t inserted = 0;  ///< points inserted into the grid
  bool reset = false;        ///< the grid was reset before this sweep
  /// The stamp jumped forward by more than max_stamp_gap without a motion hint: the grid was kept,
  /// the sweep predicted over the gap and aligned coarse-to-fine with widened gates.
  bool time_gap = false;
  /// Directions (ξ = (ω·L, τ), see AlignResult::information) kept at the prediction.
  std::vector<Eigen::Matrix<double, 6, 1>> degenerate_directions;
  std::string message;  ///< why it was rejected / skipped / reset
};

/// Keeps a VoxelGrid and the trajectory of the sweeps aligned to it.
class Tracker {
 public:
  Tracker(const GridParams& grid, const AlignerParams& aligner, const TrackerParams& tracker);

  /// Processes one sweep (cloud-frame points) stamped `stamp` [s].
  /// `gravity_up_in_cloud`: u = R_L^C ẑ (eq. 9) when the gravity reference is available.
  /// `motion_hint`: cloud_prev_from_cloud from an odometry source; when absent the prediction is
  /// constant velocity.
  SweepResult process(const PointVector& points_in_cloud, double stamp,
                      const std::optional<Eigen::Vector3d>& gravity_up_in_cloud = std::nullopt,
                      const std::optional<Eigen::Isometry3d>& motion_hint = std::nullopt);

  /// Drops the grid and the trajectory; the next sweep starts a new grid.
  void reset();

  /// Continues on a saved grid (core/map_io) instead of starting a new one: the next sweep is
  /// aligned to `grid` from `grid_from_cloud` (the pose when the map was saved) as the first sweep
  /// after a start is (no velocity yet: coarse-to-fine), not inserted at the identity. `grid`
  /// must have this tracker's GridParams (the loader checks them).
  void resume(VoxelGrid&& grid, const Eigen::Isometry3d& grid_from_cloud) {
    const std::uint64_t resets = resets_;
    reset();
    resets_ = resets;  // a resume is not a reset
    grid_ = std::move(grid);
    started_ = true;
    last_pose_ = grid_from_cloud;
    // No stamp yet: with NaN the next sweep is neither "backwards" nor a velocity sample.
    last_stamp_ = std::numeric_limits<double>::quiet_NaN();
  }
  /// The next sweep is aligned as if the motion were unknown (coarse-to-fine from the last pose,
  /// like the second sweep after a start). For the sweep after the first one on a resumed map:
  /// that first sweep, aligned from the saved pose, gave no velocity sample.
  void forgetVelocity() {
    have_velocity_ = false;
    last_increment_dt_ = 0.0;
  }

  const VoxelGrid& grid() const { return grid_; }
  bool started() const { return started_; }
  const Eigen::Isometry3d& lastPose() const { return last_pose_; }
  double lastStamp() const { return last_stamp_; }
  std::uint64_t sweepsAligned() const { return aligned_; }
  std::uint64_t sweepsRejected() const { return rejected_; }
  std::uint64_t resets() const { return resets_; }

 private:
  /// `whole_gap`: over a forward gap > 3 sweep intervals (or > max_stamp_gap) without a hint,
  /// extrapolated over the whole gap (see TrackerParams::max_stamp_gap); otherwise capped at 3.
  Eigen::Isometry3d predict(double stamp, const std::optional<Eigen::Isometry3d>& hint,
                            bool whole_gap) const;

  GridParams grid_params_;
  AlignerParams aligner_params_;
  TrackerParams params_;
  VoxelGrid grid_;
  Aligner aligner_;
  bool started_ = false;
  Eigen::Isometry3d last_pose_ = Eigen::Isometry3d::Identity();
  double last_stamp_ = 0.0;
  // Constant velocity: the last accepted increment cloud_prev_from_cloud and its duration.
  Eigen::Isometry3d last_increment_ = Eigen::Isometry3d::Identity();
  double last_increment_dt_ = 0.0;
  int consecutive_failures_ = 0;
  bool have_velocity_ = false;
  double mean_inlier_fraction_ = 0.0;  // running mean over accepted sweeps (0 = none yet)
  std::uint64_t aligned_ = 0, rejected_ = 0, resets_ = 0;
};

/// Scales a rigid increment by `f` (rotation angle and translation; exact for f = 0 and 1).
Eigen::Isometry3d scaleIncrement(const Eigen::Isometry3d& D, double f);

}  // namespace ll3d_aligner
