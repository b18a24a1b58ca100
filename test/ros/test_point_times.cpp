// readPointTimes on clouds laid out as the drivers publish them (Velodyne, Ouster, Hesai,
// Robosense, Livox), the stamp conventions, the alignment with readPointCloud2's skipping of
// non-finite points, and malformed time fields (refused with a message, never a crash; this test
// is also run under AddressSanitizer + UBSan). No master.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <functional>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include "cloud_builder.hpp"
#include "ll3d_aligner/ros/conversions.hpp"

using namespace ll3d_aligner;
using ll3d_aligner::test::put;
using sensor_msgs::PointField;

namespace {

constexpr std::uint32_t kSec = 1700000000u;  // a realistic epoch stamp
constexpr std::uint32_t kNsec = 123456789u;
constexpr std::int64_t kStampNs = static_cast<std::int64_t>(kSec) * 1000000000LL + kNsec;
const double kStamp = kSec + 1e-9 * kNsec;
const float kNaN = std::numeric_limits<float>::quiet_NaN();

struct Layout {
  std::vector<PointField> fields;
  std::uint32_t point_step;
};

// velodyne_pointcloud's PointcloudXYZIRT / OrganizedCloudXYZIRT: PointCloud2Modifier packs the
// fields (x y z intensity FLOAT32, ring UINT16, time FLOAT32): 22 bytes.
Layout velodyne22() {
  return {
      {pointField("x", 0, PointField::FLOAT32), pointField("y", 4, PointField::FLOAT32),
       pointField("z", 8, PointField::FLOAT32), pointField("intensity", 12, PointField::FLOAT32),
       pointField("ring", 16, PointField::UINT16), pointField("time", 18, PointField::FLOAT32)},
      22};
}
// A PCL velodyne PointXYZIRT (PCL_ADD_POINT4D, intensity, ring, time; EIGEN_ALIGN16) through
// pcl::toROSMsg (LIO-SAM's and older velodyne_pointcloud's): 32 bytes.
Layout velodyne32() {
  return {
      {pointField("x", 0, PointField::FLOAT32), pointField("y", 4, PointField::FLOAT32),
       pointField("z", 8, PointField::FLOAT32), pointField("intensity", 16, PointField::FLOAT32),
       pointField("ring", 20, PointField::UINT16), pointField("time", 24, PointField::FLOAT32)},
      32};
}
// ouster_ros::Point (the "original" point type) through pcl::toROSMsg: 48 bytes.
Layout ouster48() {
  return {
      {pointField("x", 0, PointField::FLOAT32), pointField("y", 4, PointField::FLOAT32),
       pointField("z", 8, PointField::FLOAT32), pointField("intensity", 16, PointField::FLOAT32),
       pointField("t", 20, PointField::UINT32), pointField("reflectivity", 24, PointField::UINT16),
       pointField("ring", 26, PointField::UINT16), pointField("ambient", 28, PointField::UINT16),
       pointField("range", 32, PointField::UINT32)},
      48};
}
// HesaiLidar_ROS_2.0 and rslidar_sdk (XYZIRT) build the message with addPointField, packed:
// x y z intensity FLOAT32, ring UINT16, timestamp FLOAT64: 26 bytes.
Layout hesai26() {
  return {
      {pointField("x", 0, PointField::FLOAT32), pointField("y", 4, PointField::FLOAT32),
       pointField("z", 8, PointField::FLOAT32), pointField("intensity", 12, PointField::FLOAT32),
       pointField("ring", 16, PointField::UINT16),
       pointField("timestamp", 18, PointField::FLOAT64)},
      26};
}
// livox_ros_driver2: LivoxPointXyzrtlt, #pragma pack(1): x y z intensity FLOAT32, tag line
// UINT8, timestamp FLOAT64 (absolute nanoseconds): 26 bytes.
Layout livox2() {
  return {
      {pointField("x", 0, PointField::FLOAT32), pointField("y", 4, PointField::FLOAT32),
       pointField("z", 8, PointField::FLOAT32), pointField("intensity", 12, PointField::FLOAT32),
       pointField("tag", 16, PointField::UINT8), pointField("line", 17, PointField::UINT8),
       pointField("timestamp", 18, PointField::FLOAT64)},
      26};
}
// A Livox CustomMsg converted to PointCloud2 (the livox_ros_driver pull request #60 layout):
// x y z intensity FLOAT32, tag line UINT8, offset_time UINT32 (ns after the timebase): 22 bytes.
Layout livoxCustom() {
  return {
      {pointField("x", 0, PointField::FLOAT32), pointField("y", 4, PointField::FLOAT32),
       pointField("z", 8, PointField::FLOAT32), pointField("intensity", 12, PointField::FLOAT32),
       pointField("tag", 16, PointField::UINT8), pointField("line", 17, PointField::UINT8),
       pointField("offset_time", 18, PointField::UINT32)},
      22};
}

std::uint32_t offsetOf(const Layout& l, const std::string& name) {
  for (const auto& f : l.fields)
    if (f.name == name) return f.offset;
  ADD_FAILURE() << "no field " << name;
  return 0;
}

// A cloud of `layout`, width×height, stamped (kSec, kNsec); `fill(i, base)` writes point i
// (row-major) at byte `base`. The padding bytes are 0xAB.
sensor_msgs::PointCloud2 build(
    const Layout& layout, std::uint32_t width, std::uint32_t height,
    const std::function<void(sensor_msgs::PointCloud2*, std::size_t, std::size_t)>& fill,
    std::uint32_t row_padding = 0) {
  sensor_msgs::PointCloud2 msg;
  msg.header.frame_id = "lidar";
  msg.header.stamp = ros::Time(kSec, kNsec);
  msg.width = width;
  msg.height = height;
  msg.fields = layout.fields;
  msg.point_step = layout.point_step;
  msg.row_step = width * layout.point_step + row_padding;
  msg.is_bigendian = false;
  msg.is_dense = false;
  msg.data.assign(static_cast<std::size_t>(msg.row_step) * height, 0xAB);
  for (std::uint32_t r = 0; r < height; ++r) {
    for (std::uint32_t c = 0; c < width; ++c) {
      fill(&msg, static_cast<std::size_t>(r) * width + c,
           static_cast<std::size_t>(r) * msg.row_step + c * msg.point_step);
    }
  }
  return msg;
}

void putXyz(sensor_msgs::PointCloud2* msg, std::size_t base, const Eigen::Vector3f& p) {
  put<float>(msg, base + 0, p.x());
  put<float>(msg, base + 4, p.y());
  put<float>(msg, base + 8, p.z());
}

Eigen::Vector3f pointOf(std::size_t i) {
  const float f = static_cast<float>(i);
  return {5.0f + 0.01f * f, -2.0f + 0.001f * f, 0.5f};
}

// Reads both, expects success, and checks the vectors' alignment.
std::vector<float> readBoth(const sensor_msgs::PointCloud2& msg, const PointTimeOptions& o,
                            PointTimeInfo* info, PointVector* points = nullptr) {
  std::vector<float> times = {1.0f, 2.0f};  // cleared
  const std::string err = readPointTimes(msg, o, &times, info);
  EXPECT_EQ(err, "");
  PointVector pts;
  EXPECT_EQ(readPointCloud2(msg, &pts, nullptr), "");
  if (!info->field.empty()) {
    EXPECT_EQ(times.size(), pts.size());
  } else {
    EXPECT_TRUE(times.empty());
  }
  if (points) *points = pts;
  return times;
}

// Expects a refusal mentioning `what`, with `times` empty.
void expectRefused(const sensor_msgs::PointCloud2& msg, const PointTimeOptions& o,
                   const std::string& what) {
  std::vector<float> times = {1.0f};
  PointTimeInfo info;
  const std::string err = readPointTimes(msg, o, &times, &info);
  EXPECT_NE(err, "") << "accepted; expected an error about " << what;
  EXPECT_NE(err.find(what), std::string::npos) << "error '" << err << "' does not mention " << what;
  EXPECT_TRUE(times.empty());
}

constexpr std::uint32_t kVlp16Points = 16 * 1800;  // a 10 Hz VLP-16 sweep: 1800 firing columns

// A VLP-16-like sweep's relative times: column c of 16 firings at 55.296 µs per column pair,
// 2.304 µs between lasers, from `t0` [s].
std::vector<float> vlp16Times(std::size_t n, double t0) {
  std::vector<float> t(n);
  for (std::size_t i = 0; i < n; ++i) {
    t[i] = static_cast<float>(t0 + 55.296e-6 * static_cast<double>(i / 16) +
                              2.304e-6 * static_cast<double>(i % 16));
  }
  return t;
}

sensor_msgs::PointCloud2 velodyneCloud(const std::vector<float>& t, const Layout& layout,
                                       std::uint32_t width, std::uint32_t height) {
  const std::uint32_t to = offsetOf(layout, "time");
  return build(
      layout, width, height, [&](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t b) {
        putXyz(m, b, pointOf(i));
        put<float>(m, b + offsetOf(layout, "intensity"), 10.0f);
        put<std::uint16_t>(m, b + offsetOf(layout, "ring"), static_cast<std::uint16_t>(i % 16));
        put<float>(m, b + to, t[i]);
      });
}

}  // namespace

