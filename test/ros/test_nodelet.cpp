// rostest: AlignerNodelet in a manager tracks a synthetic drive. Checks the *values* of
// grid → velodyne on tf against the truth, the debug outputs, /diagnostics and ~reset.
//
// Frames: the test publishes local_utm → velodyne (the true pose, z up); the nodelet runs with
// publish_child_frame = local_utm and so publishes grid → local_utm (the one-parent rule of
// frames.md); grid → velodyne is then looked up through the chain.
#include <gtest/gtest.h>

#include <mutex>

#include <geometry_msgs/PoseStamped.h>
#include <nav_msgs/Path.h>
#include <std_srvs/Trigger.h>
#include <tf2_msgs/TFMessage.h>
#include <tf2_ros/transform_listener.h>
#include <visualization_msgs/MarkerArray.h>

#include "ros_test_helpers.hpp"

using namespace ll3d_aligner;
using namespace ll3d_aligner::test;

namespace {

class NodeletTest : public ::testing::Test {
 protected:
  NodeletTest() : listener_(buffer_), diag_(nh_) {
    pub_ = nh_.advertise<sensor_msgs::PointCloud2>("points", 2);
    tf_pub_ = nh_.advertise<tf2_msgs::TFMessage>("/tf", 100);
  }
  void waitForSubscriber() { ASSERT_TRUE(waitForNodeletConnections(nh_, pub_, tf_pub_)); }
  // Publishes the gravity tf (local_utm → velodyne = world_from_sensor) and the sweep.
  void publishSweep(const Eigen::Isometry3d& world_from_sensor, const ros::Time& stamp,
                    std::uint32_t seed) {
    tf2_msgs::TFMessage tf;
    tf.transforms.push_back(stampedTf(world_from_sensor, "local_utm", "velodyne", stamp));
    tf_pub_.publish(tf);
    Eigen::Isometry3d ignored;
    ASSERT_TRUE(waitForTransform(buffer_, "local_utm", "velodyne", stamp, 5.0, &ignored));
    pub_.publish(drive_.sweep(world_from_sensor, stamp, seed));
  }

  ros::NodeHandle nh_;
  tf2_ros::Buffer buffer_;
  tf2_ros::TransformListener listener_;
  DiagnosticsReader diag_;
  ros::Publisher pub_, tf_pub_;
  Drive drive_;
};

}  // namespace

