// Builds PointCloud2 messages with arbitrary layouts for the ROS tests.
#pragma once

#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include <sensor_msgs/PointCloud2.h>
#include <sensor_msgs/PointField.h>

#include "ll3d_aligner/core/types.hpp"
#include "ll3d_aligner/ros/conversions.hpp"

namespace ll3d_aligner {
namespace test {

template <typename T>
void put(sensor_msgs::PointCloud2* msg, std::size_t pos, T value) {
  std::memcpy(msg->data.data() + pos, &value, sizeof(T));
}

/// A driver-like layout: x y z (FLOAT32 or FLOAT64), intensity FLOAT32, ring UINT16, time
/// FLOAT32, with padding inside each point and `row_padding` bytes at the end of each row.
/// `points` fill the cloud row-major (size must be width*height).
inline sensor_msgs::PointCloud2 makeCloud(const PointVector& points, std::uint32_t width,
                                          std::uint32_t height, bool float64 = false,
                                          std::uint32_t row_padding = 0,
                                          const std::string& frame = "velodyne") {
  sensor_msgs::PointCloud2 msg;
  msg.header.frame_id = frame;
  msg.width = width;
  msg.height = height;
  msg.is_bigendian = false;
  msg.is_dense = false;
  using sensor_msgs::PointField;
  if (float64) {
    // z first, then x, y: the reader must follow the offsets, not the field order.
    msg.fields = {
        pointField("z", 0, PointField::FLOAT64),    pointField("intensity", 8, PointField::FLOAT32),
        pointField("x", 16, PointField::FLOAT64),   pointField("y", 24, PointField::FLOAT64),
        pointField("ring", 32, PointField::UINT16), pointField("time", 36, PointField::FLOAT32)};
    msg.point_step = 48;
  } else {
    msg.fields = {pointField("x", 0, PointField::FLOAT32),
                  pointField("y", 4, PointField::FLOAT32),
                  pointField("z", 8, PointField::FLOAT32),
                  pointField("intensity", 16, PointField::FLOAT32),
                  pointField("ring", 20, PointField::UINT16),
                  pointField("time", 24, PointField::FLOAT32)};
    msg.point_step = 32;
  }
  msg.row_step = width * msg.point_step + row_padding;
  msg.data.assign(static_cast<std::size_t>(msg.row_step) * height, 0xAB);
  for (std::uint32_t r = 0; r < height; ++r) {
    for (std::uint32_t c = 0; c < width; ++c) {
      const Eigen::Vector3f& p = points[r * width + c];
      const std::size_t base = static_cast<std::size_t>(r) * msg.row_step + c * msg.point_step;
      if (float64) {
        put<double>(&msg, base + 0, p.z());
        put<float>(&msg, base + 8, 7.0f);
        put<double>(&msg, base + 16, p.x());
        put<double>(&msg, base + 24, p.y());
        put<std::uint16_t>(&msg, base + 32, static_cast<std::uint16_t>(c % 64));
        put<float>(&msg, base + 36, 0.01f);
      } else {
        put<float>(&msg, base + 0, p.x());
        put<float>(&msg, base + 4, p.y());
        put<float>(&msg, base + 8, p.z());
        put<float>(&msg, base + 16, 7.0f);
        put<std::uint16_t>(&msg, base + 20, static_cast<std::uint16_t>(c % 64));
        put<float>(&msg, base + 24, 0.01f);
      }
    }
  }
  return msg;
}

}  // namespace test
}  // namespace ll3d_aligner