TEST(PointTimes, ParseStampAt) {
  StampAt s = StampAt::kEnd;
  EXPECT_TRUE(parseStampAt("auto", &s));
  EXPECT_EQ(s, StampAt::kAuto);
  EXPECT_TRUE(parseStampAt("start", &s));
  EXPECT_EQ(s, StampAt::kStart);
  EXPECT_TRUE(parseStampAt("end", &s));
  EXPECT_EQ(s, StampAt::kEnd);
  EXPECT_FALSE(parseStampAt("End", &s));
  EXPECT_FALSE(parseStampAt("", &s));
  EXPECT_EQ(s, StampAt::kEnd);
}

TEST(PointTimes, VelodyneStampedAtTheFirstPacket) {
  // timestamp_first_packet: true: times from 0 on.
  const std::vector<float> t = vlp16Times(kVlp16Points, 0.0);
  const sensor_msgs::PointCloud2 msg = velodyneCloud(t, velodyne22(), kVlp16Points, 1);
  for (StampAt at : {StampAt::kAuto, StampAt::kStart}) {
    PointTimeOptions o;
    o.stamp_at = at;
    PointTimeInfo info;
    const std::vector<float> got = readBoth(msg, o, &info);
    ASSERT_EQ(got.size(), t.size());
    for (std::size_t i = 0; i < t.size(); ++i) ASSERT_EQ(got[i], t[i]) << i;  // bit for bit
    EXPECT_EQ(info.field, "time");
    EXPECT_EQ(info.driver, "velodyne");
    EXPECT_EQ(info.datatype, PointField::FLOAT32);
    EXPECT_EQ(info.unit, PointTimeInfo::Unit::kSeconds);
    EXPECT_EQ(info.origin, PointTimeInfo::Origin::kRelative);
    EXPECT_EQ(info.stamp, PointTimeInfo::Instant::kStart);
    EXPECT_EQ(info.shift, 0.0);
    EXPECT_EQ(info.min, static_cast<double>(t.front()));
    EXPECT_EQ(info.max, static_cast<double>(t.back()));
    EXPECT_NEAR(info.span, (kVlp16Points / 16 - 1) * 55.296e-6 + 15 * 2.304e-6, 1e-8);
    EXPECT_EQ(info.warning, "");
    EXPECT_NE(describe(info).find("velodyne"), std::string::npos);
  }
}

