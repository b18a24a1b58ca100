// ll3d_record_tf: records what a user of the running aligner sees: for every metaspin stamp, the
// tf lookup `target_frame ← cloud frame` (grid_from_cloud), written as TUM. Used by the demo.
//   rosrun ll3d_aligner ll3d_record_tf _out:=traj.tum [_target_frame:=grid] metaspin:=/metaspin
// It subscribes only once another node (the aligner) has, so that `rosbag play
// --wait-for-subscribers` waits for the aligner, not for the recorder.
#include <ros/master.h>
#include <ros/ros.h>
#include <sensor_msgs/PointCloud2.h>
#include <tf2_ros/buffer.h>
#include <tf2_ros/transform_listener.h>

#include <deque>
#include <fstream>
#include <string>
#include <utility>

#include "cli.hpp"

int main(int argc, char** argv) {
  ros::init(argc, argv, "ll3d_record_tf");
  ros::NodeHandle nh, pnh("~");
  const std::string out = pnh.param<std::string>("out", "ll3d_trajectory.tum");
  const std::string target = pnh.param<std::string>("target_frame", "grid");
  const double wait = pnh.param("max_wait", 2.0);  // [s] how long a stamp may wait for its tf
  std::ofstream f(out);
  if (!f) {
    ROS_FATAL("ll3d_record_tf: cannot write '%s'", out.c_str());
    return 1;
  }
  f << "# stamp tx ty tz qx qy qz qw   (" << target << "_from_cloud from tf, ll3d_record_tf)\n";
  f.precision(9);
  tf2_ros::Buffer buffer(ros::Duration(60.0));
  tf2_ros::TransformListener listener(buffer);
  // Until a node other than this one subscribes to the topic (master's system state).
  const std::string topic = nh.resolveName("metaspin");
  auto othersSubscribe = [&]() {
    XmlRpc::XmlRpcValue args, result, payload;
    args[0] = ros::this_node::getName();
    if (!ros::master::execute("getSystemState", args, result, payload, false)) return false;
    if (payload.getType() != XmlRpc::XmlRpcValue::TypeArray || payload.size() < 2) return false;
    XmlRpc::XmlRpcValue& subs = payload[1];
    for (int i = 0; i < subs.size(); ++i) {
      if (subs[i].size() < 2 || static_cast<std::string>(subs[i][0]) != topic) continue;
      for (int j = 0; j < subs[i][1].size(); ++j) {
        if (static_cast<std::string>(subs[i][1][j]) != ros::this_node::getName()) return true;
      }
    }
    return false;
  };
  const ros::WallTime give_up = ros::WallTime::now() + ros::WallDuration(60.0);
  while (ros::ok() && !othersSubscribe() && ros::WallTime::now() < give_up) {
    ros::WallDuration(0.1).sleep();
  }
  std::deque<std::pair<ros::Time, std::string>> pending;  // bounded below
  std::size_t written = 0, missed = 0;
  ros::Subscriber sub = nh.subscribe<sensor_msgs::PointCloud2>(
      "metaspin", 10, [&](const sensor_msgs::PointCloud2::ConstPtr& m) {
        if (pending.size() < 1000) pending.emplace_back(m->header.stamp, m->header.frame_id);
      });
  ros::WallTimer timer =
      nh.createWallTimer(ros::WallDuration(0.02), [&](const ros::WallTimerEvent&) {
        while (!pending.empty()) {
          const auto& [stamp, frame] = pending.front();
          try {
            const auto t = buffer.lookupTransform(target, frame, stamp).transform;
            f << ll3d_aligner::tools::stampText(stamp.sec, stamp.nsec) << ' ' << t.translation.x
              << ' ' << t.translation.y << ' ' << t.translation.z << ' ' << t.rotation.x << ' '
              << t.rotation.y << ' ' << t.rotation.z << ' ' << t.rotation.w << '\n';
            ++written;
          } catch (const tf2::TransformException&) {
            // Not yet there: wait, unless it is older than max_wait (then it never came).
            if ((ros::Time::now() - stamp).toSec() < wait && ros::Time::now() >= stamp) break;
            ++missed;
          }
          pending.pop_front();
        }
      });
  ros::spin();
  f.flush();
  std::fprintf(stderr, "ll3d_record_tf: %zu poses written to %s, %zu stamps without tf\n", written,
               out.c_str(), missed);
  return 0;
}
