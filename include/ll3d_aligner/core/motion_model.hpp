// The sensor's motion as a state with uncertainty: pose grid_from_cloud and body twist, a
// constant-velocity prediction with process noise, and Kalman updates from pose measurements (the
// alignment, its covariance from the information matrix H) and twist measurements (an odometry
// hint, the vehicle's kinematics). ROS-free.
//
// Error state (15): δθ, δp of the pose in the grid frame (R = Exp(δθ)·R̂, t = t̂ + δp: the
// perturbation AlignResult::information is expressed in), then δω, δv of the body twist (rad/s,
// m/s, in the cloud frame), then δa of the body's linear acceleration (m/s²): a vehicle brakes
// and speeds up for seconds, which a constant velocity would follow only with a lag.
#pragma once

#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace ll3d_aligner {

using Matrix6d = Eigen::Matrix<double, 6, 6>;
using Vector6d = Eigen::Matrix<double, 6, 1>;
constexpr int kStates = 15;
using MatrixS = Eigen::Matrix<double, kStates, kStates>;
using VectorS = Eigen::Matrix<double, kStates, 1>;

/// Process noise: what changes between two sweeps, each drawn as a constant over the prediction
/// interval with these σ.
struct ProcessNoise {
  double acceleration = 0.5;  ///< acceleration not explained by the state's, along x [m/s²]
  double lateral_acceleration = 0.5;  ///< ... along y and z (slip, bumps) [m/s²]
  double angular_acceleration = 0.5;  ///< about every axis [rad/s²]
  /// The state's acceleration is a first-order Gauss–Markov process (a vehicle brakes or speeds
  /// up for a few seconds, then drives on): stationary σ along x, along y and z, and its
  /// correlation time. In a stretch where nothing observes it, it fades back to 0 instead of
  /// wandering.
  double acceleration_sigma = 1.5;          ///< [m/s²]
  double lateral_acceleration_sigma = 0.2;  ///< [m/s²]
  double acceleration_time = 3.0;           ///< [s] (> 0)
  /// The angular velocity reverts to 0 with this correlation time (a vehicle drives straight
  /// unless it is turning, and a turn lasts seconds), its variance refilled to
  /// angular_velocity_sigma² [s]; 0 = constant angular velocity.
  double angular_velocity_time = 0.0;
  double angular_velocity_sigma = 0.3;  ///< [rad/s]
};

/// The rotation vector of R (angle·axis, |angle| ≤ π) and its inverse.
Eigen::Vector3d logSO3(const Eigen::Matrix3d& R);
Eigen::Matrix3d expSO3(const Eigen::Vector3d& w);

class MotionModel {
 public:
  /// Starts at `pose` with a known pose (covariance `pose_cov`, grid frame) and a twist
  /// `twist` = (ω, v) of covariance `twist_cov`.
  void reset(const Eigen::Isometry3d& pose, const Matrix6d& pose_cov, const Vector6d& twist,
             const Matrix6d& twist_cov);

  /// Constant angular velocity and linear acceleration over `dt` seconds (the rotation at the
  /// interval's middle carries the motion: a constant turn is an arc within (ω dt)²/24 of a step):
  /// pose ← pose·(Exp(ω dt), R_mid (v dt + a dt²/2)), v ← v + a dt; the covariance grows by the
  /// process noise.
  void predict(double dt, const ProcessNoise& q);

  /// Fuses a measurement z of the pose with covariance `cov` (grid frame, as the state).
  /// Returns the squared Mahalanobis distance of the innovation (before the update). With
  /// `apply` false only the distance is computed.
  double updatePose(const Eigen::Isometry3d& z, const Matrix6d& cov, bool apply = true);
  /// The squared Mahalanobis distance `updatePose` would see.
  double poseMahalanobis(const Eigen::Isometry3d& z, const Matrix6d& cov) const {
    return const_cast<MotionModel*>(this)->updatePose(z, cov, false);
  }

  /// The innovation of a pose measurement z: (Log(R_z R̂ᵀ), t_z − t̂).
  Vector6d poseInnovation(const Eigen::Isometry3d& z) const;

  /// Fuses a measurement of the twist (ω, v) with covariance `cov`; components whose variance is
  /// infinite are not measured. Returns the squared Mahalanobis distance of the innovation.
  double updateTwist(const Vector6d& z, const Matrix6d& cov, bool apply = true);