TEST(PointTimes, VelodyneStampedAtTheLastPacket) {
  // The default (timestamp_first_packet: false): times relative to the last packet's stamp, ≤ 0
  // but for the last packet's own points, up to its 1.3 ms after it.
  const std::vector<float> t = vlp16Times(kVlp16Points, -0.0987);
  ASSERT_GT(t.back(), 0.0f);
  ASSERT_LT(t.back(), 2e-3f);
  const sensor_msgs::PointCloud2 msg = velodyneCloud(t, velodyne22(), kVlp16Points, 1);
  for (StampAt at : {StampAt::kAuto, StampAt::kEnd}) {
    PointTimeOptions o;
    o.stamp_at = at;
    PointTimeInfo info;
    const std::vector<float> got = readBoth(msg, o, &info);
    ASSERT_EQ(got.size(), t.size());
    for (std::size_t i = 0; i < t.size(); ++i) ASSERT_EQ(got[i], t[i]) << i;
    EXPECT_EQ(info.stamp, PointTimeInfo::Instant::kEnd);
    EXPECT_EQ(info.shift, 0.0);
    EXPECT_EQ(info.warning, "");
    EXPECT_NE(describe(info).find("stamp at the end"), std::string::npos) << describe(info);
  }
}

TEST(PointTimes, VelodyneTimesFromTheOtherEndAreShifted) {
  // An old velodyne_pointcloud: times from the first packet (≥ 0) but the stamp at the last one.
  // The caller says stamp_at end: the latest point is put at the stamp.
  const std::vector<float> t = vlp16Times(kVlp16Points, 0.0);
  const sensor_msgs::PointCloud2 msg = velodyneCloud(t, velodyne22(), kVlp16Points, 1);
  PointTimeOptions o;
  o.stamp_at = StampAt::kEnd;
  PointTimeInfo info;
  std::vector<float> got = readBoth(msg, o, &info);
  ASSERT_EQ(got.size(), t.size());
  const double last = t.back();
  for (std::size_t i = 0; i < t.size(); ++i) {
    ASSERT_EQ(got[i], static_cast<float>(static_cast<double>(t[i]) - last)) << i;
  }
  EXPECT_EQ(info.shift, -last);
  EXPECT_EQ(info.max, 0.0);
  EXPECT_EQ(info.stamp, PointTimeInfo::Instant::kEnd);
  // And the converse: times ≤ 0 (from the last packet), stamp said to be the start.
  const std::vector<float> t2 = vlp16Times(kVlp16Points, -0.1);
  ASSERT_LT(t2.back(), 0.0f);
  o.stamp_at = StampAt::kStart;
  got = readBoth(velodyneCloud(t2, velodyne22(), kVlp16Points, 1), o, &info);
  const double first = t2.front();
  for (std::size_t i = 0; i < t2.size(); ++i) {
    ASSERT_EQ(got[i], static_cast<float>(static_cast<double>(t2[i]) - first)) << i;
  }
  EXPECT_EQ(info.shift, -first);
  EXPECT_EQ(info.min, 0.0);
  EXPECT_EQ(info.stamp, PointTimeInfo::Instant::kStart);
  // Times on both sides of the stamp are kept, with a warning, whatever the caller says.
  const std::vector<float> t3 = vlp16Times(kVlp16Points, -0.05);
  for (StampAt at : {StampAt::kStart, StampAt::kEnd}) {
    o.stamp_at = at;
    got = readBoth(velodyneCloud(t3, velodyne22(), kVlp16Points, 1), o, &info);
    for (std::size_t i = 0; i < t3.size(); ++i) ASSERT_EQ(got[i], t3[i]) << i;
    EXPECT_EQ(info.shift, 0.0);
    EXPECT_EQ(info.stamp, PointTimeInfo::Instant::kWithin);
    EXPECT_NE(info.warning, "");
  }
  o.stamp_at = StampAt::kAuto;
  got = readBoth(velodyneCloud(t3, velodyne22(), kVlp16Points, 1), o, &info);
  EXPECT_EQ(info.stamp, PointTimeInfo::Instant::kWithin);
  EXPECT_EQ(info.warning, "");
}

TEST(PointTimes, VelodyneOrganizedWithNaNPointsStaysAligned) {
  // OrganizedCloudXYZIRT-like (rows = rings) with the 32-byte PCL layout and row padding; the
  // points out of range are NaN (their time is NaN too, or garbage: never read).
  const std::uint32_t rings = 16, cols = 90;
  const std::vector<float> t = vlp16Times(rings * cols, 0.0);
  std::vector<bool> nan_point(rings * cols, false);
  std::mt19937 rng(5);
  for (std::size_t i = 0; i < nan_point.size(); ++i) nan_point[i] = rng() % 5 == 0;
  const Layout layout = velodyne32();
  const sensor_msgs::PointCloud2 msg = build(
      layout, cols, rings,
      [&](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t b) {
        // Row r = ring, column c: the point fired at column c, laser r.
        const std::size_t r = i / cols, c = i % cols;
        const std::size_t fired = c * 16 + r;
        if (nan_point[i]) {
          putXyz(m, b, Eigen::Vector3f(kNaN, kNaN, kNaN));
          put<float>(m, b + 24, (i % 2) ? kNaN : 1e6f);  // garbage, never read
        } else {
          putXyz(m, b, pointOf(i));
          put<float>(m, b + 24, t[fired]);
        }
      },
      /*row_padding=*/6);
  PointTimeInfo info;
  PointVector pts;
  const std::vector<float> got = readBoth(msg, PointTimeOptions(), &info, &pts);
  std::vector<float> expected;
  PointVector expected_pts;
  for (std::size_t i = 0; i < nan_point.size(); ++i) {
    if (nan_point[i]) continue;
    expected.push_back(t[(i % cols) * 16 + i / cols]);
    expected_pts.push_back(pointOf(i));
  }
  ASSERT_EQ(got.size(), expected.size());
  ASSERT_EQ(pts.size(), expected_pts.size());
  for (std::size_t i = 0; i < got.size(); ++i) {
    ASSERT_EQ(got[i], expected[i]) << i;
    ASSERT_EQ(pts[i], expected_pts[i]) << i;  // the i-th point is the one of the i-th time
  }
}

