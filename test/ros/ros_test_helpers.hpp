// Shared pieces of the rostests: polling, the latest message of a topic, the synthetic drive, tf
// checks, a /diagnostics reader and main().
#pragma once

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <utility>

#include <diagnostic_msgs/DiagnosticArray.h>
#include <geometry_msgs/TransformStamped.h>
#include <ros/ros.h>
#include <tf2_msgs/TFMessage.h>
#include <tf2_ros/buffer.h>

#include "../test_geometry.hpp"
#include "cloud_builder.hpp"
#include "ll3d_aligner/core/closed_form.hpp"
#include "ll3d_aligner/ros/conversions.hpp"
#include "ll3d_aligner/sim/scene.hpp"

namespace ll3d_aligner {
namespace test {

/// `parent → child` = T at `stamp`, as a tf message.
inline geometry_msgs::TransformStamped stampedTf(const Eigen::Isometry3d& T,
                                                 const std::string& parent,
                                                 const std::string& child, const ros::Time& stamp) {
  geometry_msgs::TransformStamped t;
  t.header.stamp = stamp;
  t.header.frame_id = parent;
  t.child_frame_id = child;
  t.transform = toTransformMsg(T);
  return t;
}

/// Polls `done` every `step` seconds (wall time) until it holds or `seconds` have passed;
/// returns its last value. (Spinning in the background is the caller's job.)
inline bool waitUntil(const std::function<bool()>& done, double seconds, double step = 0.01) {
  const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(seconds);
  while (ros::ok() && !done() && ros::WallTime::now() < end) ros::WallDuration(step).sleep();
  return done();
}

/// The latest message of a topic and how many came.
template <typename M>
class Latest {
 public:
  Latest(ros::NodeHandle& nh, const std::string& topic, std::uint32_t queue = 5)
      : sub_(nh.subscribe(topic, queue, &Latest::callback, this)) {}
  typename M::ConstPtr get() {
    std::lock_guard<std::mutex> lock(mutex_);
    return msg_;
  }
  int count() {
    std::lock_guard<std::mutex> lock(mutex_);
    return count_;
  }
  bool connected() const { return sub_.getNumPublishers() > 0; }
  /// Polls (deadline `seconds`) until `n` messages have arrived.
  bool waitCount(int n, double seconds) {
    return waitUntil([&] { return count() >= n; }, seconds);
  }
  bool waitConnected(double seconds) {
    return waitUntil([&] { return connected(); }, seconds, 0.02);
  }

 private:
  void callback(const typename M::ConstPtr& m) {
    std::lock_guard<std::mutex> lock(mutex_);
    msg_ = m;
    ++count_;
  }
  ros::Subscriber sub_;
  std::mutex mutex_;
  typename M::ConstPtr msg_;
  int count_ = 0;
};

/// A lighter HDL-64E (half the azimuth resolution, ~60k points) over the structured scene.
class Drive {
 public:
  Drive() : scene_(sim::makeStructuredScene(1)) {
    model_.azimuth_step_deg = 0.35;
    model_.range_noise = 0.01;
  }
  /// One sweep's message in frame `frame`, stamped `stamp`, as seen from `world_from_sensor`.
  sensor_msgs::PointCloud2 sweep(const Eigen::Isometry3d& world_from_sensor, const ros::Time& stamp,
                                 std::uint32_t seed, bool float64 = false,
                                 const std::string& frame = "velodyne") const {
    const PointVector p =
        sim::sweepPoints(sim::simulateSweep(scene_, world_from_sensor, model_, seed));
    sensor_msgs::PointCloud2 msg =
        makeCloud(p, static_cast<std::uint32_t>(p.size()), 1, float64, 0, frame);
    msg.header.stamp = stamp;
    return msg;
  }

