// The sensor's motion as a state with uncertainty: pose grid_from_cloud and body twist, a
// constant-velocity prediction with process noise, and Kalman updates from pose measurements (the
// alignment, its covariance from the information matrix H) and twist measurements (an odometry
// hint, the vehicle's kinematics). ROS-free.
//
// Error state (12): δθ, δp of the pose in the grid frame (R = Exp(δθ)·R̂, t = t̂ + δp: the
// perturbation AlignResult::information is expressed in), then δω, δv of the body twist (rad/s,
// m/s, in the cloud frame).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace ll3d_aligner {

using Matrix6d = Eigen::Matrix<double, 6, 6>;
using Vector6d = Eigen::Matrix<double, 6, 1>;
using Matrix12d = Eigen::Matrix<double, 12, 12>;

/// Process noise of the constant-velocity model: the accelerations a vehicle does between two
/// sweeps, as a constant acceleration over each prediction interval drawn with these σ.
struct ProcessNoise {
  double acceleration = 2.0;          ///< along the cloud's x axis (braking, speeding up) [m/s²]
  double lateral_acceleration = 0.5;  ///< along y and z (slip, bumps) [m/s²]
  double angular_acceleration = 0.5;  ///< about every axis [rad/s²]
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

  /// Constant twist over `dt` seconds (the rotation at the interval's middle carries the
  /// velocity, so that a constant turn is an arc): pose ← pose·(Exp(ω dt), R_mid v dt); the
  /// covariance grows by the process noise.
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

  /// Widens the twist's uncertainty to at least `twist_cov` (its mean kept): after a stretch
  /// where the twist was not observed, or to forget it.
  void inflateTwist(const Matrix6d& twist_cov);

  const Eigen::Isometry3d& pose() const { return pose_; }
  const Vector6d& twist() const { return twist_; }
  const Matrix12d& covariance() const { return P_; }
  Matrix6d poseCovariance() const { return P_.topLeftCorner<6, 6>(); }
  Matrix6d twistCovariance() const { return P_.bottomRightCorner<6, 6>(); }
  /// The largest standard deviation of the position [m] and of the rotation [rad].
  double positionSigma() const;
  double rotationSigma() const;

 private:
  // Kalman update of the error state with a linear measurement ν = Hx x + noise.
  template <int M>
  double update(const Eigen::Matrix<double, M, 1>& innovation,
                const Eigen::Matrix<double, M, 12>& H, const Eigen::Matrix<double, M, M>& cov,
                bool apply);
  void inject(const Eigen::Matrix<double, 12, 1>& dx);

  Eigen::Isometry3d pose_ = Eigen::Isometry3d::Identity();
  Vector6d twist_ = Vector6d::Zero();
  Matrix12d P_ = Matrix12d::Identity();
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

}  // namespace ll3d_aligner
