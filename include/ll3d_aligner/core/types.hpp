// Basic types shared by the ROS-free core.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <vector>

namespace ll3d_aligner {

/// Points of one metaspin in the cloud frame, contiguous (12 bytes a point, no per-point heap).
using PointVector = std::vector<Eigen::Vector3f>;

/// Whether all three coordinates of p are finite: x − x is 0 for a finite x and NaN for ±inf or
/// NaN, and no sum of the coordinates themselves is formed (it could overflow). Inline and without
/// a branch, unlike Eigen's allFinite() (a call per point in a 120k-point loop).
inline bool finitePoint(const Eigen::Vector3f& p) {
  return (p.x() - p.x()) + (p.y() - p.y()) + (p.z() - p.z()) == 0.f;
}

}  // namespace ll3d_aligner