TEST_F(NodeletTest, TracksSyntheticDriveOnTf) {
  Latest<geometry_msgs::PoseStamped> pose_out(nh_, "/aligner/pose");
  Latest<sensor_msgs::PointCloud2> cloud_out(nh_, "/aligner/aligned_cloud");
  Latest<nav_msgs::Path> path_out(nh_, "/aligner/path");
  Latest<visualization_msgs::MarkerArray> surfels_out(nh_, "/aligner/surfels");
  waitForSubscriber();
  ASSERT_TRUE(pose_out.waitConnected(10.0));
  ASSERT_TRUE(cloud_out.waitConnected(10.0));
  ASSERT_TRUE(path_out.waitConnected(10.0));
  ASSERT_TRUE(surfels_out.waitConnected(10.0));

  // 15 sweeps at 10 Hz, 1 m a sweep along x, yawing 0.6°/sweep, sensor tilted (1° roll,
  // -1.5° pitch) so that the levelled grid differs from the first cloud frame.
  const int kSweeps = 15;
  const ros::Time t0 = ros::Time::now();
  Eigen::Isometry3d grid_from_world = Eigen::Isometry3d::Identity();
  double max_t = 0.0, max_r = 0.0;
  Eigen::Isometry3d last;
  for (int k = 0; k < kSweeps; ++k) {
    const Eigen::Isometry3d W = pose(1.0 * k, 0.0, 1.8, 1.0 * kDeg, -1.5 * kDeg, 0.6 * kDeg * k);
    const ros::Time stamp = t0 + ros::Duration(0.1 * k);
    if (k == 0) {
      // The grid starts at the first cloud's origin, levelled: grid_from_cloud0 = R_lev(u0).
      const Eigen::Vector3d u0 = W.linear().transpose() * Eigen::Vector3d::UnitZ();
      Eigen::Isometry3d level = Eigen::Isometry3d::Identity();
      level.linear() = levellingRotation(u0).toRotationMatrix();
      grid_from_world = level * W.inverse();
    }
    publishSweep(W, stamp, 100 + k);
    Eigen::Isometry3d T;
    ASSERT_TRUE(waitForTransform(buffer_, "grid", "velodyne", stamp, 30.0, &T))
        << "no grid -> velodyne at sweep " << k;
    const Eigen::Isometry3d truth = grid_from_world * W;
    const double et = (T.translation() - truth.translation()).norm();
    const double er = rotationErrorDeg(T, truth);
    EXPECT_LT(et, 0.02) << "sweep " << k;
    EXPECT_LT(er, 0.1) << "sweep " << k;
    max_t = std::max(max_t, et);
    max_r = std::max(max_r, er);
    last = T;
  }
  std::printf("[test_nodelet] max error over %d sweeps: %.4f m, %.4f deg\n", kSweeps, max_t, max_r);
  // The last sweep went 14 m: the tf is not a stale identity.
  EXPECT_GT(last.translation().norm(), 13.0);

  // Debug outputs (all subscribed): pose = tf, cloud in grid, bounded path, surfels.
  ASSERT_TRUE(pose_out.waitCount(kSweeps, 30.0)) << pose_out.count();
  ASSERT_TRUE(cloud_out.waitCount(kSweeps, 30.0)) << cloud_out.count();
  ASSERT_TRUE(path_out.waitCount(kSweeps, 30.0)) << path_out.count();
  ASSERT_TRUE(surfels_out.waitCount(1, 30.0));
  ASSERT_TRUE(pose_out.get());
  EXPECT_EQ(pose_out.get()->header.frame_id, "grid");
  EXPECT_EQ(pose_out.get()->header.stamp, t0 + ros::Duration(0.1 * (kSweeps - 1)));
  EXPECT_TRUE(toEigen(pose_out.get()->pose).isApprox(last, 1e-6));
  EXPECT_EQ(pose_out.count(), kSweeps);
  ASSERT_TRUE(cloud_out.get());
  EXPECT_EQ(cloud_out.get()->header.frame_id, "grid");
  EXPECT_GT(cloud_out.get()->width, 30000u);
  PointVector aligned;
  ASSERT_EQ(readPointCloud2(*cloud_out.get(), &aligned, nullptr), "");
  // Aligned points lie around the vehicle in the grid frame; the ground is near z = -1.8.
  std::size_t near_ground = 0;
  for (const auto& p : aligned) near_ground += std::fabs(p.z() + 1.8f) < 0.1f ? 1 : 0;
  EXPECT_GT(near_ground, aligned.size() / 4);
  ASSERT_TRUE(path_out.get());
  EXPECT_EQ(path_out.get()->poses.size(), static_cast<std::size_t>(kSweeps));
  EXPECT_EQ(path_out.get()->header.frame_id, "grid");
  ASSERT_TRUE(surfels_out.get());
  ASSERT_EQ(surfels_out.get()->markers.size(), 1u);
  const visualization_msgs::Marker& m = surfels_out.get()->markers[0];
  EXPECT_EQ(m.type, visualization_msgs::Marker::TRIANGLE_LIST);
  EXPECT_EQ(m.header.frame_id, "grid");
  EXPECT_GT(m.points.size(), 6u * 1000u);
  EXPECT_EQ(m.points.size() % 6, 0u);
  EXPECT_EQ(m.colors.size(), m.points.size());
  // surfels_rate 1 Hz on a 1.4 s drive: at most two publications.
  EXPECT_LE(surfels_out.count(), 2);

  // Diagnostics.
  double v = 0.0;
  EXPECT_TRUE(diag_.waitFor(
      "sweeps processed", [&](double x) { return x >= kSweeps; }, 5.0, &v))
      << v;
  EXPECT_EQ(diag_.get("sweeps aligned"), std::to_string(kSweeps - 1));
  EXPECT_EQ(diag_.get("sweeps rejected"), "0");
  EXPECT_EQ(diag_.get("messages rejected"), "0");
  EXPECT_EQ(diag_.get("frames dropped (aligner busy)"), "0");
  EXPECT_EQ(diag_.get("regularizer"), "on");
  EXPECT_EQ(diag_.get("gravity reference"), "available");
  EXPECT_GT(std::atof(diag_.get("grid surfels").c_str()), 1000.0);
  EXPECT_GT(std::atof(diag_.get("grid memory [bytes]").c_str()), 1e5);
  EXPECT_EQ(diag_.get("__message"), "aligning");
}

TEST_F(NodeletTest, ResetServiceStartsANewGrid) {
  waitForSubscriber();
  ros::ServiceClient reset = nh_.serviceClient<std_srvs::Trigger>("/aligner/reset");
  ASSERT_TRUE(reset.waitForExistence(ros::Duration(10.0)));
  std_srvs::Trigger srv;
  ASSERT_TRUE(reset.call(srv));
  EXPECT_TRUE(srv.response.success);

  // Far from the first drive and later in time: after the reset this sweep starts a new grid at
  // its own origin, levelled.
  const Eigen::Isometry3d W = pose(-20.0, 15.0, 1.8, -2.0 * kDeg, 0.5 * kDeg, 1.0);
  const ros::Time stamp = ros::Time::now() + ros::Duration(5.0);
  publishSweep(W, stamp, 7);
  Eigen::Isometry3d T;
  ASSERT_TRUE(waitForTransform(buffer_, "grid", "velodyne", stamp, 30.0, &T));
  const Eigen::Vector3d u = W.linear().transpose() * Eigen::Vector3d::UnitZ();
  EXPECT_LT(T.translation().norm(), 1e-6);
  EXPECT_LT(
      Eigen::AngleAxisd(T.linear() * levellingRotation(u).toRotationMatrix().transpose()).angle(),
      1e-6);
  // Level: the cloud's up maps to the grid's z.
  EXPECT_GT((T.linear() * u).z(), 1.0 - 1e-9);
  double resets = 0.0;
  EXPECT_TRUE(diag_.waitFor(
      "resets", [](double x) { return x >= 1.0; }, 5.0, &resets));
}

int main(int argc, char** argv) { return runRosTests(argc, argv, "test_nodelet"); }
