// The one place where ROS messages meet the core's types: PointCloud2 ⇄ PointVector and
// Eigen::Isometry3d ⇄ geometry_msgs::Transform / Pose.
#pragma once

#include <cstddef>
#include <string>

#include <geometry_msgs/Pose.h>
#include <geometry_msgs/Transform.h>
#include <sensor_msgs/PointCloud2.h>
#include <std_msgs/Header.h>

#include "ll3d_aligner/core/types.hpp"

namespace ll3d_aligner {
/// Reads the x/y/z fields (FLOAT32 or FLOAT64, count 1; other fields ignored) of `msg` into
/// `out`, skipping non-finite points (their number goes to `skipped_non_finite` when non-null).
/// Returns "" on success, else a message naming the problem, with `out` left empty. The layout
/// (point_step, row_step, offsets, data size) is checked before any byte is read, and every read
/// is bounds-checked: a hostile message cannot make it read out of bounds. A cloud with no point
/// (width·height = 0) is valid whatever its fields and yields an empty vector. Big-endian data is
/// rejected.
std::string readPointCloud2(const sensor_msgs::PointCloud2& msg, PointVector* out,
                            std::size_t* skipped_non_finite);

/// Writes `points` transformed by `transform` as a dense x/y/z FLOAT32 cloud (height 1).
void writePointCloud2(const PointVector& points, const Eigen::Isometry3d& transform,
                      const std_msgs::Header& header, sensor_msgs::PointCloud2* msg);

/// Rigid transforms. The quaternion of a message is normalized on the way in (a slightly
/// non-unit quaternion from a hand-written tf must not shear the points).
Eigen::Isometry3d toEigen(const geometry_msgs::Transform& msg);
Eigen::Isometry3d toEigen(const geometry_msgs::Pose& msg);
geometry_msgs::Transform toTransformMsg(const Eigen::Isometry3d& T);
geometry_msgs::Pose toPoseMsg(const Eigen::Isometry3d& T);

}  // namespace ll3d_aligner
