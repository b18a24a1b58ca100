// The per-sweep pipeline shared by the nodelet and the offline tools: the motion model's
// prediction, a search as wide as its uncertainty, the alignment fused as a measurement, the
// gates, insertion into the bounded grid, recovery without a jump, and untrusted stamps and
// gravity. ROS-free.
#pragma once

#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "ll3d_aligner/core/aligner.hpp"
#include "ll3d_aligner/core/motion_model.hpp"

namespace ll3d_aligner {

/// Parameters of the per-sweep pipeline (docs/design.md explains each mechanism).
struct TrackerParams {
  // ---- motion model (MotionModel; cloud frame axes: x forward, REP-103) ----
  /// σ of the acceleration along the cloud's x axis between two sweeps beyond the state's own
  /// (the motion model carries a linear acceleration: braking, speeding up) [m/s²].
  double acceleration_noise = 0.5;
  /// That acceleration: stationary σ along x (0.2 of it along y and z) [m/s²] ...
  double acceleration_sigma = 0.0;
  /// ... and how long it persists (a first-order Gauss–Markov process) [s].
  double acceleration_time = 3.0;
  /// The angular velocity reverts to 0 with this correlation time (a vehicle drives straight
  /// unless it is turning) [s]; 0 = constant angular velocity.
  double angular_velocity_time = 2.0;
  /// σ of the acceleration along y and z [m/s²].
  double lateral_acceleration_noise = 0.5;
  /// σ of the angular acceleration [rad/s²].
  double angular_acceleration_noise = 0.5;
  /// Vehicle kinematics: the cloud frame's velocity along y and z is 0 within this σ (a car
  /// does not move sideways; a sensor ahead of the rear axle moves sideways by ω·lever arm in a
  /// turn) [m/s]. 0 disables it (a sensor not mounted x forward, a holonomic robot).
  double lateral_velocity_sigma = 0.5;
  /// The fastest the vehicle may be driving when the motion is unknown (a start, a reset): the
  /// search tries forward speeds from 0 to this [m/s].
  double max_speed = 30.0;
  // ---- the alignment as a measurement (alignmentCovariance) ----
  /// n: effectively independent points of an alignment [count].
  double alignment_effective_points = 100.0;
  /// b: the bias of an alignment along a direction of unit curvature (what the cost's
  /// discreteness, moving objects and vegetation pull a result by) [m].
  double alignment_bias = 0.0007;
  /// σ floor of the points' residual [m] (the measured RMS is used above it).
  double alignment_min_sigma = 0.01;
  // ---- the published covariance (measuredAlignmentCovariance) ----
  /// k: the residuals' sandwich covariance × this (neighbouring surfels share the map's error,
  /// the sandwich takes them as independent) [dimensionless].
  double covariance_scale = 4.0;
  /// b: its floor along a direction of unit curvature (where the residuals show nothing) [m].
  double covariance_bias = 0.0001;
  /// σ_g: the noise of the gravity direction (gravity_frame's z) about each tilt axis, at least
  /// (raised to the noise as seen, Tracker::gravitySigma) [rad] (0.02°: a survey-grade GNSS/INS,
  /// as the built-in drives simulate; a low-cost one 0.05°, an IMU's gravity alone ~0.5°).
  double gravity_sigma = 0.00035;
  // ---- an odometry hint (a measurement of the twist, never adopted as it is) ----
  double odom_velocity_sigma = 0.3;           ///< σ of the hint's velocity [m/s]
  double odom_angular_velocity_sigma = 0.02;  ///< σ of the hint's angular velocity [rad/s]
  // ---- search ----
  /// Above this σ of the predicted position [m] (or its rotation's equivalent at 10 m) the
  /// sweep is aligned coarse-to-fine, below it from the prediction alone.
  double fine_search_sigma = 0.15;
  /// Coarse-to-fine: at most this many levels (grids coarsened by 2, 4, ..., 2^L).
  int coarse_levels = 3;
  /// A fine alignment that did not converge with its residual RMS risen over the recent sweeps'
  /// (a turn begun or its rate changed faster than the process noise allows) is aligned again
  /// from the prediction turned about the up axis by ± this × Δt, and the lower cost (eq. 5)
  /// kept [rad/s] (0 = off).
  double turn_search_rate = 0.25;
  // ---- gates ----
  /// Reject an alignment whose squared Mahalanobis distance from the prediction exceeds this
  /// (χ², 6 degrees of freedom: 30 is p ≈ 4·10⁻⁵) [-].
  double innovation_gate = 30.0;
  /// An alignment that fails only the innovation gate is judged again against the prediction
  /// with the process noise × this (a maneuver: a turn begun, hard braking) [-] (1 = off).
  double maneuver_factor = 8.0;
  /// Reject a sweep with |I|/N below this [-].
  double min_inlier_fraction = 0.3;
  /// Reject a sweep whose |I|/N falls below this fraction of the recent sweeps' [-].
  double min_relative_inlier_fraction = 0.7;
  /// Reject a sweep whose associated points lie farther than this from their surfels, RMS [m].
  double max_residual_rms = 0.15;
  /// Refuse a gravity direction more than this from the grid's up at the predicted pose [rad];
  /// the sweep is then aligned without the regularizer.
  double max_gravity_angle = 0.5236;
  // ---- recovery and stamps ----
  /// After this many consecutive rejected sweeps the grid is rebuilt from the next sweep, at the
  /// dead-reckoned pose (grid_from_cloud stays continuous) [count].
  int max_consecutive_failures = 10;
  /// A forward stamp gap longer than this [s] is believed only when the next sweep follows it
  /// (the first sweep after it is skipped); a shorter one is predicted over.
  double max_stamp_gap = 1.0;
  /// Sweeps stamped earlier than the last one are skipped; this many in a row that follow each
  /// other (a bag looping, a restarted driver) restart the grid [count].
  int restart_sweeps = 3;
  /// A raw sweep deskewed with the predicted twist is deskewed again with the motion its
  /// alignment gives, and aligned once more.
  bool redeskew = true;
  /// On an ordinary sweep (the motion known, no maneuver, no down-weighting, no wide search) the
  /// pose and the angular velocity are taken from the update with the alignment's measured
  /// covariance (what is published), the linear velocity and acceleration from the update with
  /// the filter's wide R (see Tracker::process).
  bool measured_pose = true;
  /// When the motion is unknown (the second sweep after a start or a reset) the search's best
  /// distinct poses are each followed as a hypothesis, with its own map and motion, over the next
  /// start_hypothesis_sweeps sweeps; the one whose sweeps then fit its map best is kept (the
  /// published pose stays continuous: see Tracker::process). 1 = the search's choice alone.
  int start_hypotheses = 5;
  /// Sweeps after the second over which the start hypotheses are compared [count].
  int start_hypothesis_sweeps = 3;
};

std::string validate(const TrackerParams& p);

/// What happened to one sweep.
struct SweepResult {
  enum class Status { kStarted, kAligned, kRejected, kSkipped };
  Status status = Status::kSkipped;
  Eigen::Isometry3d grid_from_cloud = Eigen::Isometry3d::Identity();  ///< published pose
  Eigen::Isometry3d prediction = Eigen::Isometry3d::Identity();
  Vector6d twist = Vector6d::Zero();            ///< (ω, v) in the cloud frame [rad/s, m/s]
  Matrix6d pose_covariance = Matrix6d::Zero();  ///< (δθ, δp) grid frame
  /// The pose's covariance given the previous inserted sweep's pose, (δθ, δp) grid frame (R =
  /// Exp(δθ)·R̂, t = t̂ + δp): what this step adds to pose_covariance. The prediction fused with
  /// the alignment's measured covariance (measuredAlignmentCovariance), not with the filter's
  /// wider R. Zero unless aligned.
  Matrix6d step_covariance = Matrix6d::Zero();
  Matrix6d twist_covariance = Matrix6d::Zero();  ///< (δω, δv)
  AlignResult alignment;                         ///< valid for kAligned and kRejected
  std::size_t inserted = 0;                      ///< points inserted into the grid
  /// Points not aligned (but inserted): where something moved in at the prediction
  /// (GridParams::free_space_hold_sweeps, VoxelGrid::movedInAtLocal), of moved_in_tested.
  std::size_t moved_in = 0;
  /// The points tested for moved_in: every point while something is held out of the map and
  /// start hypotheses are judged or the search went wide, else the fine alignment's sample
  /// (Aligner::sampleOf); every point when nothing is held (none is moved in then).
  std::size_t moved_in_tested = 0;
  bool reset = false;  ///< the grid was rebuilt before this sweep (pose kept)
  /// Why a kSkipped sweep was skipped.
  enum class Skip { kNone, kNoPoints, kNonFiniteStamp, kDuplicateStamp, kEarlierStamp, kStampJump };
  Skip skip = Skip::kNone;
  bool restarted = false;        ///< sweeps kept coming earlier: a restart (reset) before this one
  bool gravity_refused = false;  ///< the gravity direction disagreed with the grid's up
  /// σ_g the published covariance took for the gravity direction (TrackerParams::gravity_sigma,
  /// or its noise as seen when larger) [rad]; 0 unless aligned.
  double gravity_sigma = 0.0;
  bool hint_refused = false;   ///< the odometry hint disagreed with the prediction
  bool wide_search = false;    ///< aligned coarse-to-fine / from several hypotheses
  bool maneuver = false;       ///< accepted against the maneuvering motion model
  bool down_weighted = false;  ///< accepted, down-weighted along an unsure innovation
  /// A turn in a scene weak about the up axis: aligned from the prediction with the turn ended
  /// too, and that one kept (its cost lower).
  bool turn_ended = false;
  /// An alignment that did not converge, its residual risen: aligned from the prediction turned
  /// by ± TrackerParams::turn_search_rate · Δt too, and one of those kept (its cost lower).
  bool turn_changed = false;
  bool deskewed = false;    ///< a raw sweep, deskewed with the predicted twist
  bool redeskewed = false;  ///< ... and again with the aligned one
  bool reseeded = false;    ///< the map rebuilt from the first raw sweep deskewed (second sweep)
  /// The start hypotheses were compared on this sweep and another than the one followed so far
  /// was kept (its map and motion re-based so that the published pose continues).
  bool hypothesis_switched = false;
  int hypotheses = 0;         ///< alignments tried
  double mahalanobis2 = 0.0;  ///< of the kept alignment against the prediction
  double time_gap = 0.0;      ///< > 0: predicted over a gap of this many seconds
  /// Directions (ξ = (ω·L, τ), see AlignResult::information) the posterior takes mostly from the
  /// prediction (the alignment's variance there exceeds the prediction's).
  std::vector<Vector6d> weak_directions;
  std::string message;  ///< why it was rejected / skipped / reset
};

/// Keeps a VoxelGrid and the motion of the sweeps aligned to it.
class Tracker {
 public:
  Tracker(const GridParams& grid, const AlignerParams& aligner, const TrackerParams& tracker);

