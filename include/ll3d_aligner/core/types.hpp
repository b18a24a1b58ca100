// Basic types shared by the ROS-free core.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <vector>

namespace ll3d_aligner {

/// Points of one metaspin in the cloud frame, contiguous (12 bytes a point, no per-point heap).
using PointVector = std::vector<Eigen::Vector3f>;

}  // namespace ll3d_aligner