TEST(PointTimes, OusterOrganizedDestaggered) {
  // ouster_ros: height = beams, width = columns, t = column timestamp − scan timestamp [ns];
  // destaggered rows are shifted by their own pixel shift, so t is not monotone along a row.
  // Zero-range points are (0, 0, 0), kept (finite) by readPointCloud2; one NaN point.
  const std::uint32_t beams = 16, cols = 64;
  std::vector<std::uint32_t> col_ns(cols);
  for (std::uint32_t c = 0; c < cols; ++c) col_ns[c] = c * 1562500u + (c % 3);  // 10 Hz, jitter
  const Layout layout = ouster48();
  std::vector<std::uint32_t> t_of(beams * cols);
  const sensor_msgs::PointCloud2 msg =
      build(layout, cols, beams, [&](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t b) {
        const std::size_t u = i / cols, v = i % cols;
        const std::size_t shift = (u % 4) * 6;  // the row's pixel shift
        const std::size_t source_col = (v + cols - shift) % cols;
        t_of[i] = col_ns[source_col];
        const bool zero = (i % 11) == 0;
        putXyz(m, b, zero ? Eigen::Vector3f::Zero() : pointOf(i));
        if (i == 77) putXyz(m, b, Eigen::Vector3f(kNaN, 0.0f, 0.0f));
        put<float>(m, b + 16, 100.0f);
        put<std::uint32_t>(m, b + 20, t_of[i]);
        put<std::uint16_t>(m, b + 24, 7);
        put<std::uint16_t>(m, b + 26, static_cast<std::uint16_t>(u));
        put<std::uint16_t>(m, b + 28, 9);
        put<std::uint32_t>(m, b + 32, 12345);
      });
  PointTimeInfo info;
  const std::vector<float> got = readBoth(msg, PointTimeOptions(), &info);
  std::vector<float> expected;
  for (std::size_t i = 0; i < t_of.size(); ++i) {
    if (i == 77) continue;
    expected.push_back(static_cast<float>(1e-9 * static_cast<double>(t_of[i])));
  }
  ASSERT_EQ(got.size(), expected.size());
  for (std::size_t i = 0; i < got.size(); ++i) ASSERT_EQ(got[i], expected[i]) << i;
  EXPECT_EQ(info.field, "t");
  EXPECT_EQ(info.driver, "ouster");
  EXPECT_EQ(info.datatype, PointField::UINT32);
  EXPECT_EQ(info.unit, PointTimeInfo::Unit::kNanoseconds);
  EXPECT_EQ(info.origin, PointTimeInfo::Origin::kRelative);
  EXPECT_EQ(info.stamp, PointTimeInfo::Instant::kStart);
  EXPECT_EQ(info.min, 0.0);
  EXPECT_NEAR(info.max, 63 * 1.5625e-3, 1e-8);
}

TEST(PointTimes, HesaiAbsoluteSecondsStampedAtTheFirstPoint) {
  // HesaiLidar_ROS_2.0: timestamp = absolute seconds, header stamp = the first point's.
  const std::size_t n = 3200;
  const std::vector<float> rel = vlp16Times(n, 0.0);
  const Layout layout = hesai26();
  const sensor_msgs::PointCloud2 msg =
      build(layout, static_cast<std::uint32_t>(n), 1,
            [&](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t b) {
              putXyz(m, b, pointOf(i));
              put<float>(m, b + 12, 3.0f);
              put<std::uint16_t>(m, b + 16, static_cast<std::uint16_t>(i % 32));
              put<double>(m, b + 18, kStamp + static_cast<double>(rel[i]));
            });
  PointTimeInfo info;
  const std::vector<float> got = readBoth(msg, PointTimeOptions(), &info);
  ASSERT_EQ(got.size(), n);
  for (std::size_t i = 0; i < n; ++i) {
    // A double near 1.7e9 s resolves 0.24 µs: the driver's own precision.
    ASSERT_NEAR(got[i], rel[i], 2.5e-7) << i;
  }
  EXPECT_EQ(info.field, "timestamp");
  EXPECT_EQ(info.driver, "hesai/robosense");
  EXPECT_EQ(info.unit, PointTimeInfo::Unit::kSeconds);
  EXPECT_EQ(info.origin, PointTimeInfo::Origin::kAbsolute);
  EXPECT_EQ(info.stamp, PointTimeInfo::Instant::kStart);
  EXPECT_NEAR(info.min, 0.0, 2.5e-7);
}

