// PointCloud2 layouts the tools write (velodyne-driver-like fields). Tools only; the nodelet
// reads any layout through ll3d_aligner/ros/conversions.hpp.
#pragma once

#include <sensor_msgs/PointCloud2.h>

#include <cstring>
#include <vector>

#include "ll3d_aligner/ros/conversions.hpp"
#include "ll3d_aligner/sim/scene.hpp"

namespace ll3d_aligner {
namespace tools {

/// x y z intensity (float32), ring (uint16), time (float32): 24 bytes a point.
inline void simCloud(const std::vector<sim::SimPoint>& pts, sensor_msgs::PointCloud2* msg) {
  using PF = sensor_msgs::PointField;
  msg->fields = {pointField("x", 0, PF::FLOAT32),    pointField("y", 4, PF::FLOAT32),
                 pointField("z", 8, PF::FLOAT32),    pointField("intensity", 12, PF::FLOAT32),
                 pointField("ring", 16, PF::UINT16), pointField("time", 20, PF::FLOAT32)};
  msg->height = 1;
  msg->width = static_cast<std::uint32_t>(pts.size());
  msg->point_step = 24;
  msg->row_step = msg->point_step * msg->width;
  msg->is_bigendian = false;
  msg->is_dense = true;
  msg->data.assign(msg->row_step, 0);
  std::uint8_t* d = msg->data.data();
  for (const sim::SimPoint& p : pts) {
    std::memcpy(d, p.xyz.data(), 12);
    std::memcpy(d + 12, &p.intensity, 4);
    std::memcpy(d + 16, &p.ring, 2);
    std::memcpy(d + 20, &p.time, 4);
    d += 24;
  }
}

/// x y z intensity (float32): KITTI's layout.
inline void xyziCloud(const PointVector& xyz, const std::vector<float>& intensity,
                      sensor_msgs::PointCloud2* msg) {
  using PF = sensor_msgs::PointField;
  msg->fields = {pointField("x", 0, PF::FLOAT32), pointField("y", 4, PF::FLOAT32),
                 pointField("z", 8, PF::FLOAT32), pointField("intensity", 12, PF::FLOAT32)};
  msg->height = 1;
  msg->width = static_cast<std::uint32_t>(xyz.size());
  msg->point_step = 16;
  msg->row_step = msg->point_step * msg->width;
  msg->is_bigendian = false;
  msg->is_dense = true;
  msg->data.assign(msg->row_step, 0);
  for (std::size_t i = 0; i < xyz.size(); ++i) {
    std::memcpy(&msg->data[16 * i], xyz[i].data(), 12);
    const float v = i < intensity.size() ? intensity[i] : 0.f;
    std::memcpy(&msg->data[16 * i + 12], &v, 4);
  }
}

}  // namespace tools
}  // namespace ll3d_aligner
