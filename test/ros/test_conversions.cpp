// readPointCloud2 on valid clouds (exact values) and the Eigen ⇄ message conversions. No master.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "cloud_builder.hpp"
#include "ll3d_aligner/core/voxel_grid.hpp"
#include "ll3d_aligner/ros/conversions.hpp"

using namespace ll3d_aligner;
using ll3d_aligner::test::makeCloud;

namespace {

PointVector samplePoints(std::size_t n) {
  PointVector p;
  for (std::size_t i = 0; i < n; ++i) {
    const float f = static_cast<float>(i);
    p.emplace_back(0.5f * f - 3.25f, -1.0f / (f + 1.0f), 1e3f + 0.125f * f);
  }
  return p;
}

}  // namespace

TEST(ReadPointCloud2, Float32WithExtraFieldsAndPadding) {
  const PointVector in = samplePoints(12);
  const sensor_msgs::PointCloud2 msg = makeCloud(in, 4, 3, false, /*row_padding=*/20);
  ASSERT_EQ(msg.row_step, 4u * 32u + 20u);
  PointVector out;
  std::size_t skipped = 99;
  EXPECT_EQ(readPointCloud2(msg, &out, &skipped), "");
  EXPECT_EQ(skipped, 0u);
  ASSERT_EQ(out.size(), in.size());
  for (std::size_t i = 0; i < in.size(); ++i) {
    EXPECT_EQ(out[i], in[i]) << "point " << i;  // exact: float copied bit for bit
  }
}

TEST(ReadPointCloud2, Float64FieldsInAnyOrder) {
  const PointVector in = samplePoints(10);
  const sensor_msgs::PointCloud2 msg = makeCloud(in, 5, 2, true, /*row_padding=*/3);
  PointVector out;
  std::size_t skipped = 99;
  EXPECT_EQ(readPointCloud2(msg, &out, &skipped), "");
  EXPECT_EQ(skipped, 0u);
  ASSERT_EQ(out.size(), in.size());
  for (std::size_t i = 0; i < in.size(); ++i) {
    // float → double → float is exact.
    EXPECT_EQ(out[i], in[i]) << "point " << i;
  }
}

TEST(ReadPointCloud2, Float64BeyondFloatRangeIsSkipped) {
  PointVector in = samplePoints(3);
  sensor_msgs::PointCloud2 msg = makeCloud(in, 3, 1, true);
  ll3d_aligner::test::put<double>(&msg, 1 * msg.point_step + 16, 1e300);  // x of point 1
  PointVector out;
  std::size_t skipped = 0;
  EXPECT_EQ(readPointCloud2(msg, &out, &skipped), "");
  EXPECT_EQ(skipped, 1u);
  ASSERT_EQ(out.size(), 2u);
  EXPECT_EQ(out[0], in[0]);
  EXPECT_EQ(out[1], in[2]);
}

TEST(ReadPointCloud2, SkipsNonFinitePoints) {
  PointVector in = samplePoints(6);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  in[1].x() = nan;
  in[3].z() = -inf;
  in[4].y() = inf;
  const sensor_msgs::PointCloud2 msg = makeCloud(in, 6, 1);
  PointVector out;
  std::size_t skipped = 0;
  EXPECT_EQ(readPointCloud2(msg, &out, &skipped), "");
  EXPECT_EQ(skipped, 3u);
  ASSERT_EQ(out.size(), 3u);
  EXPECT_EQ(out[0], in[0]);
  EXPECT_EQ(out[1], in[2]);
  EXPECT_EQ(out[2], in[5]);
  // The counter is optional.
  EXPECT_EQ(readPointCloud2(msg, &out, nullptr), "");
  EXPECT_EQ(out.size(), 3u);
}

TEST(ReadPointCloud2, KeepsTheLargestFiniteFloats) {
  // Finite coordinates whose sum overflows to inf (a finiteness test on the sum would drop them),
  // in both the FLOAT32 and the FLOAT64 layout.
  PointVector in = samplePoints(3);
  const float big = 2e38f;  // 3 big > FLT_MAX; within the FLOAT64 reader's 3e38 bound
  in[1] = Eigen::Vector3f(big, big, big);
  in[2] = Eigen::Vector3f(-big, -big, std::numeric_limits<float>::denorm_min());
  for (const bool float64 : {false, true}) {
    const sensor_msgs::PointCloud2 msg = makeCloud(in, 3, 1, float64);
    PointVector out;
    std::size_t skipped = 99;
    EXPECT_EQ(readPointCloud2(msg, &out, &skipped), "");
    EXPECT_EQ(skipped, 0u);
    ASSERT_EQ(out.size(), 3u);
    for (std::size_t i = 0; i < 3; ++i) EXPECT_EQ(out[i], in[i]) << "point " << i;
  }
}

TEST(ReadPointCloud2, ClearsTheOutput) {
  const sensor_msgs::PointCloud2 msg = makeCloud(samplePoints(2), 2, 1);
  PointVector out = samplePoints(50);
  EXPECT_EQ(readPointCloud2(msg, &out, nullptr), "");
  EXPECT_EQ(out.size(), 2u);
}

