// rostest: malformed and hostile metaspins through AlignerNodelet. For each one: no crash, no tf
// at its stamp, the rejection counted on /diagnostics; afterwards good sweeps (FLOAT64 too) are
// still aligned, a backwards stamp is skipped, and a burst faster than the aligner while the
// vehicle drives on is tracked through the sweeps it drops. The nodelet runs without a gravity
// frame and publishes grid → velodyne directly.
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <limits>
#include <vector>

#include <tf2_ros/transform_listener.h>

#include "ros_test_helpers.hpp"

using namespace ll3d_aligner;
using namespace ll3d_aligner::test;
using sensor_msgs::PointField;

namespace {

struct Hostile {
  std::string name;
  std::function<void(sensor_msgs::PointCloud2*)> spoil;
};

std::vector<Hostile> hostileMessages() {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  return {
      {"missing field z", [](auto* m) { m->fields[2].name = "q"; }},
      {"x is INT32", [](auto* m) { m->fields[0].datatype = PointField::INT32; }},
      {"y count 3", [](auto* m) { m->fields[1].count = 3; }},
      {"z beyond point_step", [](auto* m) { m->fields[2].offset = m->point_step - 2; }},
      {"point_step 0", [](auto* m) { m->point_step = 0; }},
      {"row_step too small", [](auto* m) { m->row_step = m->width * m->point_step - 1; }},
      {"data too short", [](auto* m) { m->data.resize(m->data.size() / 2); }},
      {"big-endian", [](auto* m) { m->is_bigendian = true; }},
      {"huge width, little data",
       [](auto* m) {
         m->width = 100000000;
         m->row_step = m->width * m->point_step;
         m->data.resize(1000);
       }},
      {"width*height ~ 2^64",
       [](auto* m) {
         m->width = 0xFFFFFFFFu;
         m->height = 0xFFFFFFFFu;
       }},
      {"empty cloud",
       [](auto* m) {
         m->width = 0;
         m->row_step = 0;
         m->data.clear();
       }},
      {"all NaN",
       [nan](auto* m) {
         for (std::uint32_t i = 0; i < m->width; ++i) {
           put<float>(m, i * m->point_step + 0, nan);
         }
       }},
      {"empty frame_id", [](auto* m) { m->header.frame_id = ""; }},
      {"frame_id is the grid", [](auto* m) { m->header.frame_id = "grid"; }},
      {"frame_id with leading slash", [](auto* m) { m->header.frame_id = "/velodyne"; }},
  };
}

class HostileTest : public ::testing::Test {
 protected:
  HostileTest() : listener_(buffer_), diag_(nh_) {
    pub_ = nh_.advertise<sensor_msgs::PointCloud2>("metaspin", 50);
  }
  ros::NodeHandle nh_;
  tf2_ros::Buffer buffer_;
  tf2_ros::TransformListener listener_;
  DiagnosticsReader diag_;
  ros::Publisher pub_;
  Drive drive_;
};

void expectNear(const Eigen::Isometry3d& T, const Eigen::Isometry3d& truth, const char* what) {
  EXPECT_LT((T.translation() - truth.translation()).norm(), 0.02) << what;
  EXPECT_LT(rotationErrorDeg(T, truth), 0.1) << what;
}

}  // namespace