  /// Processes one sweep (cloud-frame points) stamped `stamp` [s].
  /// `gravity_up_in_cloud`: u = R_L^C ẑ (eq. 9) when the gravity reference is available.
  /// `motion_hint`: cloud_prev_from_cloud from an odometry source since the previous sweep given
  /// to process() (a measurement of the twist with odom_*_sigma).
  /// `times`: a raw sweep's per-point times relative to `stamp` [s], one per point: the points
  /// are deskewed to the stamp's instant with the predicted twist, aligned, deskewed again with
  /// the aligned motion (TrackerParams::redeskew) and inserted deskewed (core/deskew.hpp).
  SweepResult process(const PointVector& points_in_cloud, double stamp,
                      const std::optional<Eigen::Vector3d>& gravity_up_in_cloud = std::nullopt,
                      const std::optional<Eigen::Isometry3d>& motion_hint = std::nullopt,
                      const std::vector<float>* times = nullptr);

  /// Drops the grid; the next sweep starts a new one at the current pose (grid_from_cloud stays
  /// continuous), with the motion unknown.
  void reset();
  /// Drops the grid and the pose: the next sweep starts a new grid at the identity.
  void clear();

  /// Continues on a saved grid (core/map_io) instead of starting a new one: the next sweep is
  /// aligned to `grid` from `grid_from_cloud` (the pose when the map was saved) with the motion
  /// unknown (a wide search), not inserted at the identity. `grid` must have this tracker's
  /// GridParams (the loader checks them).
  void resume(VoxelGrid&& grid, const Eigen::Isometry3d& grid_from_cloud);