TEST(PointTimes, RobosenseOrganizedStampedAtTheLastPoint) {
  // rslidar_sdk XYZIRT, send_by_rows false: width = rings, height = columns; ts_first_point
  // false: the header stamp is the last point's timestamp (absolute seconds).
  const std::uint32_t rings = 16, cols = 120;
  const std::size_t n = rings * cols;
  const std::vector<float> rel = vlp16Times(n, 0.0);
  const double last = rel.back();
  const double stamp_last = kStamp;  // the header stamp is the last point's
  const sensor_msgs::PointCloud2 msg =
      build(hesai26(), rings, cols, [&](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t b) {
        putXyz(m, b, (i % 13 == 5) ? Eigen::Vector3f(kNaN, kNaN, kNaN) : pointOf(i));
        put<float>(m, b + 12, 3.0f);
        put<std::uint16_t>(m, b + 16, static_cast<std::uint16_t>(i % rings));
        put<double>(m, b + 18, stamp_last - last + static_cast<double>(rel[i]));
      });
  for (StampAt at : {StampAt::kAuto, StampAt::kEnd, StampAt::kStart}) {
    PointTimeOptions o;
    o.stamp_at = at;
    PointTimeInfo info;
    const std::vector<float> got = readBoth(msg, o, &info);
    std::size_t j = 0;
    for (std::size_t i = 0; i < n; ++i) {
      if (i % 13 == 5) continue;
      ASSERT_NEAR(got[j], static_cast<double>(rel[i]) - last, 2.5e-7) << i;
      ++j;
    }
    EXPECT_EQ(j, got.size());
    EXPECT_EQ(info.origin, PointTimeInfo::Origin::kAbsolute);
    EXPECT_EQ(info.stamp, PointTimeInfo::Instant::kEnd);
    EXPECT_EQ(info.shift, 0.0);  // absolute times are never shifted
    // Told the stamp is the start, the absolute times contradict it: a warning.
    EXPECT_EQ(info.warning.empty(), at != StampAt::kStart) << info.warning;
  }
}

TEST(PointTimes, LivoxDriver2AbsoluteNanoseconds) {
  // livox_ros_driver2: timestamp = absolute time in ns as a double; the header stamp is the
  // frame's base time (its first point), ~100 µs between packets of 96 points.
  const std::size_t n = 9600;
  std::vector<std::int64_t> ns(n);
  for (std::size_t i = 0; i < n; ++i) ns[i] = kStampNs + static_cast<std::int64_t>(i) * 10417;
  const sensor_msgs::PointCloud2 msg =
      build(livox2(), static_cast<std::uint32_t>(n), 1,
            [&](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t b) {
              putXyz(m, b, pointOf(i));
              put<float>(m, b + 12, 50.0f);
              put<std::uint8_t>(m, b + 16, 0);
              put<std::uint8_t>(m, b + 17, static_cast<std::uint8_t>(i % 4));
              put<double>(m, b + 18, static_cast<double>(ns[i]));
            });
  PointTimeInfo info;
  const std::vector<float> got = readBoth(msg, PointTimeOptions(), &info);
  ASSERT_EQ(got.size(), n);
  for (std::size_t i = 0; i < n; ++i) {
    // Exactly what the double holds (a double near 1.7e18 resolves 256 ns) ...
    const std::int64_t held = static_cast<std::int64_t>(static_cast<double>(ns[i]));
    ASSERT_EQ(got[i], static_cast<float>(1e-9 * static_cast<double>(held - kStampNs))) << i;
    // ... within 128 ns of the time meant (and the float's rounding).
    ASSERT_NEAR(got[i], 1e-9 * static_cast<double>(ns[i] - kStampNs), 1.4e-7) << i;
  }
  EXPECT_EQ(info.driver, "livox_ros_driver2");
  EXPECT_EQ(info.unit, PointTimeInfo::Unit::kNanoseconds);
  EXPECT_EQ(info.origin, PointTimeInfo::Origin::kAbsolute);
  EXPECT_EQ(info.stamp, PointTimeInfo::Instant::kStart);
}

TEST(PointTimes, LivoxCustomMsgOffsetTime) {
  const std::size_t n = 2400;
  std::vector<std::uint32_t> off(n);
  for (std::size_t i = 0; i < n; ++i) off[i] = static_cast<std::uint32_t>(i) * 41667u;
  const sensor_msgs::PointCloud2 msg =
      build(livoxCustom(), static_cast<std::uint32_t>(n), 1,
            [&](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t b) {
              putXyz(m, b, pointOf(i));
              put<std::uint32_t>(m, b + 18, off[i]);
            });
  PointTimeInfo info;
  const std::vector<float> got = readBoth(msg, PointTimeOptions(), &info);
  ASSERT_EQ(got.size(), n);
  for (std::size_t i = 0; i < n; ++i) {
    ASSERT_EQ(got[i], static_cast<float>(1e-9 * static_cast<double>(off[i]))) << i;
  }
  EXPECT_EQ(info.field, "offset_time");
  EXPECT_EQ(info.driver, "livox (CustomMsg)");
  EXPECT_EQ(info.unit, PointTimeInfo::Unit::kNanoseconds);
  EXPECT_EQ(info.origin, PointTimeInfo::Origin::kRelative);
}

