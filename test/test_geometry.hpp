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

}  // namespace test
}  // namespace ll3d_aligner