  /// Makes the pose the reference of what follows: its uncertainty (and its correlation with the
  /// twist) is dropped, the twist's kept. After a sweep is inserted at the pose, the map around
  /// it is defined by that pose: what matters for the next alignment is the motion since.
  void anchorPose();
  /// The grid frame changed by T (poses p ↦ T·p): the pose moved, its covariance rotated (δθ and
  /// δp are grid-frame vectors); the twist and acceleration are body-frame and unchanged.
  void transformFrame(const Eigen::Isometry3d& T);

  /// Takes from `other` the pose (rotation and position) and the angular velocity: their means
  /// and covariance; their correlation with the states kept (v, a) is dropped. (Two updates of
  /// one prediction with different measurement covariances, combined.)
  void takePoseAndAngularVelocity(const MotionModel& other);

  /// Widens the twist's uncertainty to at least `twist_cov`'s diagonal (its mean kept; a widened
  /// component loses its correlations): after a stretch where the twist was not observed, or to
  /// forget it.
  void inflateTwist(const Matrix6d& twist_cov);

  const Eigen::Isometry3d& pose() const { return pose_; }
  const Vector6d& twist() const { return twist_; }
  /// The body's linear acceleration [m/s²].
  const Eigen::Vector3d& acceleration() const { return accel_; }
  const MatrixS& covariance() const { return P_; }
  Matrix6d poseCovariance() const { return P_.topLeftCorner<6, 6>(); }
  Matrix6d twistCovariance() const { return P_.block<6, 6>(6, 6); }
  /// The largest standard deviation of the position [m] and of the rotation [rad].
  double positionSigma() const;
  double rotationSigma() const;

 private:
  // Kalman update of the error state with a linear measurement ν = Hx x + noise.
  double update(const Eigen::VectorXd& innovation, const Eigen::MatrixXd& H,
                const Eigen::MatrixXd& cov, bool apply);
  void inject(const VectorS& dx);

  Eigen::Isometry3d pose_ = Eigen::Isometry3d::Identity();
  Vector6d twist_ = Vector6d::Zero();
  Eigen::Vector3d accel_ = Eigen::Vector3d::Zero();
  MatrixS P_ = MatrixS::Identity();
};

/// The covariance of an alignment result in the state's pose coordinates (δθ, δp) from its
/// information matrix `information` = H/N (AlignResult::information, in ξ = (ω·L, τ)):
/// Σ_ξ = σ²/n · H⁻¹ + b² · H⁻², eigenvalue by eigenvalue, where σ²/n is the residual noise
/// averaged over n effectively independent points (neighbouring points share their surfel's
/// error, so n is far below N) and b is the bias the cost's discreteness leaves: l² changes by
/// whole voxels, and a direction of curvature λ is pulled by ~b/λ (a slide along a weakly
/// constrained direction). `length` is L of ξ.
Matrix6d alignmentCovariance(const Matrix6d& information, double sigma, double effective_points,
                             double bias, double length);

/// The covariance of an alignment result measured from its residuals, in (δθ, δp). In ξ, with
/// H = `information`, S = `scatter` (AlignResult::residual_scatter: the residuals' pull summed by
/// surfel) and G = g·diag(1, 1, 0, 0, 0, 0) the pitch/roll regularizer's curvature in H's units
/// (g = λ/(2L²) for eq. 13's λ = `gravity_weight`, 0 without it; the grid's z is up):
///   Σ_ξ = A (k·S + b²·I + G Σ_g G) A,  A = (H + G)⁻¹,  Σ_g = σ_g² L² diag(1, 1, 0, 0, 0, 0).
/// k·S is the sandwich (cluster-robust) estimate of the data term's noise, which sees what the
/// residuals show of moving objects, vegetation and a miscalibrated beam; k > 1 because
/// neighbouring surfels share the map's error (the sandwich takes them as independent). b² bounds
/// the weakly constrained directions, where the residuals show nothing (b²·H⁻² without gravity).
/// G Σ_g G is the gravity direction's own noise, σ_g = `gravity_sigma` [rad] per tilt axis,
/// pulled in by the regularizer. Eigenvalues of H + G below 1e-9 are taken as 1e-9. `length` is
/// L of ξ.
Matrix6d measuredAlignmentCovariance(const Matrix6d& information, const Matrix6d& scatter,
                                     double scale, double bias, double gravity_weight,
                                     double gravity_sigma, double length);

/// The eigenvectors of a (symmetric, positive semi-definite) information matrix whose eigenvalue
/// is below `ratio` times the largest: the directions the geometry constrains weakly.
std::vector<Vector6d> weakDirections(const Matrix6d& information, double ratio);

}  // namespace ll3d_aligner
