// rostest: AlignerNodelet under faults (issue 6): the gravity tf missing from the start,
// intermittent and stale; stamps going backwards and jumping forwards; a duplicate stamp; a cloud
// in an unexpected frame. Checks the tf *values* against the truth, which tf messages were
// published (exact stamps, from a /tf recorder: a tf2 buffer would interpolate), and /diagnostics.
//
// Frames: the nodelet publishes grid → cloud frame (publish_child_frame ""); the cloud frame has
// no other parent. The gravity reference is a child of the cloud frame: the test publishes
// velodyne → gravity_ref = (gravity_from_velodyne)⁻¹ with gravity_from_velodyne = the true
// world_from_sensor (z up), so that it can be left out per sweep without breaking the tree.
//
// All tests share one nodelet; each starts with ~reset and compares counters as differences.
// Stamps (0.1 s a sweep) only move forward across the tests (apart from the deliberate backward
// jump, < the tf2 cache), so that no tf is dropped as too old.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <mutex>
#include <vector>

#include <std_srvs/Trigger.h>
#include <tf2_msgs/TFMessage.h>
#include <tf2_ros/transform_listener.h>

#include "ros_test_helpers.hpp"

using namespace ll3d_aligner;
using namespace ll3d_aligner::test;

namespace {

// Every transform with parent "grid" seen on /tf, by (child, stamp).
class GridTfRecorder {
 public:
  explicit GridTfRecorder(ros::NodeHandle& nh)
      : sub_(nh.subscribe("/tf", 200, &GridTfRecorder::callback, this)) {}
  // Waits for grid → child at exactly `stamp`; returns the first one seen.
  bool wait(const std::string& child, const ros::Time& stamp, double seconds,
            Eigen::Isometry3d* T) {
    const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(seconds);
    while (ros::ok() && ros::WallTime::now() < end) {
      {
        std::lock_guard<std::mutex> lock(mutex_);
        auto it = seen_.find({child, stamp});
        if (it != seen_.end()) {
          *T = it->second.front();
          return true;
        }
      }
      ros::WallDuration(0.005).sleep();
    }
    return false;
  }
  std::size_t count(const std::string& child, const ros::Time& stamp) {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = seen_.find({child, stamp});
    return it == seen_.end() ? 0 : it->second.size();
  }
  std::size_t total() {
    std::lock_guard<std::mutex> lock(mutex_);
    return total_;
  }