TEST(PointTimes, Float64RelativeSecondsAndTheNearerReading) {
  // A FLOAT64 `timestamp` of relative seconds is read as such ...
  const std::vector<float> rel = vlp16Times(800, 0.0);
  Layout layout = hesai26();
  auto cloud = [&](double offset, const Layout& l) {
    return build(l, 800, 1, [&](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t b) {
      putXyz(m, b, pointOf(i));
      put<double>(m, b + 18, offset + static_cast<double>(rel[i]));
    });
  };
  PointTimeInfo info;
  std::vector<float> got = readBoth(cloud(0.0, layout), PointTimeOptions(), &info);
  for (std::size_t i = 0; i < rel.size(); ++i) ASSERT_EQ(got[i], rel[i]) << i;
  EXPECT_EQ(info.origin, PointTimeInfo::Origin::kRelative);
  EXPECT_EQ(info.driver, "relative float64");
  // ... and so is a FLOAT64 `time`.
  layout.fields[5].name = "time";
  got = readBoth(cloud(0.0, layout), PointTimeOptions(), &info);
  EXPECT_EQ(info.field, "time");
  EXPECT_EQ(info.driver, "float64 time");
  for (std::size_t i = 0; i < rel.size(); ++i) ASSERT_EQ(got[i], rel[i]) << i;
  // With a stamp near 0 (simulated time), absolute and relative readings are both within the
  // window: the nearer one wins.
  sensor_msgs::PointCloud2 msg = cloud(0.0, hesai26());
  msg.header.stamp = ros::Time(0, 500000000);  // 0.5 s: values near 0, not near 0.5
  got = readBoth(msg, PointTimeOptions(), &info);
  EXPECT_EQ(info.origin, PointTimeInfo::Origin::kRelative);
  msg = cloud(0.5, hesai26());  // values near 0.5 = the stamp: absolute
  msg.header.stamp = ros::Time(0, 500000000);
  got = readBoth(msg, PointTimeOptions(), &info);
  EXPECT_EQ(info.origin, PointTimeInfo::Origin::kAbsolute);
  for (std::size_t i = 0; i < rel.size(); ++i) ASSERT_NEAR(got[i], rel[i], 1e-9) << i;
}

TEST(PointTimes, NoTimeFieldIsNotAnError) {
  PointVector p = {{1.0f, 2.0f, 3.0f}, {4.0f, 5.0f, 6.0f}};
  sensor_msgs::PointCloud2 msg;
  writePointCloud2(p, Eigen::Isometry3d::Identity(), std_msgs::Header(), &msg);
  PointTimeInfo info;
  std::vector<float> times = {1.0f};
  EXPECT_EQ(readPointTimes(msg, PointTimeOptions(), &times, &info), "");
  EXPECT_TRUE(times.empty());
  EXPECT_EQ(info.field, "");
  EXPECT_EQ(info.driver, "none");
  EXPECT_EQ(describe(info), "no per-point time field");
  // A cloud without points: nothing to read, whatever its fields.
  sensor_msgs::PointCloud2 empty = velodyneCloud({}, velodyne22(), 0, 1);
  EXPECT_EQ(readPointTimes(empty, PointTimeOptions(), &times, &info), "");
  EXPECT_TRUE(times.empty());
  // Every point non-finite: no time read.
  const sensor_msgs::PointCloud2 all_nan =
      build(velodyne22(), 3, 1, [&](sensor_msgs::PointCloud2* m, std::size_t, std::size_t b) {
        putXyz(m, b, Eigen::Vector3f(kNaN, 1.0f, 1.0f));
        put<float>(m, b + 18, kNaN);
      });
  EXPECT_EQ(readPointTimes(all_nan, PointTimeOptions(), &times, &info), "");
  EXPECT_TRUE(times.empty());
  EXPECT_EQ(info.field, "time");
}

TEST(PointTimes, FieldChoice) {
  // `t` before `time`: an Ouster-like cloud that also carries a float time.
  Layout l = ouster48();
  l.fields.push_back(pointField("time", 36, PointField::FLOAT32));
  const sensor_msgs::PointCloud2 msg =
      build(l, 4, 1, [&](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t b) {
        putXyz(m, b, pointOf(i));
        put<std::uint32_t>(m, b + 20, static_cast<std::uint32_t>(i) * 1000000u);
        put<std::uint32_t>(m, b + 32, static_cast<std::uint32_t>(i) * 1000u);
        put<float>(m, b + 36, 0.05f);
      });
  PointTimeInfo info;
  std::vector<float> got = readBoth(msg, PointTimeOptions(), &info);
  EXPECT_EQ(info.field, "t");
  EXPECT_EQ(got[3], static_cast<float>(3e-3));
  // Asked for by name.
  PointTimeOptions o;
  o.field = "time";
  got = readBoth(msg, o, &info);
  EXPECT_EQ(info.field, "time");
  EXPECT_EQ(info.driver, "custom");
  EXPECT_EQ(got[0], 0.05f);
  o.field = "range";  // UINT32 at 32: read as ns
  got = readBoth(msg, o, &info);
  EXPECT_EQ(info.unit, PointTimeInfo::Unit::kNanoseconds);
  o.field = "ring";  // UINT16: not a time datatype
  expectRefused(msg, o, "datatype");
  o.field = "stamp";
  expectRefused(msg, o, "missing");
  // A valid `t` does not excuse a `time` of another datatype.
  Layout bad = ouster48();
  bad.fields.push_back(pointField("time", 36, PointField::UINT16));
  expectRefused(build(bad, 2, 1, [](sensor_msgs::PointCloud2*, std::size_t, std::size_t) {}),
                PointTimeOptions(), "time field 'time' has datatype 4 (UINT16)");
}

TEST(PointTimes, AllEqualTimesAreAcceptedWithAWarning) {
  const sensor_msgs::PointCloud2 msg =
      velodyneCloud(std::vector<float>(64, 0.0f), velodyne22(), 64, 1);
  PointTimeInfo info;
  const std::vector<float> got = readBoth(msg, PointTimeOptions(), &info);
  EXPECT_EQ(got.size(), 64u);
  EXPECT_EQ(info.span, 0.0);
  EXPECT_NE(info.warning, "");
}