  /// A sweep stamped `stamp` was received but dropped unprocessed by the caller (overload). A
  /// forward stamp gap of the next sweep is measured from the newest such stamp between the last
  /// processed one and it: the stream did not jump, the caller fell behind.
  void noteDropped(double stamp);

  const VoxelGrid& grid() const { return grid_; }
  bool started() const { return started_; }
  const Eigen::Isometry3d& lastPose() const { return model_.pose(); }
  double lastStamp() const { return last_stamp_; }
  const MotionModel& motion() const { return model_; }
  /// The last sweep's points as inserted, moved to its stamp's instant (valid while its
  /// SweepResult::deskewed is true; until the next process()).
  const PointVector& deskewedPoints() const { return deskewed_; }
  /// σ_g of the published covariance: `gravity_sigma`, raised to the gravity direction's noise as
  /// seen once it has been seen for a few sweeps [rad].
  double gravitySigma() const;
  std::uint64_t sweepsAligned() const { return aligned_; }
  std::uint64_t sweepsRejected() const { return rejected_; }
  std::uint64_t resets() const { return resets_; }
  /// Starts at which another start hypothesis than the search's was kept.
  std::uint64_t hypothesisSwitches() const { return hypothesis_switches_; }
  /// The start hypotheses followed now, the published one included (1 outside a start window).
  std::size_t hypothesesFollowed() const { return alternates_.size() + 1; }

