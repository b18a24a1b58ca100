// overload_monitor: the measuring node of benchmarks/overload.py. Records the wall time at which
// each /clock message (rosbag play publishes the clock up to a message's time before the
// message) and each grid -> * tf (by stamp) arrives here, and the last /diagnostics status of
// the aligner. It does not subscribe to the metaspins: a second 3 MB subscriber in this process
// lagged behind the nodelet (roscpp reads every connection in one thread) and made its arrival
// times useless as "publication" times. When /clock has been silent for `--idle` wall seconds
// after the first clock (the bag has ended), it advances /clock itself for 3 wall seconds
// (the nodelet's diagnostics timer runs on ROS time, so its last counters come out), writes
// everything to OUT and exits.
//
// Built by overload.py with g++ against Debian's roscpp (not part of the package's CMake).
#include <diagnostic_msgs/DiagnosticArray.h>
#include <ros/ros.h>
#include <rosgraph_msgs/Clock.h>
#include <tf2_msgs/TFMessage.h>

#include <cstdio>
#include <map>
#include <mutex>
#include <string>
#include <utility>
#include <vector>

namespace {

std::mutex g_mutex;
std::map<ros::Time, double> g_tf_wall;           // stamp -> wall arrival [s]
std::vector<std::pair<double, double>> g_clock;  // (sim, wall arrival) of each new /clock
std::map<std::string, std::string> g_diag;
ros::Time g_last_clock;
double g_last_clock_wall = 0.0;

double wallNow() { return ros::WallTime::now().toSec(); }

void onTf(const tf2_msgs::TFMessageConstPtr& m) {
  const double w = wallNow();
  std::lock_guard<std::mutex> lock(g_mutex);
  for (const auto& t : m->transforms) {
    if (t.header.frame_id == "grid") {
      g_tf_wall.emplace(t.header.stamp, w);
    }
  }
}

void onDiag(const diagnostic_msgs::DiagnosticArrayConstPtr& m) {
  std::lock_guard<std::mutex> lock(g_mutex);
  for (const auto& s : m->status) {
    const std::string suffix = ": aligner";
    if (s.name.size() < suffix.size() ||
        s.name.compare(s.name.size() - suffix.size(), suffix.size(), suffix) != 0) {
      continue;
    }
    g_diag["__message"] = s.message;
    for (const auto& kv : s.values) g_diag[kv.key] = kv.value;
  }
}

void onClock(const rosgraph_msgs::ClockConstPtr& c) {
  std::lock_guard<std::mutex> lock(g_mutex);
  if (c->clock > g_last_clock) {
    g_last_clock = c->clock;
    g_last_clock_wall = wallNow();
    g_clock.emplace_back(c->clock.toSec(), g_last_clock_wall);
  }
}

}  // namespace

int main(int argc, char** argv) {
  ros::init(argc, argv, "overload_monitor");
  if (argc < 2) {
    std::fprintf(stderr, "usage: overload_monitor OUT [--idle SECONDS]\n");
    return 2;
  }
  const std::string out = argv[1];
  const double idle = argc >= 4 ? std::atof(argv[3]) : 2.0;
  ros::NodeHandle nh;
  ros::Subscriber b = nh.subscribe("/tf", 1000, onTf);
  ros::Subscriber c = nh.subscribe("/diagnostics", 100, onDiag);
  ros::Subscriber d = nh.subscribe("/clock", 1000, onClock, ros::TransportHints().tcpNoDelay());
  ros::Publisher clock_pub = nh.advertise<rosgraph_msgs::Clock>("/clock", 10);
  ros::AsyncSpinner spinner(2);
  spinner.start();
  for (;;) {
    ros::WallDuration(0.05).sleep();
    if (!ros::ok()) break;
    std::lock_guard<std::mutex> lock(g_mutex);
    if (!g_clock.empty() && g_last_clock_wall > 0.0 && wallNow() - g_last_clock_wall > idle) break;
  }
  // The bag has ended: advance ROS time so that the nodelet's timers fire once more.
  ros::Time t;
  std::size_t n_clock = 0;
  {
    std::lock_guard<std::mutex> lock(g_mutex);
    t = g_last_clock;
    n_clock = g_clock.size();
  }
  for (int i = 0; i < 60 && ros::ok(); ++i) {
    t += ros::Duration(0.05);
    rosgraph_msgs::Clock msg;
    msg.clock = t;
    clock_pub.publish(msg);
    ros::WallDuration(0.05).sleep();
  }
  std::lock_guard<std::mutex> lock(g_mutex);
  FILE* f = std::fopen(out.c_str(), "w");
  if (!f) return 1;
  for (std::size_t i = 0; i < n_clock; ++i) {
    std::fprintf(f, "clock %.9f %.6f\n", g_clock[i].first, g_clock[i].second);
  }
  for (const auto& [stamp, w] : g_tf_wall) std::fprintf(f, "tf %.9f %.6f\n", stamp.toSec(), w);
  for (const auto& [k, v] : g_diag) std::fprintf(f, "diag %s\t%s\n", k.c_str(), v.c_str());
  std::fclose(f);
  std::fprintf(stderr, "overload_monitor: %zu clock, %zu tf -> %s\n", n_clock, g_tf_wall.size(),
               out.c_str());
  spinner.stop();
  return 0;
}