TEST(PointTimes, MalformedTimeFieldsAreRefused) {
  const std::vector<float> t = vlp16Times(160, 0.0);
  const PointTimeOptions o;
  // A NaN (or infinite) time on a point readPointCloud2 keeps ...
  for (float bad : {kNaN, std::numeric_limits<float>::infinity()}) {
    std::vector<float> tb = t;
    tb[17] = bad;
    expectRefused(velodyneCloud(tb, velodyne22(), 160, 1), o, "non-finite");
  }
  // ... but not on a point it skips.
  {
    std::vector<float> tb = t;
    tb[17] = kNaN;
    sensor_msgs::PointCloud2 msg = velodyneCloud(tb, velodyne22(), 160, 1);
    put<float>(&msg, 17 * 22 + 4, kNaN);  // y of point 17
    PointTimeInfo info;
    EXPECT_EQ(readBoth(msg, o, &info).size(), 159u);
  }
  // A 10 s span.
  {
    std::vector<float> tb = t;
    tb[100] = 10.0f;
    expectRefused(velodyneCloud(tb, velodyne22(), 160, 1), o, "spans");
  }
  // Times beyond max_sweep_duration from the stamp, though spanning little.
  {
    std::vector<float> tb = t;
    for (float& x : tb) x += 0.25f;
    expectRefused(velodyneCloud(tb, velodyne22(), 160, 1), o, "farther than");
    PointTimeOptions wide;
    wide.max_sweep_duration = 0.3;
    PointTimeInfo info;
    EXPECT_EQ(readBoth(velodyneCloud(tb, velodyne22(), 160, 1), wide, &info).size(), 160u);
  }
  // Wrong datatypes for the drivers' names, and a count other than 1.
  struct Bad {
    Layout layout;
    std::string name;
    std::uint8_t datatype;
    std::uint32_t count;
    std::string what;
  };
  const Bad bads[] = {
      {velodyne22(), "time", PointField::UINT16, 1, "datatype 4"},
      {velodyne22(), "time", PointField::INT32, 1, "datatype 5"},
      {velodyne22(), "time", 0, 1, "datatype 0"},
      {velodyne22(), "time", 200, 1, "datatype 200"},
      {velodyne22(), "time", PointField::FLOAT32, 2, "count 2"},
      {velodyne22(), "time", PointField::FLOAT32, 0, "count 0"},
      {ouster48(), "t", PointField::FLOAT32, 1, "datatype 7"},
      {ouster48(), "t", PointField::UINT16, 1, "datatype 4"},
      {hesai26(), "timestamp", PointField::FLOAT32, 1, "datatype 7"},
      {hesai26(), "timestamp", PointField::UINT32, 1, "datatype 6"},
      {livoxCustom(), "offset_time", PointField::FLOAT32, 1, "datatype 7"},
  };
  for (const Bad& b : bads) {
    Layout l = b.layout;
    for (auto& f : l.fields) {
      if (f.name == b.name) {
        f.datatype = b.datatype;
        f.count = b.count;
      }
    }
    SCOPED_TRACE(b.name + " " + b.what);
    expectRefused(build(l, 4, 1,
                        [](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t base) {
                          putXyz(m, base, pointOf(i));
                        }),
                  o, b.what);
  }
  // Offsets reaching beyond point_step.
  for (std::uint32_t off : {19u, 22u, 1000u, 0xFFFFFFFFu}) {
    Layout l = velodyne22();
    l.fields[5].offset = off;
    expectRefused(build(l, 4, 1,
                        [](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t base) {
                          putXyz(m, base, pointOf(i));
                        }),
                  o, "beyond point_step");
  }
  {
    Layout l = hesai26();
    l.fields[5].offset = 19;  // 19 + 8 > 26
    expectRefused(build(l, 4, 1, [](sensor_msgs::PointCloud2*, std::size_t, std::size_t) {}), o,
                  "extends beyond point_step 26");
  }
  // A truncated data array.
  {
    sensor_msgs::PointCloud2 msg = velodyneCloud(t, velodyne22(), 160, 1);
    msg.data.resize(msg.data.size() - 3);
    expectRefused(msg, o, "data holds");
    msg.data.clear();
    expectRefused(msg, o, "data holds");
  }
  // Big-endian, and the other layout errors of readPointCloud2.
  {
    sensor_msgs::PointCloud2 msg = velodyneCloud(t, velodyne22(), 160, 1);
    msg.is_bigendian = true;
    expectRefused(msg, o, "big-endian");
    msg = velodyneCloud(t, velodyne22(), 160, 1);
    msg.row_step = 100;
    expectRefused(msg, o, "row_step");
    msg = velodyneCloud(t, velodyne22(), 160, 1);
    msg.fields[0].name = "q";
    expectRefused(msg, o, "missing field 'x'");
  }
  // Absolute times of another clock: seconds since power-on against an epoch stamp ...
  {
    const sensor_msgs::PointCloud2 msg =
        build(hesai26(), 8, 1, [&](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t b) {
          putXyz(m, b, pointOf(i));
          put<double>(m, b + 18, 4711.25 + 1e-4 * static_cast<double>(i));
        });
    expectRefused(msg, o, "near neither");
  }
  // ... or 0.5 s off the stamp: absolute, but farther than max_sweep_duration.
  {
    const sensor_msgs::PointCloud2 msg =
        build(hesai26(), 8, 1, [&](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t b) {
          putXyz(m, b, pointOf(i));
          put<double>(m, b + 18, kStamp + 0.5 + 1e-4 * static_cast<double>(i));
        });
    expectRefused(msg, o, "farther than");
  }
  // Invalid options.
  PointTimeOptions bad_o;
  bad_o.max_sweep_duration = 0.0;
  expectRefused(velodyneCloud(t, velodyne22(), 160, 1), bad_o, "invalid point time options");
  bad_o = PointTimeOptions();
  bad_o.absolute_window = std::numeric_limits<double>::quiet_NaN();
  expectRefused(velodyneCloud(t, velodyne22(), 160, 1), bad_o, "invalid point time options");
  bad_o = PointTimeOptions();
  bad_o.stamp_tolerance = -1.0;
  expectRefused(velodyneCloud(t, velodyne22(), 160, 1), bad_o, "invalid point time options");
}

