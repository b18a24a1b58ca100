#include "ll3d_aligner/core/tracker.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <iomanip>
#include <sstream>

namespace ll3d_aligner {

std::string validate(const TrackerParams& p) {
  std::ostringstream e;
  if (!(p.min_inlier_fraction >= 0.0 && p.min_inlier_fraction <= 1.0)) {
    e << "min_inlier_fraction must be in [0, 1] (got " << p.min_inlier_fraction << ")";
  } else if (!(p.max_jump_translation > 0.0) || !std::isfinite(p.max_jump_translation)) {
    e << "max_jump_translation must be finite and > 0 m (got " << p.max_jump_translation << ")";
  } else if (!(p.max_jump_rotation > 0.0 && p.max_jump_rotation <= M_PI)) {
    e << "max_jump_rotation must be in (0, pi] rad (got " << p.max_jump_rotation << ")";
  } else if (p.coarse_levels < 0 || p.coarse_levels > 4) {
    e << "coarse_levels must be in [0, 4] (got " << p.coarse_levels << ")";
  } else if (!(p.degeneracy_threshold >= 0.0 && p.degeneracy_threshold < 1.0)) {
    e << "degeneracy_threshold must be in [0, 1) (got " << p.degeneracy_threshold << ")";
  } else if (!(p.min_relative_inlier_fraction >= 0.0 && p.min_relative_inlier_fraction <= 1.0)) {
    e << "min_relative_inlier_fraction must be in [0, 1] (got " << p.min_relative_inlier_fraction
      << ")";
  } else if (!(p.max_residual_rms > 0.0) || !std::isfinite(p.max_residual_rms)) {
    e << "max_residual_rms must be finite and > 0 m (got " << p.max_residual_rms << ")";
  } else if (!(p.max_stamp_gap >= 0.0) || !std::isfinite(p.max_stamp_gap)) {
    e << "max_stamp_gap must be finite and >= 0 s (0 = no limit) (got " << p.max_stamp_gap << ")";
  } else if (p.max_consecutive_failures < 1) {
    e << "max_consecutive_failures must be >= 1 (got " << p.max_consecutive_failures << ")";
  }
  return e.str();
}

Eigen::Isometry3d scaleIncrement(const Eigen::Isometry3d& D, double f) {
  const Eigen::AngleAxisd aa(D.linear());
  Eigen::Isometry3d out = Eigen::Isometry3d::Identity();
  out.linear() = Eigen::AngleAxisd(f * aa.angle(), aa.axis()).toRotationMatrix();
  out.translation() = f * D.translation();
  return out;
}

Tracker::Tracker(const GridParams& grid, const AlignerParams& aligner, const TrackerParams& tracker)
    : grid_params_(grid),
      aligner_params_(aligner),
      params_(tracker),
      grid_(grid),
      aligner_(aligner) {}

void Tracker::reset() {
  grid_.clear();
  started_ = false;
  last_pose_ = Eigen::Isometry3d::Identity();
  last_increment_ = Eigen::Isometry3d::Identity();
  last_increment_dt_ = 0.0;
  consecutive_failures_ = 0;
  have_velocity_ = false;
  mean_inlier_fraction_ = 0.0;
  ++resets_;
}

Eigen::Isometry3d Tracker::predict(double stamp, const std::optional<Eigen::Isometry3d>& hint,
                                   bool whole_gap) const {
  if (hint && hint->matrix().allFinite()) return last_pose_ * *hint;
  const double dt = stamp - last_stamp_;
  if (last_increment_dt_ <= 0.0 || !(dt > 0.0)) return last_pose_;
  if (!whole_gap) {
    // Constant velocity, scaled to this sweep's interval (capped: the cap binds only without the
    // gap handling, max_stamp_gap 0, where a long gap is no reason to fly).
    const double f = std::min(dt / last_increment_dt_, 3.0);
    return last_pose_ * scaleIncrement(last_increment_, f);
  }
  // Over a gap longer than 3 sweep intervals (TrackerParams::max_stamp_gap): the whole gap up to
  // the horizon, no farther than the grid reaches and at most half a turn (scaleIncrement's angle
  // would wrap beyond π).
  double f = std::min(dt, kGapHorizon * params_.max_stamp_gap) / last_increment_dt_;
  const double distance = last_increment_.translation().norm();
  const double angle = Eigen::AngleAxisd(last_increment_.linear()).angle();
  if (f * distance > grid_params_.half_extent_xy) f = grid_params_.half_extent_xy / distance;
  if (f * angle > M_PI) f = M_PI / angle;
  // (Infinite only for a still increment over a denormal interval: 0·∞ would be NaN.)
  if (!std::isfinite(f)) return last_pose_;
  return last_pose_ * scaleIncrement(last_increment_, f);
}

SweepResult Tracker::process(const PointVector& points, double stamp,
                             const std::optional<Eigen::Vector3d>& up,
                             const std::optional<Eigen::Isometry3d>& hint) {
  SweepResult out;
  if (!std::isfinite(stamp)) {
    out.message = "non-finite stamp";
    return out;
  }
  if (started_ && stamp == last_stamp_) {
    // The same sweep twice (a republished message, a bag played with a loop of one message):
    // inserting it again would count its points twice.
    out.message = "duplicate stamp: the sweep was not processed";
    return out;
  }
  const bool hint_ok = hint && hint->matrix().allFinite();
  // Widening of the gates relative to the recent sweeps (1, or g over a forward gap:
  // TrackerParams::max_stamp_gap).
  double gate_factor = 1.0;
  // A gap longer than 3 sweep intervals, within max_stamp_gap, without a hint.
  bool long_interval = false;
  std::string gap_message;
  if (started_ && stamp < last_stamp_) {
    std::ostringstream m;
    m << "stamp went backwards by " << (last_stamp_ - stamp) << " s: grid reset";
    reset();
    out.reset = true;
    out.message = m.str();
  } else if (started_ && params_.max_stamp_gap > 0.0 && !hint_ok &&
             stamp - last_stamp_ > params_.max_stamp_gap) {
    // No reset: the velocity is unknown for this sweep (and until a sweep within max_stamp_gap
    // is accepted), so it is aligned coarse-to-fine from the prediction over the gap.
    const double gap = stamp - last_stamp_;
    out.time_gap = true;
    have_velocity_ = false;
    gate_factor = std::min(gap, kGapHorizon * params_.max_stamp_gap) / params_.max_stamp_gap;
    std::ostringstream m;
    m << "stamp jumped forward by " << gap << " s > max_stamp_gap " << params_.max_stamp_gap
      << " s without odometry: velocity unknown, aligned"
      << (params_.coarse_levels > 0 ? " coarse-to-fine" : "") << " from the "
      << (last_increment_dt_ > 0.0 ? "constant-velocity prediction" : "last pose (no velocity yet)")
      << " (gates widened x" << gate_factor << ")";
    gap_message = m.str();
    out.message = gap_message;
  } else if (started_ && params_.max_stamp_gap > 0.0 && !hint_ok && last_increment_dt_ > 0.0 &&
             stamp - last_stamp_ > 3.0 * last_increment_dt_) {
    // The velocity is still known (it changes little within max_stamp_gap), but a capped
    // prediction would land short; the gates stay (g = gap / max_stamp_gap <= 1). The message is
    // completed once it is aligned.
    long_interval = true;
    std::ostringstream m;
    m << std::setprecision(3) << "stamp gap " << (stamp - last_stamp_)
      << " s > 3 sweep intervals (3 x " << last_increment_dt_
      << " s) without odometry: constant-velocity prediction over the whole gap";
    gap_message = m.str();
  }
  const bool up_ok = up && up->allFinite() && up->norm() > 1e-9;
  if (!started_) {
    // The first sweep starts the grid at the cloud's origin, level when gravity is known.
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    if (up_ok) T.linear() = levellingRotation(*up).toRotationMatrix();
    grid_.recenter(T.translation());
    out.inserted = grid_.insert(points, T);
    if (out.inserted == 0) {
      out.status = SweepResult::Status::kSkipped;
      out.message = "no finite point inside the volume: the grid was not started";
      return out;
    }
    started_ = true;
    last_pose_ = T;
    last_stamp_ = stamp;
    out.status = SweepResult::Status::kStarted;
    out.grid_from_cloud = out.prediction = T;
    return out;
  }
  const bool whole_gap = out.time_gap || long_interval;
  out.prediction = predict(stamp, hint, whole_gap);
  const std::optional<Eigen::Vector3d> gravity = up_ok ? up : std::optional<Eigen::Vector3d>();
  Eigen::Isometry3d init = out.prediction;
  const bool coarse_to_fine =
      (!have_velocity_ || long_interval) && !hint_ok && params_.coarse_levels > 0;
  if (coarse_to_fine) {
    AlignerParams coarse_params = aligner_params_;
    coarse_params.gate_distance = 0.0;  // the gate is a fine-scale refinement
    Aligner coarse_aligner(coarse_params);
    for (int f = 1 << params_.coarse_levels; f >= 2; f /= 2) {
      init = coarse_aligner.align(grid_.coarsened(f), points, init, gravity).grid_from_cloud;
    }
  }
  out.alignment = aligner_.align(grid_, points, init, gravity);
  if (long_interval) {
    std::string how = ": aligned from it";
    if (coarse_to_fine) {
      // Both from the prediction: the fine alignment alone (right when the velocity held, but
      // caught by the street's aliasing from a metre off) and coarse-to-fine (which finds such a
      // pose, but can also diverge from a right one); the lower cost (what both minimise) wins.
      AlignResult direct = aligner_.align(grid_, points, out.prediction, gravity);
      const bool fine_kept = direct.regularized_cost <= out.alignment.regularized_cost;
      if (fine_kept) out.alignment = std::move(direct);
      how += std::string(" fine and coarse-to-fine, kept ") +
             (fine_kept ? "the fine result" : "the coarse-to-fine result") + " (lower cost)";
    }
    gap_message += how;
    out.message = gap_message;
  }
  const AlignResult& a = out.alignment;
  Eigen::Isometry3d estimate = a.grid_from_cloud;
  if (params_.degeneracy_threshold > 0.0 && a.num_associated > 0) {
    // Keep the prediction along the weakly constrained directions: project the correction
    // ξ = (ω·L, τ) from the prediction onto the well-constrained eigenvectors of H.
    const Eigen::SelfAdjointEigenSolver<Matrix6d> es(a.information);
    Eigen::Matrix<double, 6, 1> xi;
    const Eigen::AngleAxisd aa(a.grid_from_cloud.linear() * out.prediction.linear().transpose());
    xi.head<3>() = aa.angle() * aa.axis() * kInformationLength;
    xi.tail<3>() = a.grid_from_cloud.translation() - out.prediction.translation();
    Eigen::Matrix<double, 6, 1> kept = Eigen::Matrix<double, 6, 1>::Zero();
    for (int i = 0; i < 6; ++i) {
      const Eigen::Matrix<double, 6, 1> v = es.eigenvectors().col(i);
      if (es.eigenvalues()(i) < params_.degeneracy_threshold) {
        out.degenerate_directions.push_back(v);
      } else {
        kept += v.dot(xi) * v;
      }
    }
    if (!out.degenerate_directions.empty()) {
      const Eigen::Vector3d w = kept.head<3>() / kInformationLength;
      estimate.linear() =
          (w.norm() > 0.0 ? Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix()
                          : Eigen::Matrix3d::Identity()) *
          out.prediction.linear();
      estimate.translation() = out.prediction.translation() + kept.tail<3>();
    }
  }
  const bool degenerate = !out.degenerate_directions.empty();
  const Eigen::Isometry3d jump = out.prediction.inverse() * estimate;
  const double jump_t = jump.translation().norm();
  const double jump_r = Eigen::AngleAxisd(jump.linear()).angle();
  const double max_jump_t = params_.max_jump_translation * gate_factor;
  const double max_jump_r = std::min(M_PI, params_.max_jump_rotation * gate_factor);
  // Over a gap the sweep sees farther past the mapped part than the recent ones did.
  const double min_relative = params_.min_relative_inlier_fraction / gate_factor;
  std::ostringstream why;
  if (a.num_points == 0) {
    why << "no finite point";
  } else if (a.inlier_fraction < params_.min_inlier_fraction) {
    why << "|I|/N " << a.inlier_fraction << " < min_inlier_fraction "
        << params_.min_inlier_fraction;
  } else if (mean_inlier_fraction_ > 0.0 &&
             a.inlier_fraction < min_relative * mean_inlier_fraction_) {
    why << "|I|/N " << a.inlier_fraction << " < " << min_relative << " of the recent "
        << mean_inlier_fraction_;
    if (out.time_gap) why << " (min_relative_inlier_fraction / " << gate_factor << ")";
  } else if (a.residual_rms > params_.max_residual_rms) {
    why << "residual RMS " << a.residual_rms << " m > max_residual_rms "
        << params_.max_residual_rms;
  } else if (params_.require_convergence && !a.converged && !degenerate) {
    // (Along degenerate directions ICP slides without converging; those are not used.)
    why << "not converged in " << a.iterations << " iterations";
  } else if (jump_t > max_jump_t) {
    why << "jump of " << jump_t << " m from the prediction > max_jump_translation";
    if (out.time_gap) why << " x " << gate_factor << " = " << max_jump_t << " m";
  } else if (jump_r > max_jump_r) {
    why << "jump of " << jump_r << " rad from the prediction > max_jump_rotation";
    if (out.time_gap) why << " x " << gate_factor << " = " << max_jump_r << " rad";
  }
  const double dt = stamp - last_stamp_;
  const bool rejected = !why.str().empty();
  if (rejected) {
    // Quality gate: the map is not touched; dead-reckon on the prediction.
    out.status = SweepResult::Status::kRejected;
    out.message = whole_gap ? gap_message + "; rejected: " + why.str() : why.str();
    out.grid_from_cloud = out.prediction;
    ++rejected_;
    if (++consecutive_failures_ >= params_.max_consecutive_failures) {
      reset();
      out.reset = true;
      out.message += "; too many consecutive failures: grid reset";
      return out;
    }
  } else {
    out.status = SweepResult::Status::kAligned;
    out.grid_from_cloud = estimate;
    consecutive_failures_ = 0;
    // A velocity needs a previous stamp (none after resuming on a loaded map: last_stamp_ NaN),
    // and one within max_stamp_gap: over a gap it is only a mean (the vehicle may have stopped or
    // turned meanwhile), good enough for the next prediction but aligned coarse-to-fine.
    if (dt > 0.0 && !out.time_gap) have_velocity_ = true;
    ++aligned_;
    // Running mean over ~10 sweeps.
    mean_inlier_fraction_ = mean_inlier_fraction_ > 0.0
                                ? 0.9 * mean_inlier_fraction_ + 0.1 * a.inlier_fraction
                                : a.inlier_fraction;
    grid_.recenter(estimate.translation());
    out.inserted = grid_.insert(points, estimate);
  }
  // (A rejected sweep over a gap keeps the velocity: its prediction may have been bounded.)
  if (dt > 0.0 && !(rejected && whole_gap)) {
    last_increment_ = last_pose_.inverse() * out.grid_from_cloud;
    last_increment_dt_ = dt;
  }
  last_pose_ = out.grid_from_cloud;
  last_stamp_ = stamp;
  return out;
}

}  // namespace ll3d_aligner
