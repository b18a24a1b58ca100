#include "ll3d_aligner/ros/aligner_ros.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <iomanip>
#include <limits>
#include <sstream>
#include <stdexcept>

#include <sys/stat.h>

#include <nav_msgs/Odometry.h>
#include <nav_msgs/Path.h>
#include <tf2/exceptions.h>
#include <visualization_msgs/MarkerArray.h>
#include <boost/make_shared.hpp>

#include "ll3d_aligner/core/map_io.hpp"
#include "ll3d_aligner/ros/conversions.hpp"

namespace ll3d_aligner {

namespace {

bool validFrame(const std::string& f) { return !f.empty() && f[0] != '/'; }

double msBetween(const ros::WallTime& a, const ros::WallTime& b) { return (b - a).toSec() * 1e3; }

std::string describe(SweepResult::Status s) {
  switch (s) {
    case SweepResult::Status::kStarted:
      return "started";
    case SweepResult::Status::kAligned:
      return "aligned";
    case SweepResult::Status::kRejected:
      return "rejected";
    case SweepResult::Status::kSkipped:
      return "skipped";
  }
  return "?";
}

}  // namespace

AlignerRosParams loadParams(const ros::NodeHandle& pnh) {
  AlignerRosParams p;
  for (const ParamSpec& spec : paramTable()) {
    XmlRpc::XmlRpcValue v;
    if (!pnh.getParam(spec.name, v)) continue;
    ParamValue value;
    switch (v.getType()) {
      case XmlRpc::XmlRpcValue::TypeBoolean:
        value = static_cast<bool>(v);
        break;
      case XmlRpc::XmlRpcValue::TypeInt:
        value = static_cast<long long>(static_cast<int>(v));
        break;
      case XmlRpc::XmlRpcValue::TypeDouble:
        value = static_cast<double>(v);
        break;
      case XmlRpc::XmlRpcValue::TypeString:
        value = static_cast<std::string>(v);
        break;
      default:
        throw std::invalid_argument("parameter " + pnh.resolveName(spec.name) +
                                    " must be a scalar (a boolean, a number or a string)");
    }
    const std::string err = setParam(&p, spec.name, value);
    if (!err.empty()) {
      // "parameter 'NAME' must be …" with the parameter's full name.
      const std::size_t must = err.find(" must be ");
      throw std::invalid_argument("parameter " + pnh.resolveName(spec.name) +
                                  (must == std::string::npos ? ": " + err : err.substr(must)));
    }
  }
  if (const std::string err = validate(p); !err.empty()) {
    throw std::invalid_argument("parameter " + pnh.getNamespace() + "/" + err);
  }
  // A misspelt parameter would silently keep its default.
  std::vector<std::string> all;
  const std::string prefix = pnh.getNamespace() + "/";
  const std::vector<std::string>& known = parameterNames();
  if (ros::param::getParamNames(all)) {
    for (const std::string& name : all) {
      if (name.compare(0, prefix.size(), prefix) != 0) continue;
      const std::string key =
          name.substr(prefix.size(), name.find('/', prefix.size()) - prefix.size());
      if (std::find(known.begin(), known.end(), key) == known.end()) {
        throw std::invalid_argument("unknown parameter " + prefix + key + " (did you mean '" +
                                    closestParamName(key) + "'?)");
      }
    }
  }
  return p;
}

const std::vector<std::string>& parameterNames() {
  static const std::vector<std::string> names = [] {
    std::vector<std::string> n;
    for (const ParamSpec& s : paramTable()) n.push_back(s.name);
    // read by others in the same private namespace
    n.push_back("diagnostic_period");
    n.push_back("num_worker_threads");
    return n;
  }();
  return names;
}

namespace {
AlignerRosParams loadParamsOrFatal(const ros::NodeHandle& pnh) {
  try {
    return loadParams(pnh);
  } catch (const std::invalid_argument& e) {
    ROS_FATAL("%s: %s; refusing to start", pnh.getNamespace().c_str(), e.what());
    throw;
  }
}
}  // namespace

AlignerRos::AlignerRos(ros::NodeHandle nh, ros::NodeHandle pnh)
    : nh_(nh),
      pnh_(pnh),
      params_(loadParamsOrFatal(pnh)),
      settings_(params_.node),
      updater_(nh, pnh, pnh.getNamespace()),
      session_(params_) {
  tf_listener_ = std::make_unique<tf2_ros::TransformListener>(tf_buffer_, nh_, true);
  pose_pub_ = pnh_.advertise<geometry_msgs::PoseStamped>("pose", 10);
  cloud_pub_ = pnh_.advertise<sensor_msgs::PointCloud2>("aligned_cloud", 2);
  surfels_pub_ = pnh_.advertise<visualization_msgs::MarkerArray>("surfels", 1);
  path_pub_ = pnh_.advertise<nav_msgs::Path>("path", 1);
  odom_pub_ = pnh_.advertise<nav_msgs::Odometry>("odom", 10);
  // The map is in place before any service can touch the tracker.
  if (!settings_.map_file.empty()) loadMapAtStart();
  reset_srv_ = pnh_.advertiseService("reset", &AlignerRos::resetService, this);
  save_map_srv_ = pnh_.advertiseService("save_map", &AlignerRos::saveMapService, this);

  updater_.setHardwareID("none");
  updater_.add("aligner", this, &AlignerRos::diagnose);
  stats_.last_diag = ros::WallTime::now();
  // In wall time: under `rosbag play --clock` the ROS clock stops with the bag, and the final
  // counts must still go out.
  double period = 1.0;
  pnh_.param("diagnostic_period", period, period);
  if (!(period > 0.0) || !std::isfinite(period)) period = 1.0;
  diag_timer_ = nh_.createWallTimer(
      ros::WallDuration(period), [this](const ros::WallTimerEvent&) { updater_.force_update(); });

  worker_ = std::thread(&AlignerRos::workerLoop, this);
  cloud_sub_ = nh_.subscribe("metaspin", static_cast<std::uint32_t>(settings_.queue_size),
                             &AlignerRos::cloudCallback, this);
  ROS_INFO("%s: aligning %s into frame '%s' (gravity from '%s', %s prediction)",
           pnh_.getNamespace().c_str(), cloud_sub_.getTopic().c_str(), settings_.grid_frame.c_str(),
           settings_.gravity_frame.empty() ? "nowhere" : settings_.gravity_frame.c_str(),
           settings_.odom_frame.empty() ? "constant-velocity" : settings_.odom_frame.c_str());
}

AlignerRos::~AlignerRos() {
  cloud_sub_.shutdown();
  reset_srv_.shutdown();
  save_map_srv_.shutdown();
  diag_timer_.stop();
  {
    std::lock_guard<std::mutex> lock(mailbox_mutex_);
    stop_ = true;
  }
  mailbox_cv_.notify_all();
  if (worker_.joinable()) worker_.join();
  if (settings_.save_map_on_shutdown) {
    std::string message;
    if (map_refused_) {
      ROS_WARN(
          "%s: not saving on shutdown over %s, which was refused at start (call ~save_map to "
          "replace it)",
          pnh_.getNamespace().c_str(), settings_.map_file.c_str());
    } else if (saveMap(&message)) {
      ROS_INFO("%s: on shutdown: %s", pnh_.getNamespace().c_str(), message.c_str());
    } else {
      ROS_ERROR("%s: on shutdown: %s", pnh_.getNamespace().c_str(), message.c_str());
    }
  }
}

void AlignerRos::cloudCallback(const sensor_msgs::PointCloud2ConstPtr& msg) {
  bool overwritten = false;
  {
    std::lock_guard<std::mutex> lock(mailbox_mutex_);
    overwritten = static_cast<bool>(mailbox_);
    if (overwritten) mailbox_dropped_stamp_ = mailbox_->header.stamp.toSec();
    mailbox_ = msg;
  }
  mailbox_cv_.notify_one();
  std::lock_guard<std::mutex> lock(stats_mutex_);
  ++stats_.received;
  if (overwritten) {
    ++stats_.dropped;
    ROS_WARN_THROTTLE(5.0, "%s: aligner busy: a metaspin was dropped (%llu so far)",
                      pnh_.getNamespace().c_str(), static_cast<unsigned long long>(stats_.dropped));
  }
}

void AlignerRos::workerLoop() {
  for (;;) {
    sensor_msgs::PointCloud2ConstPtr msg;
    double dropped = 0.0;
    {
      std::unique_lock<std::mutex> lock(mailbox_mutex_);
      mailbox_cv_.wait(lock, [this] { return stop_ || mailbox_; });
      if (stop_) return;
      msg.swap(mailbox_);
      dropped = mailbox_dropped_stamp_;
      mailbox_dropped_stamp_ = std::numeric_limits<double>::quiet_NaN();
    }
    try {
      processCloud(*msg, dropped);
    } catch (const std::exception& e) {
      // Nothing in processCloud should throw; a bug here must not take the manager down.
      ROS_ERROR_THROTTLE(1.0, "%s: unexpected error while processing a metaspin: %s",
                         pnh_.getNamespace().c_str(), e.what());
    }
  }
}

bool AlignerRos::waitWall(const std::function<bool()>& available) const {
  // tf2's own lookup timeout runs in ROS time, which stands still under `rosbag play --clock`
  // when the player falls behind: the worker would wait until the clock moves (measured with
  // benchmarks/overload.sh at -r 20). The wait is bounded in wall time instead.
  const ros::WallTime deadline = ros::WallTime::now() + ros::WallDuration(settings_.tf_timeout);
  while (!available()) {
    if (ros::WallTime::now() >= deadline) return false;
    ros::WallDuration(0.001).sleep();
  }
  return true;
}

std::optional<Eigen::Vector3d> AlignerRos::lookupGravity(const std::string& cloud_frame,
                                                         const ros::Time& stamp) {
  if (settings_.gravity_frame.empty()) return std::nullopt;
  try {
    waitWall([&] { return tf_buffer_.canTransform(settings_.gravity_frame, cloud_frame, stamp); });
    const geometry_msgs::TransformStamped t =
        tf_buffer_.lookupTransform(settings_.gravity_frame, cloud_frame, stamp);
    // u = (R_C^L)ᵀ ẑ: the gravity frame's up axis in cloud coordinates (eq. 9; frames.md).
    const Eigen::Vector3d u = toEigen(t.transform).linear().row(2).transpose();
    if (u.allFinite()) return u;
  } catch (const std::exception& e) {  // tf2's, and ros::Time's for stamps beyond its range
    ROS_WARN_THROTTLE(5.0,
                      "%s: no gravity reference %s -> %s at %.3f (%s): aligning without the "
                      "pitch/roll regularizer",
                      pnh_.getNamespace().c_str(), settings_.gravity_frame.c_str(),
                      cloud_frame.c_str(), stamp.toSec(), e.what());
    std::lock_guard<std::mutex> lock(stats_mutex_);
    ++stats_.lookup_failures;
  }
  return std::nullopt;
}

std::optional<Eigen::Isometry3d> AlignerRos::lookupOdomPose(const std::string& cloud_frame,
                                                            const ros::Time& stamp) {
  if (settings_.odom_frame.empty()) return std::nullopt;
  try {
    waitWall([&] { return tf_buffer_.canTransform(settings_.odom_frame, cloud_frame, stamp); });
    const geometry_msgs::TransformStamped t =
        tf_buffer_.lookupTransform(settings_.odom_frame, cloud_frame, stamp);
    const Eigen::Isometry3d T = toEigen(t.transform);
    if (T.matrix().allFinite()) return T;
  } catch (const std::exception& e) {  // tf2's, and ros::Time's for stamps beyond its range
    ROS_WARN_THROTTLE(5.0, "%s: no odometry %s -> %s at %.3f (%s): no motion hint",
                      pnh_.getNamespace().c_str(), settings_.odom_frame.c_str(),
                      cloud_frame.c_str(), stamp.toSec(), e.what());
    std::lock_guard<std::mutex> lock(stats_mutex_);
    ++stats_.lookup_failures;
  }
  return std::nullopt;
}

namespace {

// "along x", "yaw", ... for each direction ξ = (ω·L, τ) kept at the prediction: the name of its
// dominant component, with the component's share when the direction mixes (|ξ_i| < 0.9).
std::string describeDirections(const std::vector<Vector6d>& directions) {
  if (directions.empty()) return "none";
  static const char* const kNames[6] = {"roll", "pitch", "yaw", "along x", "along y", "along z"};
  std::ostringstream out;
  out << std::fixed << std::setprecision(2);
  for (std::size_t k = 0; k < directions.size(); ++k) {
    const Eigen::Matrix<double, 6, 1> d = directions[k].normalized();
    Eigen::Index i = 0;
    d.cwiseAbs().maxCoeff(&i);
    if (k > 0) out << ", ";
    out << kNames[i];
    if (std::fabs(d[i]) < 0.9) out << " (" << std::fabs(d[i]) << ")";
  }
  return out.str();
}

}  // namespace

void AlignerRos::processCloud(const sensor_msgs::PointCloud2& msg, double dropped_stamp) {
  const ros::WallTime t0 = ros::WallTime::now();
  const std::string& frame = msg.header.frame_id;
  const ros::Time stamp = msg.header.stamp;
  const char* ns = pnh_.getNamespace().c_str();
  PointVector points;
  std::size_t non_finite = 0;
  SweepInput in;
  in.refused = readPointCloud2(msg, &points, &non_finite);
  in.points = &points;
  in.stamp = stamp.toSec();
  in.frame = frame;
  in.dropped_stamp = dropped_stamp;
  std::vector<float> times;
  std::string time_source, time_problem;
  if (in.refused.empty() && validFrame(frame) && frame != settings_.grid_frame) {
    // (The session checks the frame again; no lookup is made for a frame it refuses.)
    sweepTimes(msg, points, settings_, &times, &time_source, &time_problem);
    if (!time_problem.empty()) {
      ROS_WARN_THROTTLE(5.0, "%s: per-point times refused, the sweep is aligned without deskew: %s",
                        ns, time_problem.c_str());
    }
    in.times = &times;
    in.gravity_up = lookupGravity(frame, stamp);
    in.odom_pose = lookupOdomPose(frame, stamp);
  }

  std::lock_guard<std::mutex> tracker_lock(tracker_mutex_);
  const SessionResult res = session_.process(in);
  const SweepResult& result = res.sweep;
  using Outcome = SessionResult::Outcome;
  if (res.outcome == Outcome::kRefused) {
    ROS_ERROR_THROTTLE(1.0, "%s: metaspin rejected (frame '%s', stamp %.3f): %s", ns, frame.c_str(),
                       stamp.toSec(), res.message.c_str());
  } else if (res.outcome == Outcome::kSkipped) {
    ROS_WARN_THROTTLE(5.0, "%s: metaspin skipped: %s", ns, res.message.c_str());
  } else if (res.outcome == Outcome::kPredicted) {
    ROS_WARN_THROTTLE(1.0, "%s: sweep not inserted (quality gate): %s", ns, res.message.c_str());
  }
  if (res.cleared) {
    ROS_WARN("%s: metaspin frame changed to '%s': grid reset", ns, frame.c_str());
  }
  if (result.reset) ROS_WARN("%s: %s", ns, result.message.c_str());
  bool tf_ok = true;
  if (res.publish) {
    // The aligned cloud as it went into the map: deskewed when it was.
    tf_ok =
        publishOutputs(msg, res.deskewed ? session_.tracker().deskewedPoints() : points, result);
  }

  std::lock_guard<std::mutex> lock(stats_mutex_);
  Stats& s = stats_;
  s.counts = session_.counters();
  if (!time_problem.empty()) {
    ++s.time_field_errors;
    s.last_time_problem = time_problem;
  }
  if (res.outcome == Outcome::kRefused) {
    s.last_error = res.message;
    s.error_since_diag = true;
    return;
  }
  s.time_source = time_source.empty() ? "none" : time_source;
  s.have_sweep = true;
  // In doubles: a ros::Duration of a stamp far from now would throw (found by fuzz_sweep).
  s.latency = ros::Time::now().toSec() - stamp.toSec();
  s.process_seconds = (ros::WallTime::now() - t0).toSec();
  s.iterations = result.alignment.iterations;
  s.inlier_fraction = result.alignment.inlier_fraction;
  s.cost = result.alignment.cost;
  s.regularized = result.alignment.regularized;
  s.gravity_ok = in.gravity_up.has_value();
  s.points = points.size();
  s.non_finite = non_finite;
  if (!tf_ok) ++s.tf_failures;
  const VoxelGrid& grid = session_.tracker().grid();
  s.voxels = grid.numVoxels();
  s.surfels = grid.numSurfels();
  s.memory_bytes = grid.memoryBytes();
  s.speed = result.twist.tail<3>().norm();
  s.position_sigma = std::sqrt(std::max(0.0, result.pose_covariance.bottomRightCorner<3, 3>()
                                                 .selfadjointView<Eigen::Upper>()
                                                 .eigenvalues()
                                                 .maxCoeff()));
  s.last_status = describe(result.status) + (result.message.empty() ? "" : ": " + result.message);
  if (result.status != SweepResult::Status::kSkipped) {
    s.weak_directions = describeDirections(result.weak_directions);
  }
  if (res.publish && tf_ok && settings_.publish_tf) {
    s.latencies[s.latency_next] = s.latency;
    s.latency_next = (s.latency_next + 1) % Stats::kLatencyWindow;
    s.latency_count = std::min(s.latency_count + 1, Stats::kLatencyWindow);
  }
}

bool AlignerRos::publishOutputs(const sensor_msgs::PointCloud2& msg, const PointVector& points,
                                const SweepResult& result) {
  const ros::Time stamp = msg.header.stamp;
  const std::string& frame = msg.header.frame_id;
  const Eigen::Isometry3d& grid_from_cloud = result.grid_from_cloud;
  bool tf_ok = true;
  if (settings_.publish_tf) {
    geometry_msgs::TransformStamped t;
    t.header.stamp = stamp;
    t.header.frame_id = settings_.grid_frame;
    if (settings_.publish_child_frame.empty() || settings_.publish_child_frame == frame) {
      std::string parent;
      if (tf_buffer_._getParent(frame, stamp, parent) && parent != settings_.grid_frame) {
        ROS_WARN_ONCE(
            "%s: frame '%s' already has the tf parent '%s'; publishing grid -> '%s' gives it two "
            "parents. Set publish_child_frame to the root of its tree.",
            pnh_.getNamespace().c_str(), frame.c_str(), parent.c_str(), frame.c_str());
      }
      t.child_frame_id = frame;
      t.transform = toTransformMsg(grid_from_cloud);
    } else {
      // grid_from_child = grid_from_cloud · (child_from_cloud)⁻¹ (frames.md, one-parent rule).
      try {
        waitWall(
            [&] { return tf_buffer_.canTransform(settings_.publish_child_frame, frame, stamp); });
        const geometry_msgs::TransformStamped c =
            tf_buffer_.lookupTransform(settings_.publish_child_frame, frame, stamp);
        t.child_frame_id = settings_.publish_child_frame;
        t.transform = toTransformMsg(grid_from_cloud * toEigen(c.transform).inverse());
      } catch (const tf2::TransformException& e) {
        ROS_WARN_THROTTLE(5.0, "%s: cannot publish %s -> %s: no tf %s -> %s at %.3f (%s)",
                          pnh_.getNamespace().c_str(), settings_.grid_frame.c_str(),
                          settings_.publish_child_frame.c_str(),
                          settings_.publish_child_frame.c_str(), frame.c_str(), stamp.toSec(),
                          e.what());
        tf_ok = false;
      }
    }
    if (tf_ok) tf_broadcaster_.sendTransform(t);
  }

  std_msgs::Header header;
  header.stamp = stamp;
  header.frame_id = settings_.grid_frame;
  publishOdometry(header, frame, result);
  if (pose_pub_.getNumSubscribers() > 0) {
    auto pose = boost::make_shared<geometry_msgs::PoseStamped>();
    pose->header = header;
    pose->pose = toPoseMsg(grid_from_cloud);
    pose_pub_.publish(pose);
  }
  if (cloud_pub_.getNumSubscribers() > 0) {
    auto cloud = boost::make_shared<sensor_msgs::PointCloud2>();
    writePointCloud2(points, grid_from_cloud, header, cloud.get());
    cloud_pub_.publish(cloud);
  }
  if (path_pub_.getNumSubscribers() > 0) {
    auto path = boost::make_shared<nav_msgs::Path>();
    path->header = header;
    for (const auto& [t, T] : session_.path()) {
      path->poses.emplace_back();
      path->poses.back().header.stamp.fromSec(std::max(0.0, std::min(t, 4294967295.0)));
      path->poses.back().header.frame_id = settings_.grid_frame;
      path->poses.back().pose = toPoseMsg(T);
    }
    path_pub_.publish(path);
  }
  if (settings_.surfels_rate > 0.0 && surfels_pub_.getNumSubscribers() > 0 &&
      (last_surfels_.isZero() || stamp < last_surfels_ ||
       stamp.toSec() - last_surfels_.toSec() >= 1.0 / settings_.surfels_rate)) {
    last_surfels_ = stamp;
    publishSurfels(stamp);
  }
  return tf_ok;
}

void AlignerRos::publishOdometry(const std_msgs::Header& header, const std::string& child,
                                 const SweepResult& result) {
  // nav_msgs/Odometry (REP-105): the pose of the cloud frame in the grid frame and its twist in
  // the cloud frame, with the motion model's covariances, in ROS's order (x y z, then rotation
  // about x y z; the model's is rotation first): pose_covariance is the drift against the world
  // accumulated since the grid started, twist_covariance the twist's.
  auto odom = boost::make_shared<nav_msgs::Odometry>();
  odom->header = header;
  odom->child_frame_id = child;
  odom->pose.pose = toPoseMsg(result.grid_from_cloud);
  odom->twist.twist.angular.x = result.twist(0);
  odom->twist.twist.angular.y = result.twist(1);
  odom->twist.twist.angular.z = result.twist(2);
  odom->twist.twist.linear.x = result.twist(3);
  odom->twist.twist.linear.y = result.twist(4);
  odom->twist.twist.linear.z = result.twist(5);
  const int order[6] = {3, 4, 5, 0, 1, 2};  // ROS index -> the model's
  for (int r = 0; r < 6; ++r) {
    for (int c = 0; c < 6; ++c) {
      odom->pose.covariance[static_cast<std::size_t>(6 * r + c)] =
          result.pose_covariance(order[r], order[c]);
      odom->twist.covariance[static_cast<std::size_t>(6 * r + c)] =
          result.twist_covariance(order[r], order[c]);
    }
  }
  odom_pub_.publish(odom);
}

void AlignerRos::publishSurfels(const ros::Time& stamp) {
  auto array = boost::make_shared<visualization_msgs::MarkerArray>();
  array->markers.resize(1);
  std_msgs::Header header;
  header.stamp = stamp;
  header.frame_id = settings_.grid_frame;
  surfelMarker(session_.tracker().grid(), header, &array->markers[0]);
  surfels_pub_.publish(array);
}

bool AlignerRos::resetService(std_srvs::Trigger::Request&, std_srvs::Trigger::Response& res) {
  {
    std::lock_guard<std::mutex> lock(tracker_mutex_);
    session_.reset();
    std::lock_guard<std::mutex> stats_lock(stats_mutex_);
    stats_.counts = session_.counters();
    stats_.voxels = stats_.surfels = 0;
  }
  ROS_INFO("%s: grid reset on request", pnh_.getNamespace().c_str());
  res.success = true;
  res.message = "grid reset; the next metaspin starts a new grid";
  return true;
}

bool AlignerRos::saveMapService(std_srvs::Trigger::Request&, std_srvs::Trigger::Response& res) {
  res.success = saveMap(&res.message);
  if (res.success) {
    ROS_INFO("%s: %s", pnh_.getNamespace().c_str(), res.message.c_str());
  } else {
    ROS_ERROR("%s: ~save_map: %s", pnh_.getNamespace().c_str(), res.message.c_str());
  }
  return true;
}

bool AlignerRos::saveMap(std::string* message) {
  if (settings_.map_file.empty()) {
    *message = "map_file is not set (\"\" = no map persistence): nothing saved";
    return false;
  }
  std::lock_guard<std::mutex> save_lock(save_mutex_);
  const ros::WallTime t0 = ros::WallTime::now();
  MapSnapshot snapshot;
  MapInfo info;
  ros::WallTime locked;
  {
    // Only the copy of the voxels happens under the lock the sweep worker needs; encoding and
    // the file system (fsync can take long) happen after it is released.
    std::lock_guard<std::mutex> lock(tracker_mutex_);
    locked = ros::WallTime::now();
    if (!session_.tracker().started()) {
      *message = "no map to save yet (no sweep since the start or the last reset); " +
                 settings_.map_file + " left as it is";
      return false;
    }
    snapshot = snapshotOf(session_.tracker().grid());
    info.frame_id = settings_.grid_frame;
    info.sensor_frame = session_.cloudFrame();
    info.has_pose = true;
    info.grid_from_sensor = session_.tracker().lastPose();
  }
  const ros::WallTime t1 = ros::WallTime::now();
  std::vector<std::uint8_t> bytes;
  MapStatus st = encodeMap(snapshot, info, &bytes);
  if (st.ok) st = writeFileAtomically(settings_.map_file, bytes);
  const ros::WallTime t2 = ros::WallTime::now();
  std::ostringstream m;
  if (st.ok) {
    m << "saved " << snapshot.voxels.size() << " voxels (" << snapshot.surfels << " surfels, "
      << bytes.size() << " bytes) to " << settings_.map_file << " in " << std::fixed
      << std::setprecision(1) << msBetween(t0, t2) << " ms (tracker lock held "
      << msBetween(locked, t1) << " ms, after waiting " << msBetween(t0, locked)
      << " ms for the sweep in progress)";
  } else {
    m << "saving " << settings_.map_file << " failed: " << st.message;
  }
  bool ok = st.ok;
  if (ok && !settings_.map_pcd_file.empty()) {
    const MapStatus pcd =
        writeFileAtomically(settings_.map_pcd_file, encodeSurfelsPcd(snapshot, info.frame_id));
    if (pcd.ok) {
      m << "; " << snapshot.surfels << " surfels exported to " << settings_.map_pcd_file;
    } else {
      m << "; the surfel export failed: " << pcd.message;
      ok = false;
    }
  }
  *message = m.str();
  {
    std::lock_guard<std::mutex> lock(tracker_mutex_);
    if (st.ok) map_refused_ = false;  // the refused file has been replaced on purpose
  }
  std::lock_guard<std::mutex> lock(stats_mutex_);
  stats_.map_status = *message;
  stats_.map_warning = !ok;
  return ok;
}

void AlignerRos::loadMapAtStart() {
  const std::string& path = settings_.map_file;
  const char* ns = pnh_.getNamespace().c_str();
  struct stat sb;
  std::string status;
  bool warning = false;
  if (stat(path.c_str(), &sb) != 0 && errno == ENOENT) {
    status = "no map file yet (" + path + "): building a new map";
    ROS_INFO("%s: %s", ns, status.c_str());
  } else {
    const ros::WallTime t0 = ros::WallTime::now();
    VoxelGrid grid(params_.grid);
    MapInfo info;
    MapStatus st = loadMap(path, params_.grid, &grid, &info);
    if (st.ok && info.frame_id != settings_.grid_frame) {
      st.ok = false;
      st.message = path + ": the map is in frame '" + info.frame_id + "' but grid_frame is '" +
                   settings_.grid_frame + "'";
    }
    if (!st.ok) {
      map_refused_ = true;
      warning = true;
      status = "refused at start, started with an empty map: " + st.message;
      ROS_ERROR(
          "%s: refusing the map file: %s; starting with an empty map (the file is left as "
          "it is: save_map_on_shutdown will not overwrite it, ~save_map will)",
          ns, st.message.c_str());
    } else {
      if (!info.has_pose) {
        ROS_WARN("%s: %s holds no pose: the first sweep is aligned from the grid origin", ns,
                 path.c_str());
      }
      const std::size_t voxels = grid.numVoxels(), surfels = grid.numSurfels();
      const std::size_t memory = grid.memoryBytes();
      // Continue where the map was saved: the next sweep is aligned from the saved pose.
      session_.resume(std::move(grid),
                      info.has_pose ? info.grid_from_sensor : Eigen::Isometry3d::Identity(),
                      info.sensor_frame);
      std::ostringstream m;
      m << "loaded " << voxels << " voxels (" << surfels << " surfels, " << st.bytes
        << " bytes) from " << path << " in " << std::fixed << std::setprecision(1)
        << msBetween(t0, ros::WallTime::now()) << " ms";
      status = m.str();
      ROS_INFO("%s: %s; continuing from the saved pose of '%s'", ns, status.c_str(),
               info.sensor_frame.c_str());
      std::lock_guard<std::mutex> lock(stats_mutex_);
      stats_.voxels = voxels;
      stats_.surfels = surfels;
      stats_.memory_bytes = memory;
    }
  }
  std::lock_guard<std::mutex> lock(stats_mutex_);
  stats_.map_status = status;
  stats_.map_warning = warning;
}

}  // namespace ll3d_aligner