 private:
  bool relative_gate_ = true;  // min_relative_inlier_fraction applies to this sweep
  double last_insert_stamp_ = std::numeric_limits<double>::quiet_NaN();
  double interval_ = std::numeric_limits<double>::quiet_NaN();  // typical sweep interval [s]
  struct Candidate {
    AlignResult a;
    double d2 = 0.0;               // Mahalanobis against the prediction
    std::string why;               // "" = passes the gates
    bool innovation_only = false;  // fails only the innovation gate
  };
  Candidate align(const PointVector& points, const Eigen::Isometry3d& from, int levels,
                  const std::optional<Eigen::Vector3d>& gravity, const Matrix6d& pose_cov);
  std::string gates(const AlignResult& a, double d2) const;
  SweepResult processOne(const PointVector& points_in_cloud, double stamp,
                         const std::optional<Eigen::Vector3d>& gravity_up_in_cloud,
                         const std::optional<Eigen::Isometry3d>& motion_hint,
                         const std::vector<float>* times);
  // Inserts into grid_, and into log_ while logging_.
  std::size_t insertLogged(const PointVector& points, const Eigen::Isometry3d& pose);
  // This hypothesis moved by the rigid transform T (a rotation about the grid's z and a
  // translation) that takes `from` (one of its poses) to `to`'s position and heading: the map
  // rebuilt from log_ and the motion model re-based. The drift (drift_) is left as it is: the
  // caller gives it the published one's.
  void rebase(const Eigen::Isometry3d& from, const Eigen::Isometry3d& to);
  // Stops following start hypotheses and logging.
  void endHypotheses();
  // The points whose fit judges the start hypotheses (a sweep's voxel means), and their fit at
  // the current pose against grid_ (process).
  PointVector fitPointsOf(const PointVector& points,
                          const std::optional<Eigen::Vector3d>& up) const;
  double fitOf(const PointVector& means) const;
  Matrix6d measurementCovariance(const AlignResult& a) const;
  void start(const PointVector& points, double stamp, const std::optional<Eigen::Vector3d>& up,
             SweepResult* out, const std::vector<float>* times);
  void applyKinematics();
  // The hint's covariance for the motion over `dt`, rotated by R (the previous sweep's frame).
  Matrix6d hintCovariance(const Eigen::Matrix3d& R, double dt) const;
  // The diagonal of cov (grid frame) in the body frame of rotation R, divided by dt² (rates²).
  static Vector6d bodyRates(const Matrix6d& cov, const Eigen::Matrix3d& R, double dt);
  // The hint's covariance weighed against the prediction as it has been seen to be (process).
  Matrix6d weighedAgainstPrediction(const Matrix6d& hint_cov, const Eigen::Matrix3d& R,
                                    const Vector6d& prior) const;
  // The prediction's error as seen (prediction_noise_), `prior` its variance in rates².
  void learnPredictionNoise(const Eigen::Isometry3d& prediction, const Eigen::Matrix3d& R,
                            const Vector6d& prior, const Matrix6d& measurement_cov, double dt);
  // `pose` against the current pose (MotionModel::poseInnovation), in the body frame of rotation
  // R, over dt: rates [rad/s, m/s].
  Vector6d rateResidual(const Eigen::Isometry3d& pose, const Eigen::Matrix3d& R, double dt) const;
  Matrix6d unknownTwistCovariance() const;
  ProcessNoise processNoise() const;

