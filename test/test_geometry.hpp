// Pose helpers shared by the core gtests and the rostests (ROS-free).
#pragma once

#include <Eigen/Geometry>
#include <cmath>

namespace ll3d_aligner {
namespace test {

constexpr double kDeg = M_PI / 180.0;

/// x, y, z [m]; roll, pitch, yaw [rad], R = Rz(yaw)·Ry(pitch)·Rx(roll).
inline Eigen::Isometry3d pose(double x, double y, double z, double roll, double pitch, double yaw) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() = Eigen::Vector3d(x, y, z);
  T.linear() = (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(pitch, Eigen::Vector3d::UnitY()) *
                Eigen::AngleAxisd(roll, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  return T;
}

inline double rotationErrorDeg(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) {
  return Eigen::AngleAxisd(a.linear() * b.linear().transpose()).angle() / kDeg;
}

/// Sensor pose k of the drive of test_tracker and test_map_io down sim::makeStructuredScene's
/// street: 1 m per sweep (10 m/s at 10 Hz), a slow yaw, tilted 0.5° (a cross-slope).
inline Eigen::Isometry3d streetDrivePose(int k) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() = Eigen::Vector3d(-20.0 + 1.0 * k, 0.02 * k * k * 0.1, 1.8);
  T.linear() = (Eigen::AngleAxisd(0.004 * k, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(0.5 * kDeg, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  return T;
}

/// u = R_L^C ẑ (eq. 9) for a cloud at world_from_cloud, the world's z up.
inline Eigen::Vector3d upInCloud(const Eigen::Isometry3d& world_from_cloud) {
  return world_from_cloud.linear().transpose() * Eigen::Vector3d::UnitZ();
}

}  // namespace test
}  // namespace ll3d_aligner