TEST(PointTimes, AlignmentWithReadPointCloud2UnderRandomNonFinitePoints) {
  std::mt19937 rng(11);
  for (int trial = 0; trial < 50; ++trial) {
    const std::uint32_t w = 1 + rng() % 40, h = 1 + rng() % 5;
    const std::size_t n = static_cast<std::size_t>(w) * h;
    std::vector<float> t(n);
    PointVector p(n);
    for (std::size_t i = 0; i < n; ++i) {
      t[i] = 1e-4f * static_cast<float>(rng() % 1000);
      p[i] = pointOf(i);
      const unsigned k = rng() % 10;
      if (k == 0) p[i].x() = kNaN;
      if (k == 1) p[i].z() = -std::numeric_limits<float>::infinity();
      if (k <= 1 && rng() % 2) t[i] = kNaN;  // a skipped point's time may be anything
    }
    const sensor_msgs::PointCloud2 msg = build(
        velodyne32(), w, h,
        [&](sensor_msgs::PointCloud2* m, std::size_t i, std::size_t b) {
          putXyz(m, b, p[i]);
          put<float>(m, b + 24, t[i]);
        },
        rng() % 9);
    PointTimeInfo info;
    PointVector pts;
    const std::vector<float> got = readBoth(msg, PointTimeOptions(), &info, &pts);
    std::size_t j = 0;
    for (std::size_t i = 0; i < n; ++i) {
      if (!p[i].allFinite()) continue;
      ASSERT_LT(j, got.size());
      ASSERT_EQ(pts[j], p[i]);
      ASSERT_EQ(got[j], t[i]);
      ++j;
    }
    ASSERT_EQ(j, got.size());
  }
}

TEST(PointTimes, RandomLayoutsNeverCrash) {
  // Random layouts, datatypes, counts, offsets, steps and data sizes: an error leaves `times`
  // empty; a success returns one time per point readPointCloud2 returns.
  std::mt19937 rng(2024);
  const char* names[] = {"x", "y", "z", "t", "time", "timestamp", "offset_time", "ring"};
  std::size_t accepted = 0;
  for (int trial = 0; trial < 3000; ++trial) {
    sensor_msgs::PointCloud2 msg;
    msg.header.stamp = ros::Time(kSec, kNsec);
    msg.width = rng() % 6;
    msg.height = rng() % 3;
    msg.point_step = rng() % 40;
    msg.row_step = msg.width * msg.point_step + rng() % 5 - (rng() % 7 == 0 ? 3 : 0);
    msg.is_bigendian = rng() % 20 == 0;
    // A third of the clouds are plausible: valid x, y, z and (mostly) a FLOAT32 `time` first,
    // small float values everywhere; the random fields come after them.
    const bool plausible = rng() % 3 == 0;
    if (plausible) {
      msg.point_step = 16 + rng() % 24;
      msg.row_step = msg.width * msg.point_step + rng() % 5;
      msg.fields.push_back(pointField("x", 0, PointField::FLOAT32));
      msg.fields.push_back(pointField("y", 4, PointField::FLOAT32));
      msg.fields.push_back(pointField("z", 8, PointField::FLOAT32));
      if (rng() % 4 != 0) msg.fields.push_back(pointField("time", 12, PointField::FLOAT32));
    }
    const int n_fields = rng() % (plausible ? 3 : 7);
    for (int f = 0; f < n_fields; ++f) {
      const std::uint8_t dt = static_cast<std::uint8_t>(rng() % 10);
      const std::uint32_t off = rng() % 8 == 0 ? 0xFFFFFFF0u + rng() % 16 : rng() % 40;
      msg.fields.push_back(pointField(names[rng() % 8], off, dt, rng() % 6 == 0 ? 2 : 1));
    }
    if (!plausible && rng() % 2) {  // valid xyz, after the random fields
      msg.fields.push_back(pointField("x", 0, PointField::FLOAT32));
      msg.fields.push_back(pointField("y", 4, PointField::FLOAT32));
      msg.fields.push_back(pointField("z", 8, PointField::FLOAT32));
    }
    const std::uint64_t size = static_cast<std::uint64_t>(msg.row_step) * msg.height;
    if (size > (1u << 16)) {
      msg.data.resize(rng() % 64);  // an underflowed row_step: a short array
    } else {
      msg.data.resize(rng() % 4 == 0 ? rng() % (size + 1) : size);
    }
    for (auto& byte : msg.data) byte = static_cast<std::uint8_t>(rng());
    if (plausible) {
      for (std::size_t b = 0; b + 4 <= msg.data.size(); b += 4) {
        const float v = 1e-3f * static_cast<float>(rng() % 100);
        std::memcpy(msg.data.data() + b, &v, sizeof v);
      }
    }
    PointTimeOptions o;
    o.stamp_at = static_cast<StampAt>(rng() % 3);
    std::vector<float> times = {9.0f};
    PointTimeInfo info;
    const std::string err = readPointTimes(msg, o, &times, &info);
    PointVector pts;
    const std::string err_xyz = readPointCloud2(msg, &pts, nullptr);
    if (!err_xyz.empty()) {
      EXPECT_EQ(err, err_xyz);  // the same layout errors, word for word
    }
    if (!err.empty()) {
      EXPECT_TRUE(times.empty()) << err;
    } else {
      EXPECT_EQ(err_xyz, "");
      if (!info.field.empty()) {
        EXPECT_EQ(times.size(), pts.size());
        ++accepted;
      } else {
        EXPECT_TRUE(times.empty());
      }
      for (float x : times) EXPECT_TRUE(std::isfinite(x));
    }
  }
  std::printf("random layouts: %zu of 3000 accepted with a time field\n", accepted);
  EXPECT_GT(accepted, 50u);
}