  GridParams grid_params_;
  AlignerParams aligner_params_;
  TrackerParams params_;
  VoxelGrid grid_;
  Aligner aligner_;
  MotionModel model_;
  PointVector deskewed_;  // the sweep in progress, deskewed (scratch)
  // A raw first sweep, kept until the second measures the motion (the map is then rebuilt from it
  // deskewed).
  bool seed_pending_ = false;
  PointVector seed_points_;
  std::vector<float> seed_times_;
  Eigen::Isometry3d seed_pose_ = Eigen::Isometry3d::Identity();

  Matrix6d drift_ = Matrix6d::Zero();  // accumulated uncertainty of the pose against the world
  bool started_ = false;
  bool motion_known_ = false;  // the twist has been measured since the start / reset
  Eigen::Isometry3d anchor_ = Eigen::Isometry3d::Identity();  // where a new grid starts
  bool continue_at_anchor_ = false;  // after a reset: the new grid starts where the vehicle is
  double last_stamp_ = std::numeric_limits<double>::quiet_NaN();
  // Untrusted stamps: a pending forward jump, a run of earlier stamps.
  bool jump_pending_ = false;
  double jump_stamp_ = 0.0;
  double dropped_stamp_ = std::numeric_limits<double>::quiet_NaN();  // noteDropped
  int earlier_run_ = 0;
  double earlier_stamp_ = 0.0;
  // The odometry hint of the sweep in progress, and what its noise has been seen to be.
  Eigen::Isometry3d hint_pose_ = Eigen::Isometry3d::Identity();
  Vector6d hint_noise_ = Vector6d::Zero();  // [rad²/s², m²/s²]
  double gravity_noise_ = 0.0;              // [rad²] per tilt axis, as seen (see process())
  int gravity_seen_ = 0;
  Eigen::Matrix<bool, 6, 1> hint_seen_ = Eigen::Matrix<bool, 6, 1>::Constant(false);
  // The motion model's prediction error as seen (the hint is weighed against it).
  Vector6d prediction_noise_ = Vector6d::Zero();  // [rad²/s², m²/s²]
  Eigen::Matrix<bool, 6, 1> prediction_seen_ = Eigen::Matrix<bool, 6, 1>::Constant(false);
  int consecutive_failures_ = 0;
  double mean_inlier_fraction_ = 0.0;  // running mean over accepted sweeps (0 = none yet)
  double mean_residual_rms_ = 0.0;     // ... of their residual RMS [m]
  std::uint64_t aligned_ = 0, rejected_ = 0, resets_ = 0;
  // ---- start hypotheses (TrackerParams::start_hypotheses) ----
  // While the grid holds only sweeps since a start (logging_), each insertion is kept in log_, so
  // that the map can be rebuilt in another grid frame (rebase).
  bool logging_ = false;
  std::vector<std::pair<PointVector, Eigen::Isometry3d>> log_;
  bool is_alternate_ = false;             // a hypothesis followed beside the published one
  std::optional<Candidate> forced_;       // the alignment an alternate takes at its start
  std::vector<Candidate> start_choices_;  // the search's other distinct poses (processOne)
  std::vector<Tracker> alternates_;
  std::vector<double> alternate_costs_;  // the hypotheses' fit so far (lower is better)
  double own_cost_ = 0.0;
  int hypothesis_sweeps_left_ = 0;
  double last_fit_ = std::numeric_limits<double>::quiet_NaN();  // of the sweep just processed
  PointVector fit_points_;  // its fitPointsOf (empty: not made yet)
  // The sweep's range image for the fit's seen-through term (none: not made yet); like
  // fit_points_, made once for every hypothesis when the sweep has no times.
  std::optional<RangeImage> fit_view_;
  std::uint64_t hypothesis_switches_ = 0;
};

}  // namespace ll3d_aligner