TEST(WritePointCloud2, RoundTripsThroughTheTransform) {
  const PointVector in = samplePoints(7);
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(1.0, -2.0, 0.5);
  std_msgs::Header h;
  h.frame_id = "grid";
  h.stamp = ros::Time(12, 34);
  sensor_msgs::PointCloud2 msg;
  writePointCloud2(in, T, h, &msg);
  EXPECT_EQ(msg.header.frame_id, "grid");
  EXPECT_EQ(msg.header.stamp, ros::Time(12, 34));
  EXPECT_EQ(msg.width, 7u);
  EXPECT_EQ(msg.height, 1u);
  PointVector out;
  ASSERT_EQ(readPointCloud2(msg, &out, nullptr), "");
  ASSERT_EQ(out.size(), in.size());
  for (std::size_t i = 0; i < in.size(); ++i) {
    EXPECT_LT((out[i].cast<double>() - T * in[i].cast<double>()).norm(), 1e-3);
  }
}

TEST(Transforms, RoundTrip) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(2.5, Eigen::Vector3d(-1, 0.5, 3).normalized()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(10.0, -20.0, 30.0);
  EXPECT_TRUE(toEigen(toTransformMsg(T)).isApprox(T, 1e-12));
  EXPECT_TRUE(toEigen(toPoseMsg(T)).isApprox(T, 1e-12));
  const geometry_msgs::Transform m = toTransformMsg(T);
  EXPECT_DOUBLE_EQ(m.translation.x, 10.0);
  EXPECT_DOUBLE_EQ(m.translation.y, -20.0);
  EXPECT_DOUBLE_EQ(m.translation.z, 30.0);
}

TEST(Transforms, NormalizesTheQuaternion) {
  geometry_msgs::Transform m;
  m.rotation.w = 2.0;  // identity, scaled
  const Eigen::Isometry3d T = toEigen(m);
  EXPECT_TRUE(T.linear().isApprox(Eigen::Matrix3d::Identity(), 1e-12));
  geometry_msgs::Pose p;
  p.orientation.z = 3.0;  // 180° about z, scaled
  const Eigen::Isometry3d P = toEigen(p);
  EXPECT_TRUE(P.linear().isApprox(
      Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitZ()).toRotationMatrix(), 1e-12));
}

TEST(SurfelMarker, SquaresInTheirPlanesOnePerSurfel) {
  GridParams params;
  VoxelGrid grid(params);
  std_msgs::Header header;
  header.frame_id = "grid";
  header.stamp.sec = 7;
  visualization_msgs::Marker m;
  surfelMarker(grid, header, &m);
  EXPECT_EQ(m.action, visualization_msgs::Marker::DELETE);  // no surfel: the old one removed
  EXPECT_TRUE(m.points.empty());

  // The plane z = 0.3 over 3 x 2 m, points every 5 cm: every touched voxel holds a surfel.
  PointVector points;
  for (int i = 0; i < 60; ++i) {
    for (int j = 0; j < 40; ++j) points.emplace_back(0.05f * i, 0.05f * j, 0.3f);
  }
  grid.insert(points, Eigen::Isometry3d::Identity());
  ASSERT_GT(grid.numSurfels(), 0u);
  surfelMarker(grid, header, &m);
  EXPECT_EQ(m.header.frame_id, "grid");
  EXPECT_EQ(m.header.stamp.sec, 7u);
  EXPECT_EQ(m.ns, "surfels");
  EXPECT_EQ(m.type, visualization_msgs::Marker::TRIANGLE_LIST);
  EXPECT_EQ(m.action, visualization_msgs::Marker::ADD);
  ASSERT_EQ(m.points.size(), 6 * grid.numSurfels());
  ASSERT_EQ(m.colors.size(), m.points.size());
  const double half = 0.4 * grid.voxelSize();
  for (std::size_t k = 0; k < m.points.size(); k += 6) {
    Eigen::Vector3d mean = Eigen::Vector3d::Zero();
    for (std::size_t i = k; i < k + 6; ++i) {
      EXPECT_NEAR(m.points[i].z, 0.3, 1e-6) << "corner " << i << " off the plane";
      EXPECT_NEAR(m.colors[i].b, 1.0, 1e-6);  // |normal| = z: blue
      EXPECT_NEAR(m.colors[i].r + m.colors[i].g, 0.0, 1e-3);
      mean += Eigen::Vector3d(m.points[i].x, m.points[i].y, m.points[i].z);
    }
    // Two triangles of a square of side 2·half: corners 0 and 2 (and 3 and 4) are the diagonal.
    const Eigen::Vector3d p0(m.points[k].x, m.points[k].y, m.points[k].z);
    const Eigen::Vector3d p2(m.points[k + 2].x, m.points[k + 2].y, m.points[k + 2].z);
    EXPECT_NEAR((p2 - p0).norm(), 2.0 * std::sqrt(2.0) * half, 1e-6);
    mean /= 6.0;
    // The square's centre (its voxel's mean on the plane) lies in a voxel with a surfel.
    EXPECT_TRUE(grid.surfelPlaneAt(mean).has_value()) << "square " << k / 6;
  }
}
