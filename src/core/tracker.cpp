#include "ll3d_aligner/core/tracker.hpp"

#include "ll3d_aligner/core/deskew.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <iomanip>
#include <sstream>

namespace ll3d_aligner {
namespace {

/// A direction whose information is below this fraction of the largest is degenerate (weak).
constexpr double kDegenerateRatio = 0.02;

constexpr double kInf = std::numeric_limits<double>::infinity();
// A prediction over a gap extrapolates the twist over at most this many seconds (beyond, the
// covariance says "anywhere" anyway, and a clock jump of hours would fly far off).
constexpr double kGapHorizon = 10.0;
// Forward speeds tried when the motion is unknown, every this many m/s.
constexpr double kSpeedStep = 5.0;
// Fewer structure points than this cannot choose between hypotheses (structureOf).
constexpr std::size_t kMinStructurePoints = 300;
// Structure costs within this fraction of each other do not tell candidates apart.
constexpr double kStructureTie = 0.01;
// A start hypothesis replaces the one followed only if its summed fit is lower by this fraction
// (docs/design.md 6.5b: on the drives of docs/results.md the right one was 8-50 % lower).
constexpr double kHypothesisMargin = 0.05;
// A start hypothesis whose summed fit is above the best one's by this fraction is not followed to
// the window's end (docs/design.md 6.5b: on KITTI and the drives a wrong speed fit 1.4-217 %
// worse than the right one on its first window sweep, most by more than this; the right one was
// the best on every sweep).
constexpr double kHypothesisDrop = 0.2;
// Free space both ways in a start hypothesis's fit (Tracker::processOne), each in l² (3s², eq. 2)
// per unit of a fraction: the sweep's points that moved in where the hypothesis's map saw through
// (a speed too low: the world ahead comes through space seen empty), and, times this weight, the
// map's voxels the sweep looks at and sees through (a speed too high: the world ahead recedes, and
// the sweep sees through where the map put it). docs/design.md 6.5b: of 160 short `hard` drives,
// weights 0, 1, 2, 3, 5, 10 left 21, 15, 13, 8, 7, 7 at a wrong speed.
constexpr double kSeenThroughMapWeight = 5.0;
// A turn (|ω_z| above this [rad/s]) in a scene whose information about the rotation about the
// up axis is below kWeakTurnRatio of the largest: the turn-ended alignment is tried too, and kept
// if its cost is lower by kTurnEndedMargin.
constexpr double kTurningRate = 0.05;
constexpr double kWeakTurnRatio = 0.1;
constexpr double kTurnEndedMargin = 0.05;
// A fine alignment that did not converge with its residual RMS above this factor of the recent
// sweeps' (mean_residual_rms_) is tried again turned (TrackerParams::turn_search_rate).
constexpr double kResidualRise = 1.3;
/// Candidates closer than this (rotations scaled by kInformationLength) reached the same minimum
/// (docs/design.md 6.5b: at 0.3 m, 3 m/s at 10 Hz, a start's right speed and a wrong one 2.5 m/s
/// off pooled their votes and were one hypothesis).
constexpr double kVoteDistance = 0.15;
// See Tracker::process: the hint's σ while the motion is unknown, in multiples of odom_*_sigma.
constexpr double kUnknownHintScale = 10.0;
// Sweeps over which the odometry hint's noise is averaged (learnNoise).
constexpr double kHintNoiseWindow = 50.0;
// At most this factor on the hint's σ per component (Tracker::weighedAgainstPrediction).
constexpr double kMaxHintWeighing = 1e4;
// The points tested for moved in (VoxelGrid::movedInAtLocal) for a fine alignment, in units of
// max_alignment_points: the alignment selects from the static ones among them, as many as from
// the whole sweep's unless more than half of them moved in (Tracker::processOne).
constexpr std::size_t kStaticSampleFactor = 2;
// Sweeps of gravity seen before its noise as seen is trusted (Tracker::gravitySigma).
constexpr int kGravityNoiseMinSweeps = 10;

// diag(R, R): rotates a 6-vector (rotation; translation) or, as B Σ Bᵀ, its covariance.
Matrix6d blockRotation(const Eigen::Matrix3d& R) {
  Matrix6d B = Matrix6d::Zero();
  B.topLeftCorner<3, 3>() = B.bottomRightCorner<3, 3>() = R;
  return B;
}

// The information H (Matrix6d: in ξ = (Lω, τ)) along `direction` (any length) over its largest
// eigenvalue: about the fraction of the best-constrained direction's; below kDegenerateRatio the
// geometry constrains it weakly. 1 when H or the direction is zero (no evidence either way).
double informationRatio(const Matrix6d& H, const Vector6d& direction) {
  const double n2 = direction.squaredNorm();
  const double max_info = Eigen::SelfAdjointEigenSolver<Matrix6d>(H).eigenvalues().maxCoeff();
  if (!(n2 > 0.0) || !(max_info > 0.0)) return 1.0;
  return std::max(direction.dot(H * direction) / n2, 0.0) / max_info;
}

// A noise as seen (Tracker::learnPredictionNoise, the hint's in processOne): per component, a
// running mean of the squared residual over kHintNoiseWindow sweeps, where the measurement's
// variance `meas` is below a quarter of the `reference` variance (the posterior is then the
// measurement's, not the thing judged); non-finite residuals are skipped; once seen, a sample is
// clipped at `clip` × the mean (kInf: not clipped).
void learnNoise(const Vector6d& residual, const Vector6d& meas, const Vector6d& reference,
                double clip, Vector6d* noise, Eigen::Matrix<bool, 6, 1>* seen) {
  const double a = 1.0 / kHintNoiseWindow;
  for (int i = 0; i < 6; ++i) {
    if (!(meas(i) < 0.25 * reference(i)) || !std::isfinite(residual(i))) continue;
    double r2 = residual(i) * residual(i);
    if ((*seen)(i) && clip < kInf) r2 = std::min(r2, clip * (*noise)(i));
    (*noise)(i) = (*seen)(i) ? (1.0 - a) * (*noise)(i) + a * r2 : r2;
    (*seen)(i) = true;
  }
}

// A grid of the sweep alone, in its own frame: VoxelGrid(params) with the points inserted at
// the identity, bit for bit, but its slot table only over the sweep's extent (and a voxel more
// each side, for the float rounding of the keys), not over the whole box (16 MB of it by
// default, allocated and cleared for every such grid).
VoxelGrid sweepGrid(const PointVector& points, const GridParams& params) {
  Eigen::Vector3f lo = Eigen::Vector3f::Constant(std::numeric_limits<float>::max());
  Eigen::Vector3f hi = -lo;
  for (const Eigen::Vector3f& p : points) {
    if (!finitePoint(p)) continue;
    lo = lo.cwiseMin(p);
    hi = hi.cwiseMax(p);
  }
  // (Keys saturate far outside every box; the constructor clamps them to the box.)
  Eigen::Vector3i kmin = Eigen::Vector3i::Zero(), kmax = Eigen::Vector3i::Zero();
  if (lo.x() <= hi.x()) {
    kmin = VoxelGrid::keyOf(lo.cast<double>(), params.voxel_size) - Eigen::Vector3i::Ones();
    kmax = VoxelGrid::keyOf(hi.cast<double>(), params.voxel_size) + Eigen::Vector3i::Ones();
  }
  GridParams one = params;
  one.free_space_hold_sweeps = 0;  // one insert: nothing to see through, no view to keep
  VoxelGrid self(one, kmin, kmax);
  self.insert(points, Eigen::Isometry3d::Identity());
  return self;
}

// A start hypothesis followed beside the published one (Tracker::process) aligns without the
// Gauss–Newton restart (AlignerParams::polish): it refines an alignment that ran to
// max_iterations, which for a hypothesis is mostly a wrong one (its sweeps do not fit its map);
// one that is right converges and is never polished. Halves a wrong hypothesis's work.
AlignerParams alternateAlignerParams(AlignerParams p) {
  p.polish = false;
  return p;
}

// A plane within 30° of level (ground, not structure), its unit normal and up given.
bool levelPlane(const Eigen::Vector3d& normal, const Eigen::Vector3d& up) {
  static const double level = std::cos(30.0 * M_PI / 180.0);
  return std::abs(normal.dot(up)) > level;
}

// The sweep's structure: the points of its own voxels (a grid of the sweep alone, in its own
// frame) that are not ground: voxels whose plane is level (levelPlane), and voxels too sparse to
// tell (far ground rings), are left out; walls, poles, cars and clutter stay. Every `stride`-th
// point is looked at. With one sweep in the map, the ground makes "no motion" a minimum of eq. 5
// (a sweep's rings fall where the previous sweep's did); the structure does not alias so.
PointVector structureOf(const PointVector& points, const Eigen::Vector3d& up,
                        const GridParams& params, std::size_t stride) {
  const VoxelGrid self = sweepGrid(points, params);
  PointVector out;
  for (std::size_t i = 0; i < points.size(); i += stride) {
    if (!finitePoint(points[i])) continue;
    const Eigen::Vector3d p = points[i].cast<double>();
    if (const std::optional<Eigen::Vector4d> plane = self.surfelPlaneAt(p)) {
      if (levelPlane(plane->head<3>(), up)) continue;
    } else {
      const std::optional<VoxelMoments> m = self.moments(self.keyOf(p));
      if (!m || m->count < params.min_points) continue;
    }
    out.push_back(points[i]);
  }
  return out;
}

// Poses closer than kVoteDistance (rotations scaled by kInformationLength): the same minimum.
bool samePose(const Eigen::Isometry3d& A, const Eigen::Isometry3d& B) {
  return (A.translation() - B.translation()).norm() < kVoteDistance &&
         Eigen::AngleAxisd(A.linear() * B.linear().transpose()).angle() <
             kVoteDistance / kInformationLength;
}

// The sweep one point per voxel: the mean of each voxel of a grid of the sweep alone holding
// min_points or more. `structure`: those whose surfel is not level (levelPlane), as structureOf
// keeps; `all`: every one. Each voxel counts once however many points it holds: a vehicle close
// by holds many points in few voxels, the static scene fewer in many.
struct VoxelMeans {
  PointVector structure, all;
};
VoxelMeans voxelMeansOf(const PointVector& points, const Eigen::Vector3d& up,
                        const GridParams& params) {
  const VoxelGrid self = sweepGrid(points, params);
  VoxelMeans out;
  for (const VoxelMoments& v : self.allVoxels()) {
    if (v.count < params.min_points || !v.mean.allFinite()) continue;
    out.all.push_back(v.mean.cast<float>());
    if (v.has_surfel) {
      const std::optional<Eigen::Vector4d> plane = self.surfelPlaneAt(v.mean);
      if (plane && levelPlane(plane->head<3>(), up)) continue;
    }
    out.structure.push_back(v.mean.cast<float>());
  }
  return out;
}

}  // namespace

Tracker::Tracker(const GridParams& grid, const AlignerParams& aligner, const TrackerParams& tracker)
    : grid_params_(grid),
      aligner_params_(aligner),
      params_(tracker),
      grid_(grid),
      aligner_(aligner) {
  model_.reset(Eigen::Isometry3d::Identity(), Matrix6d::Zero(), Vector6d::Zero(),
               unknownTwistCovariance());
}

ProcessNoise Tracker::processNoise() const {
  ProcessNoise q;
  q.acceleration = params_.acceleration_noise;
  q.lateral_acceleration = params_.lateral_acceleration_noise;
  q.angular_acceleration = params_.angular_acceleration_noise;
  q.acceleration_sigma = params_.acceleration_sigma;
  q.lateral_acceleration_sigma = 0.2 * params_.acceleration_sigma;
  q.acceleration_time = params_.acceleration_time;
  q.angular_velocity_time = params_.angular_velocity_time;
  return q;
}

Matrix6d Tracker::unknownTwistCovariance() const {
  // Unknown motion: any forward speed up to max_speed (the search tries them), turning at up to
  // ~1 rad/s, sideways as the kinematics allow.
  const double lateral =
      params_.lateral_velocity_sigma > 0.0 ? params_.lateral_velocity_sigma : params_.max_speed;
  Vector6d sd;
  sd << 0.3, 0.3, 1.0, std::max(1.0, params_.max_speed), lateral, lateral;
  return sd.cwiseAbs2().asDiagonal();
}

void Tracker::noteDropped(double stamp) {
  if (std::isfinite(stamp) && (!std::isfinite(dropped_stamp_) || stamp > dropped_stamp_))
    dropped_stamp_ = stamp;
}

void Tracker::reset() {
  if (started_) {
    anchor_ = model_.pose();
    continue_at_anchor_ = true;
  }
  grid_.clear();
  started_ = false;
  motion_known_ = false;
  model_.inflateTwist(unknownTwistCovariance());
  jump_pending_ = false;
  earlier_run_ = 0;
  consecutive_failures_ = 0;
  mean_inlier_fraction_ = 0.0;
  mean_residual_rms_ = 0.0;
  endHypotheses();
  ++resets_;
}

void Tracker::clear() {
  reset();
  anchor_ = Eigen::Isometry3d::Identity();
  continue_at_anchor_ = false;
  model_.reset(anchor_, Matrix6d::Zero(), Vector6d::Zero(), unknownTwistCovariance());
  last_stamp_ = last_insert_stamp_ = interval_ = std::numeric_limits<double>::quiet_NaN();
}

void Tracker::resume(VoxelGrid&& grid, const Eigen::Isometry3d& grid_from_cloud) {
  const std::uint64_t resets = resets_;
  clear();
  resets_ = resets;  // a resume is not a reset
  grid_ = std::move(grid);
  started_ = true;
  anchor_ = grid_from_cloud;
  // Where the vehicle is now is known only roughly (it may have moved since the save): a wide
  // search around the saved pose, with the motion unknown.
  Matrix6d pose_cov = Matrix6d::Zero();
  pose_cov.diagonal() << 0.05 * 0.05, 0.05 * 0.05, 0.2 * 0.2, 2.0 * 2.0, 2.0 * 2.0, 0.5 * 0.5;
  model_.reset(grid_from_cloud, pose_cov, Vector6d::Zero(), unknownTwistCovariance());
}

Matrix6d Tracker::hintCovariance(const Eigen::Matrix3d& R, double dt) const {
  // Per component of the motion in the previous sweep's frame: the parameters' σ, or what the
  // hint has been seen to be if noisier (rates: × dt for the motion over the interval).
  Vector6d var;
  var.head<3>().setConstant(params_.odom_angular_velocity_sigma *
                            params_.odom_angular_velocity_sigma);
  var.tail<3>().setConstant(params_.odom_velocity_sigma * params_.odom_velocity_sigma);
  for (int i = 0; i < 6; ++i)
    if (hint_seen_(i)) var(i) = std::max(var(i), hint_noise_(i));
  const Matrix6d B = blockRotation(R);
  return B * (var * dt * dt).asDiagonal() * B.transpose();
}

Vector6d Tracker::bodyRates(const Matrix6d& cov, const Eigen::Matrix3d& R, double dt) {
  const Matrix6d B = blockRotation(R);
  return (B.transpose() * cov * B).diagonal() / (dt * dt);
}

Matrix6d Tracker::weighedAgainstPrediction(const Matrix6d& hint_cov, const Eigen::Matrix3d& R,
                                           const Vector6d& prior) const {
  // Per component of the motion in the previous sweep's frame (`prior`: the prediction's
  // variance there, rates²): where the prediction has been seen to be surer than its covariance
  // says (a vehicle driving straight on: the process noise allows for the turns and the braking it
  // is not doing), the hint's variance is scaled by that ratio, so that the update weighs the two
  // as they have been seen to be, s / (s + σ_hint²), not P / (P + σ_hint²). The motion model's
  // own covariance is not touched.
  Vector6d f = Vector6d::Ones();
  for (int i = 0; i < 6; ++i) {
    if (prediction_seen_(i) && prediction_noise_(i) > 0.0 && prior(i) > prediction_noise_(i) &&
        std::isfinite(prior(i)))
      f(i) = std::min(std::sqrt(prior(i) / prediction_noise_(i)), kMaxHintWeighing);
  }
  const Matrix6d B = blockRotation(R);
  const Matrix6d D = B * f.asDiagonal() * B.transpose();
  return D * hint_cov * D.transpose();
}

void Tracker::learnPredictionNoise(const Eigen::Isometry3d& prediction, const Eigen::Matrix3d& R,
                                   const Vector6d& prior, const Matrix6d& measurement_cov,
                                   double dt) {
  // The motion model's own prediction against where the alignment put the sweep, per component
  // (body frame of the previous sweep, rates), where the alignment is much surer than the
  // prediction says it is; a running mean of the squares over kHintNoiseWindow sweeps (it holds
  // the alignment's error too: the hint's weight errs on the side of the hint's parameters).
  // One sweep moves it by at most a tenth of its value (a sample clipped at 6× the mean square):
  // a single slide or turn entry must not make the prediction look poor for the next minute.
  learnNoise(rateResidual(prediction, R, dt), bodyRates(measurement_cov, R, dt), prior, 6.0,
             &prediction_noise_, &prediction_seen_);
}

Vector6d Tracker::rateResidual(const Eigen::Isometry3d& pose, const Eigen::Matrix3d& R,
                               double dt) const {
  return blockRotation(R.transpose()) * model_.poseInnovation(pose) / dt;
}

void Tracker::applyKinematics() {
  if (!(params_.lateral_velocity_sigma > 0.0)) return;
  Matrix6d cov = Matrix6d::Zero();
  cov.diagonal() << kInf, kInf, kInf, kInf, 0.0, 0.0;
  cov(4, 4) = cov(5, 5) = params_.lateral_velocity_sigma * params_.lateral_velocity_sigma;
  model_.updateTwist(Vector6d::Zero(), cov);
}

double Tracker::gravitySigma() const {
  if (gravity_seen_ < kGravityNoiseMinSweeps) return params_.gravity_sigma;
  return std::max(params_.gravity_sigma, std::sqrt(gravity_noise_));
}

Matrix6d Tracker::measurementCovariance(const AlignResult& a) const {
  return alignmentCovariance(a.information, std::max(a.residual_rms, params_.alignment_min_sigma),
                             params_.alignment_effective_points, params_.alignment_bias,
                             kInformationLength);
}

std::string Tracker::gates(const AlignResult& a, double d2) const {
  std::ostringstream why;
  if (a.num_points == 0 || a.num_associated == 0) {
    why << "no point associated";
  } else if (!(a.inlier_fraction >= params_.min_inlier_fraction)) {  // (and a NaN)
    why << "|I|/N " << a.inlier_fraction << " < min_inlier_fraction "
        << params_.min_inlier_fraction;
  } else if (relative_gate_ && mean_inlier_fraction_ > 0.0 &&
             a.inlier_fraction < params_.min_relative_inlier_fraction * mean_inlier_fraction_) {
    why << "|I|/N " << a.inlier_fraction << " < " << params_.min_relative_inlier_fraction
        << " of the recent " << mean_inlier_fraction_;
  } else if (!(a.residual_rms <= params_.max_residual_rms)) {  // (and a NaN)
    why << "residual RMS " << a.residual_rms << " m > max_residual_rms "
        << params_.max_residual_rms;
  } else if (!(d2 <= params_.innovation_gate)) {
    why << "Mahalanobis distance^2 " << d2 << " from the prediction > innovation_gate "
        << params_.innovation_gate;
  }
  return why.str();
}

Tracker::Candidate Tracker::align(const PointVector& points, const Eigen::Isometry3d& from,
                                  int levels, const std::optional<Eigen::Vector3d>& gravity,
                                  const Matrix6d& /*pose_cov*/) {
  Eigen::Isometry3d init = from;
  if (levels > 0) {
    AlignerParams coarse_params = aligner_params_;
    coarse_params.gate_distance = 0.0;  // the gate is a fine-scale refinement
    Aligner coarse(coarse_params);
    for (int f = 1 << levels; f >= 2; f /= 2) {
      init = coarse.align(grid_.coarsened(f), points, init, gravity).grid_from_cloud;
    }
  }
  Candidate c;
  c.a = aligner_.align(grid_, points, init, gravity);
  c.d2 = model_.poseMahalanobis(c.a.grid_from_cloud, measurementCovariance(c.a));
  c.why = gates(c.a, c.d2);
  c.innovation_only = !c.why.empty() && gates(c.a, 0.0).empty();
  return c;
}

void Tracker::start(const PointVector& points, double stamp,
                    const std::optional<Eigen::Vector3d>& up, SweepResult* out,
                    const std::vector<float>* times) {
  // A new grid at the anchor: the identity at the very first start, else where the vehicle is
  // now by dead reckoning (a reset keeps grid_from_cloud continuous). Level when gravity is
  // known and the grid is new.
  Eigen::Isometry3d T = anchor_;
  if (continue_at_anchor_ && std::isfinite(last_stamp_) && stamp > last_stamp_) {
    model_.predict(std::min(stamp - last_stamp_, kGapHorizon), processNoise());
    T = model_.pose();
  }
  if (!continue_at_anchor_ && up && up->allFinite() && up->norm() > 1e-9) {
    T.linear() = levellingRotation(*up).toRotationMatrix();
  }
  grid_.clear();
  endHypotheses();
  logging_ = params_.start_hypotheses > 1 && !is_alternate_;
  grid_.recenter(T.translation());
  out->inserted = insertLogged(points, T);
  if (out->inserted == 0) {
    out->status = SweepResult::Status::kSkipped;
    out->skip = SweepResult::Skip::kNoPoints;
    out->message = "no finite point inside the volume: the grid was not started";
    return;
  }
  started_ = true;
  motion_known_ = false;
  Vector6d twist = model_.twist();
  if (!continue_at_anchor_) twist.setZero();
  model_.reset(T, Matrix6d::Zero(), twist, unknownTwistCovariance());
  if (!continue_at_anchor_) drift_.setZero();
  // A raw first sweep goes into the map as it is (its motion is not known yet); it is kept until
  // the second sweep measures the motion, and the map is then rebuilt from it deskewed (process).
  seed_pending_ = times != nullptr && times->size() == points.size() && !times->empty();
  if (seed_pending_) {
    seed_points_ = points;
    seed_times_ = *times;
    seed_pose_ = T;
  } else {
    PointVector().swap(seed_points_);
    std::vector<float>().swap(seed_times_);
  }
  last_stamp_ = last_insert_stamp_ = stamp;
  out->status = SweepResult::Status::kStarted;
  out->grid_from_cloud = out->prediction = T;
}

std::size_t Tracker::insertLogged(const PointVector& points, const Eigen::Isometry3d& pose) {
  if (logging_) log_.emplace_back(points, pose);
  return grid_.insert(points, pose);
}

void Tracker::endHypotheses() {
  logging_ = false;
  decltype(log_)().swap(log_);
  alternates_.clear();
  alternate_costs_.clear();
  start_choices_.clear();
  hypothesis_sweeps_left_ = 0;
}

PointVector Tracker::fitPointsOf(const PointVector& points,
                                 const std::optional<Eigen::Vector3d>& up) const {
  const Eigen::Vector3d u = up ? up->normalized() : Eigen::Vector3d::UnitZ();
  VoxelMeans means = voxelMeansOf(points, u, grid_params_);
  return means.structure.size() >= kMinStructurePoints ? std::move(means.structure)
                                                       : std::move(means.all);
}

double Tracker::fitOf(const PointVector& means) const {
  if (means.empty()) return grid_.diagonalSquared();
  return Aligner::costOf(grid_, means, model_.pose()) / static_cast<double>(means.size());
}

void Tracker::rebase(const Eigen::Isometry3d& from, const Eigen::Isometry3d& to) {
  // A rotation about the grid's z only (the grid frame stays level: its z is gravity's up, as
  // the regularizer has it); `from`'s position becomes `to`'s exactly, its tilt stays the
  // hypothesis's own.
  const Eigen::Matrix3d M = to.linear() * from.linear().transpose();
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() =
      Eigen::AngleAxisd(std::atan2(M(1, 0) - M(0, 1), M(0, 0) + M(1, 1)), Eigen::Vector3d::UnitZ())
          .toRotationMatrix();
  T.translation() = to.translation() - T.linear() * from.translation();
  grid_.clear();
  for (auto& [points, at] : log_) {
    at = T * at;
    grid_.recenter(at.translation());
    grid_.insert(points, at);
  }
  model_.transformFrame(T);
  anchor_ = T * anchor_;
  seed_pose_ = T * seed_pose_;
}

SweepResult Tracker::process(const PointVector& points, double stamp,
                             const std::optional<Eigen::Vector3d>& up,
                             const std::optional<Eigen::Isometry3d>& hint,
                             const std::vector<float>* times) {
  // The start hypotheses (TrackerParams::start_hypotheses). The second sweep after a start: the
  // search's pose is followed (and published) as before; its other distinct poses are each
  // followed by a copy of the tracker as it was before this sweep, which takes that pose. Over
  // the next start_hypothesis_sweeps sweeps every hypothesis aligns each sweep to its own map,
  // and each accepted sweep's fit (the mean cost, eq. 5, of its voxel means against the map
  // before it is inserted, plus l² for each of its points where the hypothesis's own earlier
  // sweeps saw through; a rejected sweep costs the most a fit can) is summed. With one sweep in
  // the map its cost cannot tell a speed from its ring-aliased neighbours; a map of two or more
  // sweeps placed at a wrong speed is itself inconsistent, and the next sweeps show it: its
  // surfaces move through space it saw empty (a wrong speed's smeared map can fit as well as the
  // right one's; traffic makes minima of its own, at the speed of a lead vehicle or of oncoming
  // cars, where the static world moves instead). The
  // hypothesis that fits best is kept; if it is not the published one, its map and motion are
  // re-based so that its pose at the last sweep is the one published then (rebase): tf
  // continues, the steps from this sweep's on are the better hypothesis's.
  const bool may_start = params_.start_hypotheses > 1 && !is_alternate_ && logging_ && started_ &&
                         !motion_known_ && alternates_.empty();
  std::optional<Tracker> before;
  if (may_start) before.emplace(*this);
  const double last_stamp = last_stamp_;
  const Matrix6d drift_before = drift_;
  const Eigen::Isometry3d published_before = model_.pose();  // as published for the last sweep
  fit_points_.clear();
  fit_view_.reset();
  SweepResult out = processOne(points, stamp, up, hint, times);
  // While hypotheses are followed, the published covariances include their spread about the
  // published one: the twist is one of theirs, the step one of their steps (their twists' spread
  // over the interval, rotated into the grid frame), which joins the drift as a step's
  // uncertainty does (pose_covariance stays the sum of the steps').
  auto widen = [&]() {
    if (alternates_.empty()) return;
    const double n = static_cast<double>(alternates_.size() + 1);
    const double dt = std::isfinite(last_stamp) ? stamp - last_stamp : 0.0;
    const Matrix6d J = blockRotation(model_.pose().linear());
    Matrix6d step = Matrix6d::Zero();
    for (const Tracker& alt : alternates_) {
      const Vector6d w = alt.model_.twist() - model_.twist();
      out.twist_covariance += w * w.transpose() / n;
      const Vector6d e = J * w * dt;
      step += e * e.transpose() / n;
    }
    if (out.status != SweepResult::Status::kAligned) return;
    out.step_covariance += step;
    drift_ = drift_before + out.step_covariance;
    out.pose_covariance = drift_ + model_.poseCovariance();
  };
  if (may_start) {
    if (out.status == SweepResult::Status::kAligned && motion_known_) {
      for (std::size_t i = 0; i < start_choices_.size(); ++i) {
        Candidate& c = start_choices_[i];
        // The last one takes the copy made before the sweep (a copy is the map's 16 MB slot
        // table and the logged sweeps).
        Tracker alt = i + 1 < start_choices_.size() ? *before : std::move(*before);
        alt.is_alternate_ = true;
        alt.aligner_.setParams(alternateAlignerParams(aligner_params_));
        alt.forced_ = std::move(c);
        const SweepResult r = alt.processOne(points, stamp, up, hint, times);
        alt.forced_.reset();
        // One that converged to where another already is (a raw sweep's re-deskew brings
        // neighbours together) is the same hypothesis.
        bool distinct = r.status == SweepResult::Status::kAligned;
        for (std::size_t k = 0; distinct && k <= alternates_.size(); ++k) {
          const Eigen::Isometry3d& B =
              k == alternates_.size() ? model_.pose() : alternates_[k].model_.pose();
          distinct = !samePose(alt.model_.pose(), B);
        }
        if (distinct) alternates_.push_back(std::move(alt));
      }
    }
    start_choices_.clear();
    if (alternates_.empty()) {
      if (motion_known_) endHypotheses();
    } else {
      alternate_costs_.assign(alternates_.size(), 0.0);
      own_cost_ = 0.0;
      hypothesis_sweeps_left_ = std::max(1, params_.start_hypothesis_sweeps);
      widen();
    }
    return out;
  }
  if (alternates_.empty()) return out;
  if (out.reset || !started_) {
    endHypotheses();
    return out;
  }
  const double worst = 2.0 * grid_.diagonalSquared();  // a rejected sweep: the most a fit can be
  auto cost = [&](const SweepResult& r, double fit) {
    return r.status == SweepResult::Status::kAligned && std::isfinite(fit) ? fit : worst;
  };
  const bool counted =
      out.status == SweepResult::Status::kAligned || out.status == SweepResult::Status::kRejected;
  if (counted) own_cost_ += cost(out, last_fit_);
  std::vector<Eigen::Isometry3d> alternates_before(alternates_.size());
  for (std::size_t i = 0; i < alternates_.size(); ++i) {
    alternates_before[i] = alternates_[i].model_.pose();
    // A sweep without times is the same points for every hypothesis: its voxel means are made
    // once; a raw one is deskewed by each hypothesis's own motion.
    alternates_[i].fit_points_.clear();
    alternates_[i].fit_view_.reset();
    if (times == nullptr) {
      alternates_[i].fit_points_ = fit_points_;
      alternates_[i].fit_view_ = fit_view_;
    }
    const SweepResult r = alternates_[i].processOne(points, stamp, up, hint, times);
    if (r.reset || !alternates_[i].started_) alternate_costs_[i] = kInf;
    if (counted) alternate_costs_[i] += cost(r, alternates_[i].last_fit_);
  }
  widen();
  if (!counted) return out;
  // A hypothesis whose summed fit is worse than the best one's by kHypothesisDrop is not
  // followed further (to be kept it would have to end the window 5 % below the published one):
  // a wrong speed's map is inconsistent from its first window sweep on. When only the published
  // one is left, the window ends; the choice below is the same for those that remain.
  double best_so_far = own_cost_;
  for (const double c : alternate_costs_) best_so_far = std::min(best_so_far, c);
  for (std::size_t i = alternates_.size(); i-- > 0;) {
    if (alternate_costs_[i] > best_so_far * (1.0 + kHypothesisDrop)) {
      alternates_.erase(alternates_.begin() + static_cast<std::ptrdiff_t>(i));
      alternate_costs_.erase(alternate_costs_.begin() + static_cast<std::ptrdiff_t>(i));
      alternates_before.erase(alternates_before.begin() + static_cast<std::ptrdiff_t>(i));
    }
  }
  if (alternates_.empty()) {
    endHypotheses();
    return out;
  }
  // The choice is made on an aligned sweep: a switch replaces the map, and a sweep the gates
  // rejected leaves the map as it was. A window that ends on a rejected sweep waits for the next
  // aligned one (its sweeps counted too).
  // A published hypothesis as far behind as a dropped one is decided against at once: fewer of the
  // window's steps are published from it.
  const bool behind = own_cost_ > best_so_far * (1.0 + kHypothesisDrop);
  if ((--hypothesis_sweeps_left_ > 0 && !behind) || out.status != SweepResult::Status::kAligned)
    return out;
  std::size_t best = alternates_.size();
  double best_cost = own_cost_;
  for (std::size_t i = 0; i < alternates_.size(); ++i) {
    if (alternate_costs_[i] < best_cost * (1.0 - kHypothesisMargin)) {
      best = i;
      best_cost = alternate_costs_[i];
    }
  }
  if (best < alternates_.size()) {
    // Re-based so that its pose at the last sweep is the one published then: this sweep's
    // published step is its own (this sweep's pose was not published yet: tf continues). The
    // drift goes on from the published one: the steps published so far, their uncertainty (with
    // the hypotheses' spread) stays.
    Tracker chosen = std::move(alternates_[best]);
    chosen.rebase(alternates_before[best], published_before);
    chosen.is_alternate_ = false;
    chosen.aligner_.setParams(chosen.aligner_params_);
    chosen.hypothesis_switches_ = hypothesis_switches_ + 1;
    chosen.drift_ = drift_;
    const double followed_speed = model_.twist()(3);
    *this = std::move(chosen);
    out.hypothesis_switched = true;
    std::ostringstream m;
    m << "start hypothesis switched: " << followed_speed << " -> " << model_.twist()(3)
      << " m/s forward, its map re-based to the last published pose";
    out.message = out.message.empty() ? m.str() : out.message + "; " + m.str();
    out.grid_from_cloud = model_.pose();
    out.twist = model_.twist();
    out.pose_covariance = drift_ + model_.poseCovariance();
    out.twist_covariance = model_.twistCovariance();
  }
  endHypotheses();
  return out;
}

SweepResult Tracker::processOne(const PointVector& raw_points, double stamp,
                                const std::optional<Eigen::Vector3d>& up,
                                const std::optional<Eigen::Isometry3d>& hint,
                                const std::vector<float>* times) {
  SweepResult out;
  last_fit_ = std::numeric_limits<double>::quiet_NaN();
  // A raw sweep is deskewed with the predicted twist once the prediction is made (below); until
  // then, and without times, the points are used as they are.
  const bool raw = times != nullptr && !times->empty() && times->size() == raw_points.size();
  const PointVector* use = &raw_points;
  auto finish = [&]() {
    out.grid_from_cloud = model_.pose();
    out.twist = model_.twist();
    out.pose_covariance = drift_ + model_.poseCovariance();
    out.twist_covariance = model_.twistCovariance();
    return out;
  };
  if (!std::isfinite(stamp)) {
    out.skip = SweepResult::Skip::kNonFiniteStamp;
    out.message = "non-finite stamp";
    return finish();
  }
  if (!started_) {
    start(raw_points, stamp, up, &out, times);
    return finish();
  }
  const double dt = stamp - last_stamp_;  // NaN after a resume
  if (dt == 0.0) {
    // The same sweep twice (a republished message): inserting it again would count its points
    // twice.
    out.skip = SweepResult::Skip::kDuplicateStamp;
    out.message = "duplicate stamp: the sweep was not processed";
    return finish();
  }
  if (dt < 0.0) {
    // Earlier than the last sweep: one such stamp is a fault; several in a row that follow each
    // other are a restart (a bag looping, a driver restarted).
    const bool follows =
        earlier_run_ > 0 && stamp > earlier_stamp_ &&
        (params_.max_stamp_gap <= 0.0 || stamp - earlier_stamp_ <= params_.max_stamp_gap);
    earlier_run_ = follows ? earlier_run_ + 1 : 1;
    earlier_stamp_ = stamp;
    if (earlier_run_ >= params_.restart_sweeps) {
      std::ostringstream m;
      m << earlier_run_ << " sweeps in a row stamped before the last one (" << (-dt)
        << " s earlier): restart, grid reset";
      reset();
      last_stamp_ = std::numeric_limits<double>::quiet_NaN();
      out.reset = out.restarted = true;
      start(raw_points, stamp, up, &out, times);
      out.message = m.str();
      return finish();
    }
    std::ostringstream m;
    m << "stamp " << std::fixed << std::setprecision(3) << stamp << " is " << (-dt)
      << " s before the last sweep's: skipped";
    out.skip = SweepResult::Skip::kEarlierStamp;
    out.message = m.str();
    return finish();
  }
  earlier_run_ = 0;
  // The gap of the stream: from the newest sweep dropped unprocessed in between, if any.
  const double dropped = dropped_stamp_;
  dropped_stamp_ = std::numeric_limits<double>::quiet_NaN();
  const double stream_gap = dropped > last_stamp_ && dropped < stamp ? stamp - dropped : dt;
  if (params_.max_stamp_gap > 0.0 && stream_gap > params_.max_stamp_gap) {
    // A forward jump is believed once the next sweep follows it (one absurd stamp must not move
    // the prediction hours ahead and teleport the vehicle).
    const bool confirmed =
        jump_pending_ && stamp > jump_stamp_ && stamp - jump_stamp_ <= params_.max_stamp_gap;
    if (!confirmed) {
      jump_pending_ = true;
      jump_stamp_ = stamp;
      std::ostringstream m;
      m << "stamp jumped forward by " << dt << " s > max_stamp_gap " << params_.max_stamp_gap
        << " s: skipped until the next sweep confirms it";
      out.skip = SweepResult::Skip::kStampJump;
      out.message = m.str();
      return finish();
    }
  }
  if (params_.max_stamp_gap > 0.0 && dt > params_.max_stamp_gap) out.time_gap = dt;
  jump_pending_ = false;
  // The recent |I|/N is the overlap of a sweep with the map one sweep interval on: after a gap in
  // the stream (sweeps dropped, a time gap) the vehicle has moved on from where the map ends, and
  // only the absolute gates and the prediction's hold. (After a rejected sweep the gate stays: a
  // run of sweeps from elsewhere must not get in one by one.)
  relative_gate_ = std::isfinite(interval_) && dt <= 1.5 * interval_;

  // ---- prediction ----
  const MotionModel before = model_;
  const Eigen::Isometry3d previous = model_.pose();
  const double dt_pred = std::isfinite(dt) ? std::min(dt, kGapHorizon) : 0.0;
  const bool hint_ok = hint && hint->matrix().allFinite() && dt_pred > 0.0;
  // The constant-velocity prediction, its process noise scaled by `scale`, and the hint.
  Eigen::Isometry3d motion_prediction = previous;
  Vector6d prior_rates = Vector6d::Zero();
  auto scaled = [&](double scale) {
    ProcessNoise q = processNoise();
    q.acceleration *= scale;
    q.lateral_acceleration *= scale;
    q.angular_acceleration *= scale;
    q.acceleration_sigma *= scale;
    q.lateral_acceleration_sigma *= scale;
    return q;
  };
  auto predict = [&](double scale) {
    model_ = before;
    model_.predict(dt_pred, scaled(scale));
    applyKinematics();
    motion_prediction = model_.pose();
    out.hint_refused = false;
    if (!hint_ok) return;
    // The hint predicts the pose: previous · hint, with the covariance of its motion over the
    // interval (body frame of the previous sweep, rotated into the grid frame).
    hint_pose_ = previous * *hint;
    // While the motion is unknown (a start, a reset) the hint's noise is not known either: it is
    // taken kUnknownHintScale times noisier than the parameters say (and is one of the search's
    // hypotheses besides).
    const double unknown = motion_known_ ? 1.0 : kUnknownHintScale * kUnknownHintScale;
    Matrix6d cov = unknown * hintCovariance(previous.linear(), dt_pred);
    prior_rates = bodyRates(model_.poseCovariance(), previous.linear(), dt_pred);
    // Weighed against the prediction as it has been seen to do, except at a maneuver (the
    // prediction is then known to be poor).
    if (motion_known_ && scale <= 1.0)
      cov = weighedAgainstPrediction(cov, previous.linear(), prior_rates);
    // Refused only when even a maneuver (the prediction with maneuver_factor) cannot explain it:
    // a hint is most informative exactly when the vehicle does what the prediction did not expect.
    bool consistent = model_.updatePose(hint_pose_, cov, false) <= params_.innovation_gate;
    if (!consistent && params_.maneuver_factor > scale) {
      MotionModel wide = before;
      wide.predict(dt_pred, scaled(params_.maneuver_factor));
      consistent = wide.updatePose(hint_pose_, cov, false) <= params_.innovation_gate;
    }
    if (consistent) {
      model_.updatePose(hint_pose_, cov);
    } else {
      out.hint_refused = true;
    }
  };
  predict(1.0);
  out.prediction = model_.pose();
  // A raw sweep: every point moved to the stamp's instant with the predicted twist (the motion
  // model's law, core/deskew.hpp).
  if (raw) {
    deskewed_ = raw_points;
    out.deskewed = deskew(&deskewed_, *times, model_.twist());
    if (out.deskewed) use = &deskewed_;
  }
  // The points aligned (GridParams::free_space_hold_sweeps): while something that moved into free
  // space is held out of the map, the points where something moved in at the prediction
  // (VoxelGrid::movedInAtLocal: in a held voxel's column, or outside the map where the last sweeps
  // saw through) are not aligned. In a voxel without surfel a point costs l² at most (eq. 2), but
  // near a voxel boundary it crosses into its neighbours as the pose moves: a crowd of them drags
  // the alignment. Every point is inserted.
  // The test is a few lookups a point (2 ms for a 124k-point sweep), and a fine alignment selects
  // max_alignment_points of the static points: then only a sample of kStaticSampleFactor times
  // as many is tested (Aligner::sampleOf), and the alignment selects from its static points.
  // Every point is tested when all of them are looked at: a start hypothesis's fit (its voxel
  // means, its fraction moved in) and a wide search (structureOf).
  auto staticOf = [&](const PointVector& pts, bool all, PointVector* sample,
                      PointVector* kept) -> const PointVector& {
    if (!grid_.anyHeld()) return pts;
    const PointVector* from = &pts;
    if (!all) {
      aligner_.sampleOf(pts, kStaticSampleFactor, sample);
      from = sample;
    }
    const Eigen::Matrix3f Rp = out.prediction.linear().cast<float>();
    const Eigen::Vector3f tp = (out.prediction.translation() - grid_.localOrigin()).cast<float>();
    kept->clear();
    kept->reserve(from->size());
    for (const Eigen::Vector3f& p : *from) {
      if (!grid_.movedInAtLocal(Rp * p + tp)) kept->push_back(p);
    }
    return *kept;
  };
  PointVector sample, static_sample, static_all, static_again;
  // A start hypothesis's fit is made for this sweep (below, once aligned).
  const bool judged = is_alternate_ || !alternates_.empty();
  bool every_point = judged || !grid_.anyHeld();
  // `fine`: what a fine alignment aligns (the static sample, or every static point); allPoints():
  // every static point.
  const PointVector* fine = &staticOf(*use, every_point, &sample, &static_sample);
  out.moved_in_tested = every_point ? use->size() : sample.size();
  out.moved_in = out.moved_in_tested - fine->size();
  auto allPoints = [&]() -> const PointVector& {
    if (!every_point) {
      fine = &staticOf(*use, true, &sample, &static_all);
      every_point = true;
      out.moved_in_tested = use->size();
      out.moved_in = use->size() - fine->size();
    }
    return *fine;
  };

  // ---- gravity, as untrusted as the rest ----
  std::optional<Eigen::Vector3d> gravity;
  if (up && up->allFinite() && up->norm() > 1e-9) {
    const double angle =
        std::acos(std::clamp((out.prediction.linear() * up->normalized()).z(), -1.0, 1.0));
    if (angle <= params_.max_gravity_angle) {
      gravity = up;
    } else {
      out.gravity_refused = true;
    }
  }

  // An alignment that fails only the innovation gate. If it is itself sure that the prediction
  // is wrong (the innovation is significant against the alignment's own covariance: a turn
  // begun, a hard brake, seen by well-constrained geometry), it is judged again against the
  // prediction with the process noise × maneuver_factor (the accelerations a vehicle can do at
  // most). If it is not (a slide along a weakly constrained direction), it is down-weighted along
  // the innovation: R + c·ννᵀ with c such that the distance is the gate's
  // (νᵀ(S + cννᵀ)⁻¹ν = d²/(1 + c·d²)), the other directions kept. Returns true when accepted.
  // R_added: what the down-weighting (below) added to measurementCovariance.
  Matrix6d R = Matrix6d::Zero(), R_added = Matrix6d::Zero();
  auto resolve = [&](Candidate* c) {
    R = measurementCovariance(c->a);
    R_added.setZero();
    if (c->why.empty()) return true;
    if (!c->innovation_only) return false;
    const Vector6d nu = model_.poseInnovation(c->a.grid_from_cloud);
    const bool sure = nu.dot(R.ldlt().solve(nu)) > params_.innovation_gate;
    if (sure) {
      if (params_.maneuver_factor <= 1.0) return false;
      predict(params_.maneuver_factor);
      const double d2 = model_.poseMahalanobis(c->a.grid_from_cloud, R);
      if (d2 > params_.innovation_gate) {
        predict(1.0);
        return false;
      }
      c->d2 = d2;
      out.maneuver = true;
    } else {
      const double d2 = c->d2, g = params_.innovation_gate;
      R_added = ((d2 - g) / (g * d2)) * nu * nu.transpose();
      R += R_added;
      c->d2 = g;
      out.down_weighted = true;
    }
    c->why.clear();
    return true;
  };

  // ---- search: as wide as the prediction's uncertainty ----
  const Matrix6d P = model_.poseCovariance();
  const double sigma =
      std::max(model_.positionSigma(), kInformationLength * model_.rotationSigma());
  bool wide = !motion_known_ || sigma > params_.fine_search_sigma;
  Candidate best;
  if (!wide) {
    best = align(*fine, out.prediction, 0, gravity, P);
    out.hypotheses = 1;
    // The two turned starts below: each is aligned from its start and the lowest cost (eq. 5, on
    // every 10th point of the sweep or every point of the static sample, of that order) is kept
    // if it is below best's by kTurnEndedMargin. best's cost is computed once. The up axis: the
    // gravity direction in the grid at best's pose, or the grid's z.
    const std::size_t tenth = every_point ? 10 : 1;
    const auto costOf = [&](const Candidate& c) {
      return Aligner::costOf(grid_, *fine, c.a.grid_from_cloud, tenth);
    };
    std::optional<double> best_cost;
    const auto upAxis = [&]() -> Eigen::Vector3d {
      return gravity ? Eigen::Vector3d(best.a.grid_from_cloud.linear() * gravity->normalized())
                     : Eigen::Vector3d::UnitZ();
    };
    const auto keepLowest = [&](const std::vector<Eigen::Isometry3d>& starts) {
      if (!best_cost) best_cost = costOf(best);
      std::optional<Candidate> kept;
      double kept_cost = (1.0 - kTurnEndedMargin) * *best_cost;
      for (const Eigen::Isometry3d& T : starts) {
        Candidate c = align(*fine, T, 0, gravity, P);
        ++out.hypotheses;
        if (!c.why.empty()) continue;
        const double cost = costOf(c);
        if (cost < kept_cost) {
          kept_cost = cost;
          kept = std::move(c);
        }
      }
      if (!kept) return false;
      best = std::move(*kept);
      best_cost = kept_cost;
      return true;
    };
    // A turn in a scene that hardly constrains the rotation about the up axis (an open stretch):
    // the alignment stays where the prediction put it, and if the turn has ended it goes on
    // turning. The prediction with the turn ended (ω = 0) is aligned too.
    if (std::abs(before.twist()(2)) > kTurningRate && best.why.empty()) {
      Vector6d axis = Vector6d::Zero();
      axis.head<3>() = upAxis();
      if (informationRatio(best.a.information, axis) < kWeakTurnRatio) {
        MotionModel ended = before;
        Matrix6d c = Matrix6d::Zero();
        c.diagonal() << 1e-12, 1e-12, 1e-12, kInf, kInf, kInf;
        ended.updateTwist(Vector6d::Zero(), c);
        ended.predict(dt_pred, processNoise());
        out.turn_ended = keepLowest({ended.pose()});
      }
    }
    wide = !resolve(&best);  // the first try failed: look wider
    // A turn begun (or its rate changed) faster than the process noise allows, in a scene that
    // holds the rotation about the up axis loosely: the alignment stays near the prediction's
    // heading, runs out of iterations, and its residual rises above the recent sweeps'. Aligned
    // again from the prediction turned about the up axis by ± turn_search_rate · Δt.
    if (!wide && params_.turn_search_rate > 0.0 && !best.a.converged && mean_residual_rms_ > 0.0 &&
        best.a.residual_rms > kResidualRise * mean_residual_rms_ && std::isfinite(dt_pred) &&
        dt_pred > 0.0) {
      const Eigen::Vector3d u = upAxis();
      std::vector<Eigen::Isometry3d> starts;
      for (const double sign : {-1.0, 1.0}) {
        Eigen::Isometry3d T = out.prediction;
        T.linear() =
            Eigen::AngleAxisd(sign * params_.turn_search_rate * dt_pred, u).toRotationMatrix() *
            T.linear();
        starts.push_back(T);
      }
      if (keepLowest(starts)) {
        out.turn_changed = true;
        wide = !resolve(&best);
      }
    }
  }
  if (wide && forced_) {
    // A start hypothesis followed beside the published one (process): the search's pose it was
    // made from.
    out.wide_search = true;
    best = *forced_;
    resolve(&best);
  } else if (wide) {
    out.wide_search = true;
    const PointVector& points = allPoints();
    int levels = 0;
    if (params_.coarse_levels > 0) {
      const double need = std::max(3.0 * sigma, 2.0 * grid_.voxelSize()) / grid_.voxelSize();
      levels = std::clamp(static_cast<int>(std::ceil(std::log2(need))), 1, params_.coarse_levels);
    }
    std::vector<Eigen::Isometry3d> starts = {out.prediction};
    if (!motion_known_ && hint_ok) starts.push_back(previous * *hint);
    if (!motion_known_ && std::isfinite(dt) && dt > 0.0) {
      // The speed is unknown: forward speeds along the cloud's x axis (a vehicle drives forward).
      for (double v = 0.0; v <= params_.max_speed + 1e-9; v += kSpeedStep) {
        Eigen::Isometry3d T = previous;
        T.translation() += previous.linear() * Eigen::Vector3d(v * dt_pred, 0.0, 0.0);
        // (Not the prediction again: with the motion unknown it is the previous pose, v = 0, and
        // its second alignment would be a second vote for the same minimum.)
        if ((T.translation() - out.prediction.translation()).norm() < 1e-6 &&
            Eigen::AngleAxisd(T.linear() * out.prediction.linear().transpose()).angle() < 1e-9)
          continue;
        starts.push_back(T);
      }
    } else if (std::isfinite(dt)) {
      starts.push_back(previous);  // the vehicle stopped
      if (params_.angular_velocity_time > 0.0) {
        // The turn went on: the prediction without the angular velocity's reversion to 0 (over
        // a gap the two part by metres).
        MotionModel turning = before;
        ProcessNoise q = processNoise();
        q.angular_velocity_time = 0.0;
        turning.predict(dt_pred, q);
        const Eigen::Isometry3d& T = turning.pose();
        if ((T.translation() - out.prediction.translation()).norm() +
                kInformationLength *
                    Eigen::AngleAxisd(T.linear() * out.prediction.linear().transpose()).angle() >
            0.5 * grid_.voxelSize()) {
          starts.push_back(T);
        }
      }
    }
    std::vector<Candidate> candidates;
    if (best.a.num_points > 0) {
      candidates.push_back(best);
    } else if (levels > 0) {
      // Fine from the prediction as well: where it is right to within a voxel, the coarse
      // levels can only lose it.
      candidates.push_back(align(points, out.prediction, 0, gravity, P));
      ++out.hypotheses;
    }
    for (std::size_t i = 0; i < starts.size(); ++i) {
      candidates.push_back(align(points, starts[i], i == 0 ? levels : 0, gravity, P));
    }
    out.hypotheses += static_cast<int>(starts.size());
    // The choice: among the candidates passing the gates, the lowest cost (eq. 5) of the sweep's
    // structure points (structureOf: not the lower cost of all points, which prefers "no motion"
    // on a young map); without structure (open ground), the one closest to the prediction.
    const std::size_t stride =
        aligner_params_.max_alignment_points == 0
            ? 1  // 0 = all points
            : std::max<std::size_t>(1, points.size() / (2 * aligner_params_.max_alignment_points));
    const PointVector structure = structureOf(
        points, gravity ? gravity->normalized() : Eigen::Vector3d::UnitZ(), grid_params_, stride);
    const bool by_structure = structure.size() >= kMinStructurePoints;
    std::vector<double> score(candidates.size());
    for (std::size_t i = 0; i < candidates.size(); ++i) {
      score[i] = by_structure ? Aligner::costOf(grid_, structure, candidates[i].a.grid_from_cloud)
                              : candidates[i].d2;
    }
    // While the speed is unknown, the starts spread over every speed: the pose most of them
    // converge to is the static world's (the widest basin); a mover keeping pace, or one closing
    // in, makes a minimum of its own that few starts reach. Its votes: the candidates passing the
    // gates within kVoteDistance of it.
    std::vector<int> votes(candidates.size(), 0);
    if (!motion_known_) {
      for (std::size_t i = 0; i < candidates.size(); ++i) {
        if (!candidates[i].why.empty()) continue;
        for (std::size_t j = 0; j < candidates.size(); ++j) {
          if (!candidates[j].why.empty()) continue;
          if (samePose(candidates[i].a.grid_from_cloud, candidates[j].a.grid_from_cloud))
            ++votes[i];
        }
      }
    }
    std::size_t pick = 0;
    for (std::size_t i = 1; i < candidates.size(); ++i) {
      const bool pass = candidates[i].why.empty(), pick_pass = candidates[pick].why.empty();
      if ((pass && !pick_pass) ||
          (pass == pick_pass &&
           (votes[i] > votes[pick] || (votes[i] == votes[pick] && score[i] < score[pick]))))
        pick = i;
    }
    if (by_structure) {
      // Costs within kStructureTie of the lowest cannot tell the candidates apart (a tunnel, a
      // facade without ends): the one nearest to the hint's pose (motion unknown) or to the
      // prediction is kept.
      const Eigen::Isometry3d ref = !motion_known_ && hint_ok ? previous * *hint : out.prediction;
      auto distance = [&](const Eigen::Isometry3d& T) {
        return (T.translation() - ref.translation()).norm() +
               kInformationLength *
                   Eigen::AngleAxisd(T.linear() * ref.linear().transpose()).angle();
      };
      const std::size_t lowest = pick;
      for (std::size_t i = 0; i < candidates.size(); ++i) {
        if (candidates[i].why.empty() != candidates[lowest].why.empty()) continue;
        if (votes[i] < votes[lowest]) continue;
        if (score[i] > score[lowest] * (1.0 + kStructureTie)) continue;
        if (distance(candidates[i].a.grid_from_cloud) <
            distance(candidates[pick].a.grid_from_cloud))
          pick = i;
      }
    }
    // The other distinct poses passing the gates, best first: the start hypotheses (process).
    start_choices_.clear();
    if (!motion_known_ && logging_ && !is_alternate_ && params_.start_hypotheses > 1 &&
        candidates[pick].why.empty()) {
      std::vector<std::size_t> order;
      for (std::size_t i = 0; i < candidates.size(); ++i)
        if (candidates[i].why.empty()) order.push_back(i);
      std::stable_sort(order.begin(), order.end(),
                       [&](std::size_t i, std::size_t j) { return score[i] < score[j]; });
      std::vector<std::size_t> kept = {pick};
      for (std::size_t i : order) {
        if (static_cast<int>(kept.size()) >= params_.start_hypotheses) break;
        bool distinct = true;
        for (std::size_t k : kept)
          if (samePose(candidates[i].a.grid_from_cloud, candidates[k].a.grid_from_cloud))
            distinct = false;
        if (!distinct) continue;
        kept.push_back(i);
        start_choices_.push_back(candidates[i]);
      }
    }
    best = candidates[pick];
    resolve(&best);
  }
  out.alignment = best.a;
  out.mahalanobis2 = best.d2;
  if (best.why.empty()) {
    // Degenerate directions: the geometry constrains them weakly (information, in (Lω, τ) with
    // L = kInformationLength, below kDegenerateRatio of the best-constrained direction's) and
    // the posterior takes them mostly from the prediction.
    Vector6d s;
    s << kInformationLength, kInformationLength, kInformationLength, 1.0, 1.0, 1.0;
    for (const Vector6d& v : weakDirections(best.a.information, kDegenerateRatio)) {
      const Vector6d u = s.cwiseInverse().cwiseProduct(v);  // in (ω, τ)
      if (u.dot(R * u) > u.dot(P * u)) out.weak_directions.push_back(v);
    }
    const bool was_known = motion_known_;
    // A second alignment of this sweep (deskewed again) replaces the first: judged on its own
    // covariance.
    auto adopt = [&](Candidate again) {
      again.a.iterations += best.a.iterations;
      best = std::move(again);
      R = measurementCovariance(best.a);
      R_added.setZero();
      out.alignment = best.a;
      out.mahalanobis2 = best.d2;
      out.down_weighted = false;
    };
    if (out.deskewed && params_.redeskew) {
      // The motion this alignment says, over the sweep: the points deskewed again with it and
      // aligned once more from the result (what is fused and inserted).
      MotionModel trial = model_;
      trial.updatePose(best.a.grid_from_cloud, R);
      PointVector first = deskewed_;  // as aligned: kept unless the second pass is better
      deskewed_ = raw_points;
      bool kept = false;
      if (deskew(&deskewed_, *times, trial.twist())) {
        PointVector again_sample;
        Candidate again = align(staticOf(deskewed_, every_point, &again_sample, &static_again),
                                best.a.grid_from_cloud, 0, gravity, P);
        if (again.why.empty()) {
          adopt(std::move(again));
          out.redeskewed = true;
          kept = true;
        }
      }
      if (!kept) deskewed_ = std::move(first);
    }
    if (seed_pending_ && !was_known && out.deskewed && std::isfinite(dt)) {
      // The first raw sweep is in the map smeared along the path (up to the distance driven in a
      // spin). Now that this sweep measures the motion: the map rebuilt from the first sweep
      // deskewed with it, this sweep deskewed again and aligned to that map; twice, since the
      // first motion was measured against the smeared map. A pass whose alignment is not
      // accepted ends it, with the map of the last accepted pass (or the smeared one).
      VoxelGrid fallback = grid_;  // the map of the last accepted pass (the smeared one first)
      bool current_accepted = false;
      PointVector candidate_seed, kept_seed;  // the seed of the pass tried, of the last accepted
      for (int pass = 0; pass < 2; ++pass) {
        MotionModel trial = model_;
        trial.updatePose(best.a.grid_from_cloud, R);
        PointVector seed = seed_points_, again_points = raw_points;
        if (!deskew(&seed, seed_times_, trial.twist()) ||
            !deskew(&again_points, *times, trial.twist()))
          break;
        if (current_accepted) fallback = grid_;
        current_accepted = false;
        grid_.clear();
        grid_.recenter(seed_pose_.translation());
        grid_.insert(seed, seed_pose_);
        if (logging_ && !log_.empty()) candidate_seed = seed;
        Candidate again = align(again_points, best.a.grid_from_cloud, 0, gravity, P);
        if (!again.why.empty()) break;
        adopt(std::move(again));
        deskewed_ = std::move(again_points);
        out.reseeded = true;
        current_accepted = true;
        kept_seed = std::move(candidate_seed);
      }
      if (!current_accepted) grid_ = std::move(fallback);
      if (out.reseeded && logging_ && !log_.empty()) log_.front().first = std::move(kept_seed);
    }
    seed_pending_ = false;
    PointVector().swap(seed_points_);
    std::vector<float>().swap(seed_times_);
    // The published uncertainty: the pose fused instead with the alignment's covariance as its
    // residuals measure it (R above is deliberately wider: an alignment's error persists over
    // sweeps, and a filter taking it as white noise would let it into the velocity). Whatever R
    // gained above its own measurementCovariance (a slide down-weighted along its innovation)
    // is kept.
    const Matrix6d measured =
        measuredAlignmentCovariance(best.a.information, best.a.residual_scatter,
                                    params_.covariance_scale, params_.covariance_bias,
                                    best.a.regularized ? aligner_params_.pitch_roll_weight : 0.0,
                                    gravitySigma(), kInformationLength) +
        R_added;
    MotionModel reported = model_;
    reported.updatePose(best.a.grid_from_cloud, measured);
    const Matrix6d reported_covariance = reported.poseCovariance();
    out.gravity_sigma = gravitySigma();
    model_.updatePose(best.a.grid_from_cloud, R);
    // On an ordinary sweep the pose and the turn rate are the measured covariance's (the pose
    // inserted and published as its residuals say it is known: the tilt of a well-seen ground is
    // not pulled towards the prediction; the turn rate follows a turn at once); the linear
    // velocity and acceleration keep the wide R's slower update: they carry the dead reckoning
    // through weakly constrained stretches, where one sweep's error must not become the speed.
    // At a start, a maneuver, a slide or a wide search the filter's own update stands.
    const bool ordinary = was_known && !out.maneuver && !out.down_weighted && !out.wide_search;
    if (params_.measured_pose && ordinary) model_.takePoseAndAngularVelocity(reported);
    // The gravity direction's noise as seen: the tilt of its up in the posterior grid frame,
    // scaled back by the share 1 − k the regularizer left to the geometry (k = g / (λ + g), λ the
    // information about the tilt axes; it then measures σ_g² plus the geometry's own tilt
    // variance); a running mean of the squares over ordinary sweeps.
    if (gravity && best.a.regularized && ordinary) {
      const Eigen::Vector3d up_grid = model_.pose().linear() * gravity->normalized();
      const double g =
          aligner_params_.pitch_roll_weight / (2.0 * kInformationLength * kInformationLength);
      const double l = 0.5 * (best.a.information(0, 0) + best.a.information(1, 1));
      const double share = l / (l + g);
      if (share > 0.0) {
        const double r2 =
            0.5 * (up_grid.x() * up_grid.x() + up_grid.y() * up_grid.y()) / (share * share);
        const double a = 1.0 / kHintNoiseWindow;
        gravity_noise_ = gravity_seen_ > 0 ? (1.0 - a) * gravity_noise_ + a * r2 : r2;
        ++gravity_seen_;
      }
    }
    if (std::isfinite(dt)) motion_known_ = true;
    if (out.time_gap > 0.0) {
      // The motion over a gap is its average over seconds, not the motion now: the next sweep
      // searches as widely as that leaves it uncertain.
      model_.inflateTwist(unknownTwistCovariance());
    }
    // The prediction's error as seen so far (the hint is weighed against it), on ordinary sweeps.
    if (hint_ok && ordinary)
      learnPredictionNoise(motion_prediction, previous.linear(), prior_rates, measured, dt_pred);
    // The hint's noise as seen so far: its disagreement with where the alignment put the sweep,
    // per component (body frame of the previous sweep), where the alignment is much surer than
    // the hint (so that the posterior is the alignment's, not the hint's own); a running mean of
    // the squares, on ordinary sweeps only (not at a maneuver or after a slide).
    if (hint_ok && ordinary) {
      learnNoise(rateResidual(hint_pose_, previous.linear(), dt_pred),
                 bodyRates(R, previous.linear(), dt_pred),
                 hintCovariance(Eigen::Matrix3d::Identity(), 1.0).diagonal(), kInf, &hint_noise_,
                 &hint_seen_);
    }
    out.status = SweepResult::Status::kAligned;
    consecutive_failures_ = 0;
    ++aligned_;
    if (std::isfinite(dt) && dt == stamp - last_insert_stamp_ &&
        (params_.max_stamp_gap <= 0.0 || dt <= params_.max_stamp_gap)) {
      interval_ = std::isfinite(interval_) ? std::min(0.9 * interval_ + 0.1 * dt, dt) : dt;
    }
    last_insert_stamp_ = stamp;
    // Running means over accepted sweeps (weight 0.1); a non-finite figure is not averaged in, so
    // that it cannot switch the rules that compare against them off until a reset.
    if (std::isfinite(best.a.inlier_fraction)) {
      mean_inlier_fraction_ = mean_inlier_fraction_ > 0.0
                                  ? 0.9 * mean_inlier_fraction_ + 0.1 * best.a.inlier_fraction
                                  : best.a.inlier_fraction;
    }
    if (std::isfinite(best.a.residual_rms)) {
      mean_residual_rms_ = mean_residual_rms_ > 0.0
                               ? 0.9 * mean_residual_rms_ + 0.1 * best.a.residual_rms
                               : best.a.residual_rms;
    }
    if (judged) {
      if (fit_points_.empty()) fit_points_ = fitPointsOf(allPoints(), gravity);
      // A point where this hypothesis's own earlier sweeps saw through (moved in, at its
      // prediction) costs what one without a surfel does (l², eq. 2): at a wrong speed the static
      // world moves through space its map saw empty, at the right one only what really moves.
      const double moved = out.moved_in_tested == 0 ? 0.0
                                                    : static_cast<double>(out.moved_in) /
                                                          static_cast<double>(out.moved_in_tested);
      // And where the map holds a surface this sweep sees through (kSeenThroughMapWeight). (Not
      // on the search's sweep, whose fit no hypothesis counts: forced_.)
      double seen_through = 0.0;
      if (!forced_) {
        if (!fit_view_) fit_view_.emplace().build(*use);
        seen_through = grid_.seenThroughVoxels(*fit_view_, model_.pose(),
                                               static_cast<std::uint32_t>(grid_params_.min_points));
      }
      last_fit_ = fitOf(fit_points_) +
                  grid_.diagonalSquared() * (moved + kSeenThroughMapWeight * seen_through);
    }
    grid_.recenter(model_.pose().translation());
    out.inserted = insertLogged(*use, model_.pose());
    // The map now holds this sweep at this pose: the next one is predicted from it. Its
    // uncertainty joins the drift of the pose against the world.
    out.step_covariance = reported_covariance;
    drift_ += out.step_covariance;
    model_.anchorPose();
  } else {
    // Quality gate: the map is not touched; the pose is the prediction (dead reckoning).
    out.status = SweepResult::Status::kRejected;
    out.message = best.why;
    ++rejected_;
    if (++consecutive_failures_ >= params_.max_consecutive_failures) {
      reset();
      out.reset = true;
      out.message +=
          "; too many consecutive failures: the grid is rebuilt from the next sweep at "
          "the dead-reckoned pose";
    }
  }
  if (out.time_gap > 0.0) {
    std::ostringstream m;
    m << "predicted over a gap of " << out.time_gap << " s" << (out.message.empty() ? "" : "; ")
      << out.message;
    out.message = m.str();
  }
  last_stamp_ = stamp;
  return finish();
}

}  // namespace ll3d_aligner