 private:
  void callback(const tf2_msgs::TFMessageConstPtr& msg) {
    std::lock_guard<std::mutex> lock(mutex_);
    for (const auto& t : msg->transforms) {
      if (t.header.frame_id != "grid") continue;
      seen_[{t.child_frame_id, t.header.stamp}].push_back(toEigen(t.transform));
      ++total_;
    }
  }
  ros::Subscriber sub_;
  std::mutex mutex_;
  std::map<std::pair<std::string, ros::Time>, std::vector<Eigen::Isometry3d>> seen_;
  std::size_t total_ = 0;
};

// The pose of sweep k of a drive: 1 m a sweep (10 m/s) on an arc along x, turning 0.2°/sweep
// (a vehicle's motion: its heading follows the path), sensor tilted when `tilted` (1° roll,
// -1.5° pitch: a levelled grid then differs from the first cloud frame).
Eigen::Isometry3d drivePose(double k, bool tilted) {
  const double turn = 0.2 * kDeg, radius = 1.0 / turn, yaw = turn * k;
  return pose(radius * std::sin(yaw), radius * (1.0 - std::cos(yaw)), 1.8,
              tilted ? 1.0 * kDeg : 0.0, tilted ? -1.5 * kDeg : 0.0, yaw);
}

// grid_from_world for a grid started by a sweep at W: level when gravity was available.
Eigen::Isometry3d gridFromWorld(const Eigen::Isometry3d& W, bool levelled) {
  Eigen::Isometry3d level = Eigen::Isometry3d::Identity();
  if (levelled) {
    level.linear() =
        levellingRotation(W.linear().transpose() * Eigen::Vector3d::UnitZ()).toRotationMatrix();
  }
  return level * W.inverse();
}

ros::Time g_next_stamp;  // the next unused stamp (forward only, across the tests)

class FaultsTest : public ::testing::Test {
 protected:
  FaultsTest() : listener_(buffer_), diag_(nh_), recorder_(nh_) {
    pub_ = nh_.advertise<sensor_msgs::PointCloud2>("points", 2);
    tf_pub_ = nh_.advertise<tf2_msgs::TFMessage>("/tf", 100);
  }
  void SetUp() override {
    ASSERT_TRUE(waitForNodeletConnections(nh_, pub_, tf_pub_));
    // Every test begins after a gap, not before the wall clock (latency = now - stamp >= 0
    // from there: the sweeps take longer than their 0.1 s of stamps).
    g_next_stamp = std::max(g_next_stamp + ros::Duration(0.5), ros::Time::now());
    // A fresh grid, and a diagnostics baseline taken once the nodelet has reported.
    ros::ServiceClient reset = nh_.serviceClient<std_srvs::Trigger>("/aligner/reset");
    ASSERT_TRUE(reset.waitForExistence(ros::Duration(30.0)));
    std_srvs::Trigger srv;
    ASSERT_TRUE(reset.call(srv));
    ASSERT_TRUE(srv.response.success);
    const int updates = diag_.updates();
    ASSERT_TRUE(diag_.waitFor(
        "sweeps processed", [&](double) { return diag_.updates() > updates + 1; }, 10.0));
    processed0_ = counter("sweeps processed");
    for (const char* key : kCounters) base_[key] = counter(key);
  }
  double counter(const std::string& key) {
    const std::string v = diag_.get(key);
    EXPECT_NE(v, "<missing>") << key;
    return std::atof(v.c_str());
  }
  // The counter's increase since SetUp.
  double delta(const std::string& key) { return counter(key) - base_[key]; }
  // Waits until /diagnostics reflect `n` sweeps processed since SetUp.
  void waitProcessed(int n) {
    double v = 0.0;
    ASSERT_TRUE(diag_.waitFor(
        "sweeps processed", [&](double x) { return x >= processed0_ + n; }, 20.0, &v))
        << "processed " << v - processed0_ << " of " << n;
  }
  // Publishes the gravity reference at `stamp` (when `gravity`) and then the sweep.
  void publishSweep(const Eigen::Isometry3d& W, const ros::Time& stamp, std::uint32_t seed,
                    bool gravity, const std::string& frame = "velodyne") {
    if (gravity) {
      tf2_msgs::TFMessage tf;
      tf.transforms.push_back(stampedTf(W.inverse(), frame, "gravity_ref", stamp));
      tf_pub_.publish(tf);
      Eigen::Isometry3d ignored;
      ASSERT_TRUE(waitForTransform(buffer_, frame, "gravity_ref", stamp, 5.0, &ignored));
    }
    pub_.publish(drive_.sweep(W, stamp, seed, false, frame));
  }
  // Publishes a sweep and checks the published grid → frame against `truth`.
  void sweepAndCheck(const Eigen::Isometry3d& W, const ros::Time& stamp, std::uint32_t seed,
                     bool gravity, const Eigen::Isometry3d& truth, const std::string& what,
                     double tol_m = 0.03, double tol_deg = 0.15,
                     const std::string& frame = "velodyne") {
    publishSweep(W, stamp, seed, gravity, frame);
    Eigen::Isometry3d T;
    ASSERT_TRUE(recorder_.wait(frame, stamp, 30.0, &T)) << "no grid -> " << frame << " at " << what;
    EXPECT_LT((T.translation() - truth.translation()).norm(), tol_m) << what;
    EXPECT_LT(rotationErrorDeg(T, truth), tol_deg) << what;
  }
  ros::Time nextStamp() {
    const ros::Time t = g_next_stamp;
    g_next_stamp += ros::Duration(0.1);
    return t;
  }

  static constexpr const char* kCounters[] = {"sweeps without gravity reference (regularizer off)",
                                              "sweeps with degenerate directions",
                                              "duplicate stamps skipped",
                                              "earlier stamps skipped",
                                              "forward stamp jumps skipped",
                                              "resets (time jump)",
                                              "time gaps bridged",
                                              "resets",
                                              "resets (cloud frame changed)",
                                              "sweeps aligned",
                                              "sweeps rejected",
                                              "messages rejected",
                                              "frames dropped (aligner busy)"};

