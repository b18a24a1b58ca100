// The ROS layer of the aligner: parameters, the metaspin subscription, tf2 in and out, the debug
// outputs and the diagnostics around one ll3d_aligner::Tracker. The nodelet and the node
// executable both run this class (one code path).
//
// Threading: the subscription callback only stores the newest metaspin in a one-slot mailbox and
// returns; a worker thread owned by this class processes the mailbox. A metaspin that is still in
// the mailbox when a newer one arrives (the aligner was busy) is overwritten and counted in the
// "frames dropped (aligner busy)" diagnostic. Messages that roscpp drops from the subscriber
// queue (queue_size) are not visible to us; the callback is O(1), so that queue does not fill up.
#pragma once

#include <array>
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <limits>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <diagnostic_updater/diagnostic_updater.h>
#include <geometry_msgs/PoseStamped.h>
#include <ros/ros.h>
#include <sensor_msgs/PointCloud2.h>
#include <std_srvs/Trigger.h>
#include <tf2_ros/buffer.h>
#include <tf2_ros/transform_broadcaster.h>
#include <tf2_ros/transform_listener.h>

#include "ll3d_aligner/core/params.hpp"
#include "ll3d_aligner/core/session.hpp"

namespace ll3d_aligner {

/// Every setting of the node: the core's and the node's (core/params.hpp's table).
using RosSettings = NodeSettings;
using AlignerRosParams = Params;

/// Reads every parameter of core/params.hpp's table from `pnh` (the structs' in-class values are
/// the defaults) and validates them. Throws std::invalid_argument naming the parameter and its
/// allowed range; a private parameter nobody reads (a misspelt name) is refused too, naming the
/// closest real one.
AlignerRosParams loadParams(const ros::NodeHandle& pnh);

/// The private parameter names loadParams reads (the table's) plus those of the diagnostic
/// updater and the nodelet loader that share the namespace.
const std::vector<std::string>& parameterNames();

class AlignerRos {
 public:
  /// Topics are relative to `nh`, parameters and debug outputs private to `pnh`.
  /// Throws std::invalid_argument (after ROS_FATAL) on a bad parameter.
  AlignerRos(ros::NodeHandle nh, ros::NodeHandle pnh);
  ~AlignerRos();
  AlignerRos(const AlignerRos&) = delete;
  AlignerRos& operator=(const AlignerRos&) = delete;

 private:
  void cloudCallback(const sensor_msgs::PointCloud2ConstPtr& msg);
  void workerLoop();
  /// `dropped_stamp`: SweepInput::dropped_stamp.
  void processCloud(const sensor_msgs::PointCloud2& msg, double dropped_stamp);
  // Waits until `available` or tf_timeout of wall time has passed; returns available().
  bool waitWall(const std::function<bool()>& available) const;
  std::optional<Eigen::Vector3d> lookupGravity(const std::string& cloud_frame,
                                               const ros::Time& stamp);
  // odom_from_cloud at `stamp` in odom_frame (the session differences consecutive ones).
  std::optional<Eigen::Isometry3d> lookupOdomPose(const std::string& cloud_frame,
                                                  const ros::Time& stamp);
  bool publishOutputs(const sensor_msgs::PointCloud2& msg, const PointVector& points,
                      const SweepResult& result);
  void publishOdometry(const std_msgs::Header& header, const std::string& child,
                       const SweepResult& result);
  void publishSurfels(const ros::Time& stamp);
  bool resetService(std_srvs::Trigger::Request& req, std_srvs::Trigger::Response& res);
  bool saveMapService(std_srvs::Trigger::Request& req, std_srvs::Trigger::Response& res);
  // Loads map_file into the tracker, or says why not (constructor, before the worker starts).
  void loadMapAtStart();
  // Saves the tracker's grid to map_file (and map_pcd_file); the tracker lock is held only to
  // copy the voxels. Returns false with the reason in *message.
  bool saveMap(std::string* message);
  void diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat);

  ros::NodeHandle nh_, pnh_;
  const AlignerRosParams params_;
  const RosSettings& settings_;

  tf2_ros::Buffer tf_buffer_;
  std::unique_ptr<tf2_ros::TransformListener> tf_listener_;
  tf2_ros::TransformBroadcaster tf_broadcaster_;
  ros::Subscriber cloud_sub_;
  ros::Publisher pose_pub_, cloud_pub_, surfels_pub_, path_pub_, odom_pub_;
  ros::ServiceServer reset_srv_, save_map_srv_;
  diagnostic_updater::Updater updater_;
  ros::WallTimer diag_timer_;

  // Mailbox between the callback and the worker.
  std::mutex mailbox_mutex_;
  std::condition_variable mailbox_cv_;
  sensor_msgs::PointCloud2ConstPtr mailbox_;
  double mailbox_dropped_stamp_ = std::numeric_limits<double>::quiet_NaN();  // SweepInput
  bool stop_ = false;
  std::thread worker_;

  // The session (tracker, frame, path): touched by the worker and by the services.
  std::mutex tracker_mutex_;
  Session session_;
  ros::Time last_surfels_;

  std::mutex save_mutex_;     // one save at a time (the service and the shutdown save)
  bool map_refused_ = false;  // map_file existed but was refused at start: kept from the
                              // shutdown save (an explicit ~save_map replaces it)

  // Figures for /diagnostics (guarded by stats_mutex_): the session's counters and the last
  // sweep's figures, copied after each sweep.
  struct Stats {
    SessionCounters counts;
    std::uint64_t received = 0, dropped = 0, tf_failures = 0, lookup_failures = 0;
    std::uint64_t time_field_errors = 0;
    std::string time_source = "none", last_time_problem;
    std::uint64_t processed_at_last_diag = 0;
    ros::WallTime last_diag;
    double latency = 0.0;
    int iterations = 0;
    double inlier_fraction = 0.0, cost = 0.0, process_seconds = 0.0;
    bool regularized = false, gravity_ok = false, have_sweep = false;
    std::size_t points = 0, non_finite = 0;
    std::size_t voxels = 0, surfels = 0, memory_bytes = 0;
    std::string last_status, last_error;
    bool error_since_diag = false;
    std::string map_status = "off";        // what happened to map_file last (load, save, refusal)
    bool map_warning = false;              // the last map operation failed
    std::string weak_directions = "none";  // of the last sweep, readable
    double speed = 0.0, position_sigma = 0.0;
    // Latency stamp -> tf published [s] of the last kLatencyWindow published sweeps (ring).
    static constexpr std::size_t kLatencyWindow = 500;
    std::array<double, kLatencyWindow> latencies{};
    std::size_t latency_count = 0, latency_next = 0;
  };
  std::mutex stats_mutex_;
  Stats stats_;
};

}  // namespace ll3d_aligner