 private:
  sim::Scene scene_;
  sim::LidarModel model_;
};

/// Waits (spinning in the background is the caller's job) for `parent → child` at `stamp`.
inline bool waitForTransform(const tf2_ros::Buffer& buffer, const std::string& parent,
                             const std::string& child, const ros::Time& stamp, double seconds,
                             Eigen::Isometry3d* T) {
  const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(seconds);
  while (ros::ok() && ros::WallTime::now() < end) {
    if (buffer.canTransform(parent, child, stamp)) {
      *T = toEigen(buffer.lookupTransform(parent, child, stamp).transform);
      return true;
    }
    ros::WallDuration(0.005).sleep();
  }
  return false;
}

/// Waits until this process's /tf subscription is connected to at least `publishers`
/// publishers (roscpp shares one subscription per topic within a process, so this covers a
/// tf2_ros::TransformListener too): a tf published before the connection exists is lost.
inline bool waitForTfPublishers(ros::NodeHandle& nh, std::uint32_t publishers, double seconds) {
  const boost::function<void(const tf2_msgs::TFMessageConstPtr&)> ignore =
      [](const tf2_msgs::TFMessageConstPtr&) {};
  ros::Subscriber sub = nh.subscribe<tf2_msgs::TFMessage>("/tf", 1, ignore);
  const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(seconds);
  while (ros::ok() && sub.getNumPublishers() < publishers && ros::WallTime::now() < end) {
    ros::WallDuration(0.02).sleep();
  }
  return sub.getNumPublishers() >= publishers;
}

/// Waits until the nodelet subscribes to `cloud_pub` and /tf is connected both ways: the
/// nodelet's listener hears `tf_pub` (this process's /tf publication: our listener + the
/// nodelet's) and our listener hears the nodelet's broadcaster (this process + the manager).
inline ::testing::AssertionResult waitForNodeletConnections(ros::NodeHandle& nh,
                                                            const ros::Publisher& cloud_pub,
                                                            const ros::Publisher& tf_pub) {
  const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(60.0);
  while (ros::ok() && cloud_pub.getNumSubscribers() == 0 && ros::WallTime::now() < end) {
    ros::WallDuration(0.05).sleep();
  }
  if (cloud_pub.getNumSubscribers() == 0) {
    return ::testing::AssertionFailure()
           << "the nodelet never subscribed to " << cloud_pub.getTopic();
  }
  while (ros::ok() && tf_pub.getNumSubscribers() < 2 && ros::WallTime::now() < end) {
    ros::WallDuration(0.02).sleep();
  }
  if (tf_pub.getNumSubscribers() < 2) {
    return ::testing::AssertionFailure() << "the nodelet does not listen to our /tf";
  }
  if (!waitForTfPublishers(nh, 2, 30.0)) {
    return ::testing::AssertionFailure() << "the nodelet's /tf never connected";
  }
  return ::testing::AssertionSuccess();
}

/// Keeps the latest key/values of the aligner's diagnostic status.
class DiagnosticsReader {
 public:
  /// `node`: only the status of that nodelet ("<name>: aligner", its name without the leading
  /// "/", as diagnostic_updater writes it); "" = any.
  explicit DiagnosticsReader(ros::NodeHandle& nh, std::string node = "")
      : node_(std::move(node)),
        sub_(nh.subscribe("/diagnostics", 10, &DiagnosticsReader::callback, this)) {}

  /// Waits until `key` parses as a number satisfying `pred`; returns the last value seen.
  template <typename Pred>
  bool waitFor(const std::string& key, Pred pred, double seconds, double* value = nullptr) {
    const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(seconds);
    while (ros::ok() && ros::WallTime::now() < end) {
      std::optional<double> v;
      {
        std::lock_guard<std::mutex> lock(mutex_);
        auto it = values_.find(key);
        if (it != values_.end()) v = std::atof(it->second.c_str());
      }
      if (v) {  // outside the lock: `pred` may call get()
        if (value) *value = *v;
        if (pred(*v)) return true;
      }
      ros::WallDuration(0.01).sleep();
    }
    return false;
  }
  std::string get(const std::string& key) {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = values_.find(key);
    return it == values_.end() ? std::string("<missing>") : it->second;
  }
  /// The status names seen on /diagnostics, comma-separated (for failure messages).
  std::string names() {
    std::lock_guard<std::mutex> lock(mutex_);
    std::string out;
    for (const auto& kv : names_) out += (out.empty() ? "" : ", ") + kv.first;
    return out;
  }
  /// Every value of the last status, "key=value" per line (for failure messages).
  std::string dump() {
    std::lock_guard<std::mutex> lock(mutex_);
    std::string out;
    for (const auto& kv : values_) out += kv.first + "=" + kv.second + "\n";
    return out;
  }
  int updates() {
    std::lock_guard<std::mutex> lock(mutex_);
    return updates_;
  }

 private:
  void callback(const diagnostic_msgs::DiagnosticArrayConstPtr& msg) {
    std::lock_guard<std::mutex> lock(mutex_);
    for (const auto& status : msg->status) {
      const std::string suffix = ": aligner";
      names_[status.name] += 1;
      if (!node_.empty() && status.name != node_ + suffix) continue;
      if (status.name.size() < suffix.size() ||
          status.name.compare(status.name.size() - suffix.size(), suffix.size(), suffix) != 0) {
        continue;
      }
      ++updates_;
      values_["__message"] = status.message;
      for (const auto& kv : status.values) values_[kv.key] = kv.value;
    }
  }
  std::string node_;
  std::map<std::string, int> names_;  // every status name seen (for failure messages)
  ros::Subscriber sub_;
  std::mutex mutex_;
  std::map<std::string, std::string> values_;
  int updates_ = 0;
};

/// A rostest's main(): gtest and ROS initialized as node `name`, two spinner threads in the
/// background (the tests poll), every test run.
inline int runRosTests(int argc, char** argv, const char* name) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, name);
  ros::AsyncSpinner spinner(2);
  spinner.start();
  const int rc = RUN_ALL_TESTS();
  spinner.stop();
  return rc;
}

}  // namespace test
}  // namespace ll3d_aligner