  ros::NodeHandle nh_;
  tf2_ros::Buffer buffer_;
  tf2_ros::TransformListener listener_;
  DiagnosticsReader diag_;
  GridTfRecorder recorder_;
  ros::Publisher pub_, tf_pub_;
  Drive drive_;
  double processed0_ = 0.0;
  std::map<std::string, double> base_;
};

// No gravity tf at all for the first sweeps: every sweep is aligned (without the regularizer)
// and published, diagnostics say so; once the tf comes, the regularizer is back on.
TEST_F(FaultsTest, GravityMissingFromTheStartThenBack) {
  const int kMissing = 6, kBack = 4;
  // A level sensor: the grid started without gravity (at the first cloud frame) is level too,
  // so the returning regularizer agrees with the map.
  const Eigen::Isometry3d G = gridFromWorld(drivePose(0, false), false);
  for (int k = 0; k < kMissing; ++k) {
    const Eigen::Isometry3d W = drivePose(k, false);
    sweepAndCheck(W, nextStamp(), 200 + k, false, G * W, "missing sweep " + std::to_string(k));
    waitProcessed(k + 1);
    EXPECT_EQ(diag_.get("gravity reference"), "unavailable") << k;
    EXPECT_EQ(diag_.get("regularizer"), "off") << k;
  }
  EXPECT_EQ(diag_.get("__message"), "no gravity reference: pitch/roll regularizer off");
  EXPECT_EQ(delta("sweeps without gravity reference (regularizer off)"), kMissing);
  for (int k = kMissing; k < kMissing + kBack; ++k) {
    const Eigen::Isometry3d W = drivePose(k, false);
    sweepAndCheck(W, nextStamp(), 200 + k, true, G * W, "returned sweep " + std::to_string(k));
    waitProcessed(k + 1);
    EXPECT_EQ(diag_.get("gravity reference"), "available") << k;
    EXPECT_EQ(diag_.get("regularizer"), "on") << k;
  }
  EXPECT_EQ(diag_.get("__message"), "aligning");
  EXPECT_EQ(delta("sweeps without gravity reference (regularizer off)"), kMissing);
  EXPECT_EQ(delta("sweeps aligned"), kMissing + kBack - 1);  // the first one starts the grid
  EXPECT_EQ(delta("sweeps rejected"), 0);
  EXPECT_EQ(delta("resets (time jump)"), 0);
  // The structured street constrains every direction.
  EXPECT_EQ(delta("sweeps with degenerate directions"), 0);
  EXPECT_EQ(diag_.get("degenerate directions"), "none");
}

// Gravity on every other sweep: the regularizer follows it sweep by sweep.
TEST_F(FaultsTest, GravityIntermittent) {
  const int kSweeps = 10;
  const Eigen::Isometry3d G = gridFromWorld(drivePose(0, true), true);
  for (int k = 0; k < kSweeps; ++k) {
    const bool gravity = k % 2 == 0;
    const Eigen::Isometry3d W = drivePose(k, true);
    sweepAndCheck(W, nextStamp(), 300 + k, gravity, G * W, "sweep " + std::to_string(k));
    waitProcessed(k + 1);
    EXPECT_EQ(diag_.get("gravity reference"), gravity ? "available" : "unavailable") << k;
    if (k > 0) {
      EXPECT_EQ(diag_.get("regularizer"), gravity ? "on" : "off") << k;
    }
  }
  EXPECT_EQ(delta("sweeps without gravity reference (regularizer off)"), kSweeps / 2);
  EXPECT_EQ(delta("sweeps aligned"), kSweeps - 1);
  EXPECT_EQ(delta("sweeps rejected"), 0);
}

// The gravity tf stops while sweeps continue (its last value gets older), then returns.
TEST_F(FaultsTest, GravityStaleThenBack) {
  const int kFresh = 4, kStale = 5, kBack = 3;
  const Eigen::Isometry3d G = gridFromWorld(drivePose(0, true), true);
  int k = 0;
  for (; k < kFresh + kStale + kBack; ++k) {
    const bool gravity = k < kFresh || k >= kFresh + kStale;
    const Eigen::Isometry3d W = drivePose(k, true);
    sweepAndCheck(W, nextStamp(), 400 + k, gravity, G * W, "sweep " + std::to_string(k));
    waitProcessed(k + 1);
    EXPECT_EQ(diag_.get("gravity reference"), gravity ? "available" : "unavailable") << k;
    if (k > 0) {
      EXPECT_EQ(diag_.get("regularizer"), gravity ? "on" : "off") << k;
    }
    if (k == kFresh + kStale - 1) {
      EXPECT_EQ(diag_.get("__message"), "no gravity reference: pitch/roll regularizer off");
      EXPECT_EQ(delta("sweeps without gravity reference (regularizer off)"), kStale);
    }
  }
  EXPECT_EQ(diag_.get("__message"), "aligning");
  EXPECT_EQ(delta("sweeps without gravity reference (regularizer off)"), kStale);
  EXPECT_EQ(delta("sweeps aligned"), k - 1);
  // The latency window holds the published sweeps; stamps are "now": positive, ordered figures
  // (no bound on their size: that would be a timed assert, and the ASan build is ~10× slower).
  const double p50 = counter("latency p50 [s]"), p99 = counter("latency p99 [s]");
  EXPECT_GT(p50, 0.0);
  EXPECT_LE(p50, p99);
  EXPECT_TRUE(std::isfinite(p99));
  EXPECT_GE(counter("latency window [sweeps]"), k);
  EXPECT_LE(counter("latency window [sweeps]"), 500);
}

// A stamp going backwards is a fault: the sweep is skipped (no tf, the map untouched). Sweeps
// that keep coming earlier than the last one, in order, are a restart (a bag looping, a driver
// restarted): the third (restart_sweeps) starts a new grid where the vehicle was last (the tf
// continues: no jump), and tracking goes on from there.
TEST_F(FaultsTest, TimeJumpBackwardsIsSkippedThenRestarts) {
  const int kSweeps = 5;
  const Eigen::Isometry3d G = gridFromWorld(drivePose(0, true), true);
  ros::Time last;
  for (int k = 0; k < kSweeps; ++k) {
    const Eigen::Isometry3d W = drivePose(k, true);
    last = nextStamp();
    sweepAndCheck(W, last, 500 + k, true, G * W, "sweep " + std::to_string(k));
  }
  waitProcessed(kSweeps);
  const std::string voxels = diag_.get("grid voxels");
  Eigen::Isometry3d last_pose;  // as published
  ASSERT_TRUE(recorder_.wait("velodyne", last, 5.0, &last_pose));
  // 2.05 s back (not onto an earlier stamp), further along the street: skipped, twice.
  const ros::Time back = last - ros::Duration(2.05);
  for (int j = 0; j < 2; ++j) {
    const ros::Time t = back + ros::Duration(0.1 * j);
    publishSweep(drivePose(kSweeps + 3 + j, true), t, 510 + j, true);
    waitProcessed(kSweeps + 1 + j);
    EXPECT_EQ(delta("earlier stamps skipped"), j + 1);
    EXPECT_NE(diag_.get("last sweep").find("before the last sweep's: skipped"), std::string::npos)
        << diag_.get("last sweep");
    EXPECT_EQ(diag_.get("grid voxels"), voxels);
    EXPECT_EQ(recorder_.count("velodyne", t), 0u);
  }
  EXPECT_EQ(delta("resets (time jump)"), 0);
  // The third in a row: a restart at the last published pose.
  const Eigen::Isometry3d W = drivePose(kSweeps + 5, true);
  sweepAndCheck(W, back + ros::Duration(0.2), 512, true, last_pose, "the restarting sweep", 1e-6,
                1e-4);
  waitProcessed(kSweeps + 3);
  EXPECT_EQ(delta("resets (time jump)"), 1);
  EXPECT_NE(diag_.get("last sweep").find("restart, grid reset"), std::string::npos)
      << diag_.get("last sweep");
  // Tracking continues on the new grid.
  const Eigen::Isometry3d G2 = last_pose * W.inverse();
  for (int j = 1; j <= 3; ++j) {
    const Eigen::Isometry3d Wj = drivePose(kSweeps + 5 + j, true);
    sweepAndCheck(Wj, back + ros::Duration(0.2 + 0.1 * j), 520 + j, true, G2 * Wj,
                  "after the restart " + std::to_string(j));
  }
  waitProcessed(kSweeps + 6);
  EXPECT_EQ(delta("resets (time jump)"), 1);
  EXPECT_EQ(delta("sweeps rejected"), 0);
}

// A forward jump > max_stamp_gap (1 s) is believed once the next sweep follows it: the first
// sweep after it is skipped (one absurd stamp must not move the prediction hours ahead), the
// next is aligned on the same grid from the prediction over the gap (26 m ahead at the same
// velocity). The tf stays in the old grid frame G; no reset.
TEST_F(FaultsTest, TimeJumpForwardIsConfirmedThenBridgedOnTheSameGrid) {
  const int kSweeps = 5;
  const Eigen::Isometry3d G = gridFromWorld(drivePose(0, true), true);
  for (int k = 0; k < kSweeps; ++k) {
    const Eigen::Isometry3d W = drivePose(k, true);
    sweepAndCheck(W, nextStamp(), 600 + k, true, G * W, "sweep " + std::to_string(k));
  }
  waitProcessed(kSweeps);
  const double voxels = counter("grid voxels");
  // 2.5 s later, 25 m further (the same velocity): skipped until confirmed.
  g_next_stamp += ros::Duration(2.4);
  const ros::Time jump = nextStamp();
  publishSweep(drivePose(kSweeps + 24, true), jump, 610, true);
  waitProcessed(kSweeps + 1);
  EXPECT_EQ(delta("forward stamp jumps skipped"), 1);
  EXPECT_EQ(diag_.get("last sweep")
                .rfind("skipped: stamp jumped forward by 2.5 s > max_stamp_gap 1 s: skipped "
                       "until the next sweep confirms it",
                       0),
            0u)
      << diag_.get("last sweep");
  EXPECT_EQ(counter("grid voxels"), voxels);
  EXPECT_EQ(recorder_.count("velodyne", jump), 0u);
  // The next one confirms it: aligned over the 2.6 s gap.
  const Eigen::Isometry3d W = drivePose(kSweeps + 25, true);
  sweepAndCheck(W, nextStamp(), 611, true, G * W, "the sweep confirming the gap");
  waitProcessed(kSweeps + 2);
  EXPECT_EQ(delta("time gaps bridged"), 1);
  EXPECT_EQ(delta("resets (time jump)"), 0);
  EXPECT_EQ(delta("resets"), 0);
  EXPECT_EQ(diag_.get("last sweep").rfind("aligned: predicted over a gap of 2.6 s", 0), 0u)
      << diag_.get("last sweep");
  // The old map plus this sweep (a new grid would hold one sweep: fewer voxels than five).
  EXPECT_GT(counter("grid voxels"), voxels);
  for (int j = 1; j <= 3; ++j) {
    const Eigen::Isometry3d Wj = drivePose(kSweeps + 25 + j, true);
    sweepAndCheck(Wj, nextStamp(), 620 + j, true, G * Wj, "after the gap " + std::to_string(j));
  }
  // A gap below max_stamp_gap (0.6 s, 6 m) is predicted over the whole gap at once.
  g_next_stamp += ros::Duration(0.5);
  const Eigen::Isometry3d Wg = drivePose(kSweeps + 25 + 3 + 6, true);
  sweepAndCheck(Wg, nextStamp(), 630, true, G * Wg, "after a 0.6 s gap");
  waitProcessed(kSweeps + 6);
  EXPECT_EQ(delta("time gaps bridged"), 1);
  EXPECT_EQ(delta("resets (time jump)"), 0);
  EXPECT_EQ(delta("resets"), 0);
  EXPECT_EQ(delta("sweeps rejected"), 0);
  EXPECT_EQ(delta("sweeps aligned"), kSweeps - 1 + 1 + 3 + 1);
}

// A duplicate stamp is skipped: no tf for it, the grid unchanged, counted; tracking goes on.
TEST_F(FaultsTest, DuplicateStampSkipped) {
  const int kSweeps = 5;
  const Eigen::Isometry3d G = gridFromWorld(drivePose(0, true), true);
  ros::Time last;
  for (int k = 0; k < kSweeps; ++k) {
    const Eigen::Isometry3d W = drivePose(k, true);
    last = nextStamp();
    sweepAndCheck(W, last, 700 + k, true, G * W, "sweep " + std::to_string(k));
  }
  waitProcessed(kSweeps);
  const std::string voxels = diag_.get("grid voxels"), surfels = diag_.get("grid surfels");
  const std::size_t tfs = recorder_.total();
  ASSERT_EQ(recorder_.count("velodyne", last), 1u);
  // The same stamp again, from 3 m further (new voxels if it were inserted).
  publishSweep(drivePose(kSweeps + 2, true), last, 710, false);
  waitProcessed(kSweeps + 1);
  EXPECT_EQ(delta("duplicate stamps skipped"), 1);
  EXPECT_NE(diag_.get("last sweep").find("duplicate stamp"), std::string::npos)
      << diag_.get("last sweep");
  EXPECT_EQ(diag_.get("grid voxels"), voxels);
  EXPECT_EQ(diag_.get("grid surfels"), surfels);
  EXPECT_EQ(delta("sweeps without gravity reference (regularizer off)"), 0);  // not aligned
  // The next sweep is tracked on the unchanged map. Its tf comes after any the duplicate would
  // have published (one publisher, /tf in order): once it is in, none came for the duplicate.
  const Eigen::Isometry3d W = drivePose(kSweeps, true);
  sweepAndCheck(W, nextStamp(), 720, true, G * W, "after the duplicate");
  EXPECT_EQ(recorder_.count("velodyne", last), 1u);
  EXPECT_EQ(recorder_.total(), tfs + 1);
  waitProcessed(kSweeps + 2);
  EXPECT_EQ(delta("duplicate stamps skipped"), 1);
  EXPECT_EQ(delta("sweeps aligned"), kSweeps);
  EXPECT_EQ(delta("resets (time jump)"), 0);
}

// A cloud in another frame mid-run: the grid is reset with a warning and the sweep starts a new
// grid in that frame (grid → lidar2 at its origin); back in velodyne, reset again.
TEST_F(FaultsTest, UnexpectedFrameResets) {
  const int kSweeps = 4;
  const Eigen::Isometry3d G = gridFromWorld(drivePose(0, true), true);
  for (int k = 0; k < kSweeps; ++k) {
    const Eigen::Isometry3d W = drivePose(k, true);
    sweepAndCheck(W, nextStamp(), 800 + k, true, G * W, "sweep " + std::to_string(k));
  }
  // lidar2 has no gravity reference: the new grid is its first cloud frame (identity).
  sweepAndCheck(drivePose(kSweeps, true), nextStamp(), 810, false, Eigen::Isometry3d::Identity(),
                "the lidar2 sweep", 1e-9, 1e-6, "lidar2");
  waitProcessed(kSweeps + 1);
  EXPECT_EQ(delta("resets (cloud frame changed)"), 1);
  EXPECT_EQ(delta("resets (time jump)"), 0);
  EXPECT_EQ(delta("sweeps without gravity reference (regularizer off)"), 1);
  EXPECT_EQ(diag_.get("last sweep").rfind("started", 0), 0u) << diag_.get("last sweep");
  // Back in velodyne: reset again, a new levelled grid at this sweep.
  const Eigen::Isometry3d W = drivePose(kSweeps + 1, true);
  const Eigen::Isometry3d G2 = gridFromWorld(W, true);
  sweepAndCheck(W, nextStamp(), 820, true, G2 * W, "back in velodyne", 1e-6, 1e-4);
  const Eigen::Isometry3d W2 = drivePose(kSweeps + 2, true);
  sweepAndCheck(W2, nextStamp(), 821, true, G2 * W2, "the next velodyne sweep");
  waitProcessed(kSweeps + 3);
  EXPECT_EQ(delta("resets (cloud frame changed)"), 2);
  EXPECT_EQ(delta("sweeps rejected"), 0);
  EXPECT_EQ(delta("messages rejected"), 0);
}

}  // namespace

int main(int argc, char** argv) { return runRosTests(argc, argv, "test_faults"); }