TEST_F(HostileTest, RejectsHostileMessagesAndKeepsAligning) {
  ASSERT_TRUE(waitUntil([&] { return pub_.getNumSubscribers() > 0; }, 60.0, 0.05));
  ASSERT_TRUE(waitForTfPublishers(nh_, 1, 30.0)) << "the nodelet's /tf never connected";

  const ros::Time s0 = ros::Time::now();
  const Eigen::Isometry3d W0 = pose(0.0, 0.0, 1.8, 0.0, 0.0, 0.0);
  const sensor_msgs::PointCloud2 good0 = drive_.sweep(W0, s0, 1);
  pub_.publish(good0);
  Eigen::Isometry3d T;
  ASSERT_TRUE(waitForTransform(buffer_, "grid", "velodyne", s0, 30.0, &T));
  // No gravity frame: the grid is the first cloud's frame.
  EXPECT_TRUE(T.isApprox(Eigen::Isometry3d::Identity(), 1e-12));

  const std::vector<Hostile> hostile = hostileMessages();
  for (std::size_t i = 0; i < hostile.size(); ++i) {
    sensor_msgs::PointCloud2 msg = good0;
    const ros::Time stamp = s0 + ros::Duration(0.001 * (i + 1));
    msg.header.stamp = stamp;
    hostile[i].spoil(&msg);
    pub_.publish(msg);
    double rejected = 0.0;
    EXPECT_TRUE(diag_.waitFor(
        "messages rejected", [&](double v) { return v >= static_cast<double>(i + 1); }, 15.0,
        &rejected))
        << hostile[i].name << ": not counted (messages rejected = " << rejected << ")";
    EXPECT_EQ(rejected, static_cast<double>(i + 1)) << hostile[i].name;
    // No tf for it: the latest grid -> velodyne is still the one at s0.
    EXPECT_FALSE(buffer_.canTransform("grid", "velodyne", stamp)) << hostile[i].name;
    std::printf("[test_hostile] %-28s rejected: %s\n", hostile[i].name.c_str(),
                diag_.get("last message error").c_str());
  }
  EXPECT_EQ(diag_.get("sweeps processed"), "1");

  // The next good sweeps, in FLOAT64 then FLOAT32, are still aligned.
  const Eigen::Isometry3d W1 = pose(0.5, 0.0, 1.8, 0.0, 0.0, 0.01);
  const ros::Time s1 = s0 + ros::Duration(0.1);
  pub_.publish(drive_.sweep(W1, s1, 2, /*float64=*/true));
  ASSERT_TRUE(waitForTransform(buffer_, "grid", "velodyne", s1, 30.0, &T));
  expectNear(T, W0.inverse() * W1, "FLOAT64 sweep");
  const Eigen::Isometry3d W2 = pose(1.0, 0.0, 1.8, 0.0, 0.0, 0.02);
  const ros::Time s2 = s0 + ros::Duration(0.2);
  pub_.publish(drive_.sweep(W2, s2, 3));
  ASSERT_TRUE(waitForTransform(buffer_, "grid", "velodyne", s2, 30.0, &T));
  expectNear(T, W0.inverse() * W2, "FLOAT32 sweep after the hostile ones");
  double aligned = 0.0;
  EXPECT_TRUE(diag_.waitFor(
      "sweeps aligned", [](double v) { return v >= 2.0; }, 5.0, &aligned));
  EXPECT_EQ(aligned, 2.0);

  // A stamp going backwards (one sweep): skipped, counted; tracking goes on on the same grid.
  const Eigen::Isometry3d Wb = pose(0.75, 0.0, 1.8, 0.0, 0.0, 0.015);
  const ros::Time sb = s0 + ros::Duration(0.15);
  pub_.publish(drive_.sweep(Wb, sb, 4));
  double earlier = 0.0;
  EXPECT_TRUE(diag_.waitFor(
      "earlier stamps skipped", [](double v) { return v >= 1.0; }, 30.0, &earlier));
  EXPECT_EQ(earlier, 1.0);
  const Eigen::Isometry3d W3 = pose(1.25, 0.0, 1.8, 0.0, 0.0, 0.025);
  const ros::Time s3 = s0 + ros::Duration(0.25);
  pub_.publish(drive_.sweep(W3, s3, 5));
  ASSERT_TRUE(waitForTransform(buffer_, "grid", "velodyne", s3, 30.0, &T));
  expectNear(T, W0.inverse() * W3, "sweep after the earlier stamp");
  EXPECT_EQ(diag_.get("resets (time jump)"), "0");
  EXPECT_EQ(diag_.get("messages rejected"), std::to_string(hostile.size()));
  EXPECT_EQ(diag_.get("regularizer"), "off");

  // A burst faster than the aligner while the vehicle drives on (5 m/s, turning 0.1 rad/s, its
  // heading along its path): the one-slot mailbox overwrites what the worker has not taken yet
  // and counts it; the sweeps it takes are predicted over the gaps and aligned. Once idle, every
  // message is accounted for: received = processed + rejected + dropped.
  const int kBurst = 20;
  std::vector<sensor_msgs::PointCloud2> burst;
  Eigen::Isometry3d W = W3;
  for (int i = 1; i <= kBurst; ++i) {
    const double yaw = 0.025 + 0.01 * i;
    W = pose(W.translation().x() + 0.5 * std::cos(yaw - 0.005),
             W.translation().y() + 0.5 * std::sin(yaw - 0.005), 1.8, 0.0, 0.0, yaw);
    burst.push_back(drive_.sweep(W, s3 + ros::Duration(0.1 * i), 10 + i));
  }
  for (const auto& m : burst) pub_.publish(m);
  const ros::Time last = s3 + ros::Duration(0.1 * kBurst);
  ASSERT_TRUE(waitForTransform(buffer_, "grid", "velodyne", last, 30.0, &T))
      << "the last message of a burst is always processed\n"
      << diag_.dump();
  expectNear(T, W0.inverse() * W, "last sweep of the burst, 10 m on");
  EXPECT_EQ(diag_.get("resets"), "0");
  const auto accounted = [&] {
    const double received = std::atof(diag_.get("metaspins received").c_str());
    const double sum = std::atof(diag_.get("sweeps processed").c_str()) +
                       std::atof(diag_.get("messages rejected").c_str()) +
                       std::atof(diag_.get("frames dropped (aligner busy)").c_str());
    return received == sum ? received : -1.0;
  };
  // The last burst message was processed (its tf is there): wait for a /diagnostics snapshot
  // that includes the burst and accounts for every message.
  const double before_burst = 1.0 + hostile.size() + 4.0;
  waitUntil([&] { return accounted() > before_burst; }, 10.0, 0.02);
  // roscpp's own subscriber queue may also drop a few (not visible to the nodelet), so the
  // total is bounded, not exact.
  const double received = accounted();
  EXPECT_GT(received, before_burst);
  EXPECT_LE(received, before_burst + kBurst);
  std::printf("[test_hostile] burst of %d: %.0f received, %s dropped (aligner busy)\n", kBurst,
              received - before_burst, diag_.get("frames dropped (aligner busy)").c_str());
}

int main(int argc, char** argv) { return runRosTests(argc, argv, "test_hostile"); }
