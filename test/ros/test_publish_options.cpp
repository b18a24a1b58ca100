// The nodelet's publishing options (test_publish_options.test): `publish_tf: false` publishes the
// pose topics but no tf; `publish_child_frame` whose tf to the cloud frame is missing publishes
// nothing on tf for that sweep, counts it, keeps aligning, and publishes grid → child once the
// tf is there (grid_from_child = grid_from_cloud · child_from_cloud⁻¹).
#include <gtest/gtest.h>

#include <map>
#include <mutex>
#include <string>

#include <geometry_msgs/PoseStamped.h>
#include <ros/ros.h>
#include <tf2_msgs/TFMessage.h>
#include <tf2_ros/static_transform_broadcaster.h>

#include "ros_test_helpers.hpp"

using namespace ll3d_aligner;
using namespace ll3d_aligner::test;

namespace {

// Every tf seen on /tf and /tf_static, counted by parent frame, the last one by (parent, child).
class TfCounter {
 public:
  explicit TfCounter(ros::NodeHandle& nh)
      : sub_(nh.subscribe("/tf", 200, &TfCounter::callback, this)) {}
  int count(const std::string& parent) {
    std::lock_guard<std::mutex> lock(mutex_);
    return counts_[parent];
  }
  bool last(const std::string& parent, const std::string& child, ros::Time* stamp,
            Eigen::Isometry3d* T) {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = last_.find({parent, child});
    if (it == last_.end()) return false;
    *stamp = it->second.header.stamp;
    *T = toEigen(it->second.transform);
    return true;
  }

 private:
  void callback(const tf2_msgs::TFMessageConstPtr& msg) {
    std::lock_guard<std::mutex> lock(mutex_);
    for (const auto& t : msg->transforms) {
      ++counts_[t.header.frame_id];
      last_[{t.header.frame_id, t.child_frame_id}] = t;
    }
  }
  ros::Subscriber sub_;
  std::mutex mutex_;
  std::map<std::string, int> counts_;
  std::map<std::pair<std::string, std::string>, geometry_msgs::TransformStamped> last_;
};

// Sweep k of a straight drive at 10 m/s (1 m a sweep).
Eigen::Isometry3d drivePoseAt(int k) { return pose(1.0 * k, 0.0, 1.8, 0.0, 0.0, 0.002 * k); }

}  // namespace

TEST(PublishOptions, NoTfPublishesThePoseOnly) {
  ros::NodeHandle nh;
  TfCounter tf(nh);
  Latest<geometry_msgs::PoseStamped> poses(nh, "/no_tf/pose", 20);
  DiagnosticsReader diag(nh, "no_tf");
  ros::Publisher pub = nh.advertise<sensor_msgs::PointCloud2>("points_a", 5);
  ASSERT_TRUE(waitUntil([&] { return pub.getNumSubscribers() > 0 && poses.connected(); }, 60.0));
  ASSERT_TRUE(waitForTfPublishers(nh, 2, 60.0));  // both aligners' broadcasters
  Drive drive;
  const ros::Time t0 = ros::Time::now();
  const int kSweeps = 4;
  for (int k = 0; k < kSweeps; ++k) {
    pub.publish(drive.sweep(drivePoseAt(k), t0 + ros::Duration(0.1 * k), 30 + k));
    ASSERT_TRUE(poses.waitCount(k + 1, 30.0)) << "no pose for sweep " << k;
  }
  // Poses came for every sweep, tracked (10 m/s, 1 m a sweep); the tf of each would have been
  // sent before its pose.
  const Eigen::Isometry3d last = toEigen(poses.get()->pose);
  EXPECT_EQ(poses.get()->header.frame_id, "grid_a");
  EXPECT_EQ(poses.get()->header.stamp, t0 + ros::Duration(0.1 * (kSweeps - 1)));
  EXPECT_NEAR(last.translation().x(), 1.0 * (kSweeps - 1), 0.03);
  EXPECT_EQ(tf.count("grid_a"), 0) << "publish_tf false, yet grid_a went out on /tf";
  double aligned = 0.0;
  EXPECT_TRUE(diag.waitFor(
      "sweeps aligned", [](double v) { return v >= kSweeps - 1; }, 10.0, &aligned))
      << aligned;
  EXPECT_EQ(diag.get("tf publish failures"), "0") << diag.names();
}

TEST(PublishOptions, MissingChildFrameTfIsCountedThenPublished) {
  ros::NodeHandle nh;
  TfCounter tf(nh);
  Latest<geometry_msgs::PoseStamped> poses(nh, "/child/pose", 20);
  DiagnosticsReader diag(nh, "child");
  ros::Publisher pub = nh.advertise<sensor_msgs::PointCloud2>("points_b", 5);
  ASSERT_TRUE(waitUntil([&] { return pub.getNumSubscribers() > 0 && poses.connected(); }, 60.0));
  ASSERT_TRUE(waitForTfPublishers(nh, 2, 60.0));
  Drive drive;
  const ros::Time t0 = ros::Time::now();
  // No base_link -> velodyne yet: each sweep is aligned, its pose published, its tf not.
  for (int k = 0; k < 3; ++k) {
    pub.publish(drive.sweep(drivePoseAt(k), t0 + ros::Duration(0.1 * k), 50 + k));
    ASSERT_TRUE(poses.waitCount(k + 1, 30.0)) << "no pose for sweep " << k;
  }
  double failures = 0.0;
  EXPECT_TRUE(diag.waitFor(
      "tf publish failures", [](double v) { return v >= 3.0; }, 10.0, &failures))
      << failures;
  EXPECT_EQ(failures, 3.0);
  EXPECT_EQ(tf.count("grid_b"), 0);
  // The mounting arrives (base_link 1.2 m behind and 1.5 m below the lidar, static): the next
  // sweep's tf is grid -> base_link.
  tf2_ros::StaticTransformBroadcaster static_tf;
  Eigen::Isometry3d base_from_lidar = pose(1.2, 0.0, 1.5, 0.0, 0.0, 0.0);
  static_tf.sendTransform(stampedTf(base_from_lidar, "base_link", "velodyne", ros::Time(0)));
  const ros::Time s3 = t0 + ros::Duration(0.3);
  Eigen::Isometry3d grid_from_base;
  ros::Time stamp;
  bool published = false;
  // The static tf reaches the nodelet's listener asynchronously: the sweep is sent again (one
  // stamp later each time) until grid -> base_link comes (bounded).
  for (int k = 3; k < 12 && !published; ++k) {
    const ros::Time s = t0 + ros::Duration(0.1 * k);
    pub.publish(drive.sweep(drivePoseAt(k), s, 50 + k));
    ASSERT_TRUE(poses.waitCount(k + 1, 30.0)) << "no pose for sweep " << k;
    published =
        waitUntil([&] { return tf.last("grid_b", "base_link", &stamp, &grid_from_base); }, 1.0) &&
        stamp == s;
  }
  ASSERT_TRUE(published) << "grid_b -> base_link never came";
  EXPECT_GE(stamp, s3);
  const Eigen::Isometry3d grid_from_cloud = toEigen(poses.get()->pose);
  const Eigen::Isometry3d expected = grid_from_cloud * base_from_lidar.inverse();
  EXPECT_LT((grid_from_base.translation() - expected.translation()).norm(), 1e-6);
  EXPECT_LT(rotationErrorDeg(grid_from_base, expected), 1e-6);
  EXPECT_EQ(tf.count("grid_b"), 1);
}

int main(int argc, char** argv) { return runRosTests(argc, argv, "test_publish_options"); }
