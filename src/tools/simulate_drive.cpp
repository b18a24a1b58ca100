// ll3d_simulate_drive: writes the built-in sample drive as a ROS 1 bag (/metaspin, /tf from
// local_utm to the sensor) and its ground truth as a TUM file. Deterministic for a seed.
#include <rosbag/bag.h>
#include <tf2_msgs/TFMessage.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>
#include <thread>

#include "bag_clouds.hpp"
#include "ll3d_aligner/ros/conversions.hpp"
#include "ll3d_aligner/sim/drive.hpp"

using namespace ll3d_aligner;

namespace {

void usage() {
  std::fprintf(
      stderr,
      "usage: ll3d_simulate_drive --bag OUT.bag --truth OUT.tum [--sweeps N (300)] "
      "[--seed S (1)] [--frame velodyne] [--gravity-frame local_utm] [--no-open-stretch]\n");
}

geometry_msgs::TransformStamped tfMsg(const Eigen::Isometry3d& T, double stamp,
                                      const std::string& parent, const std::string& child) {
  geometry_msgs::TransformStamped m;
  m.header.stamp = ros::Time(stamp);
  m.header.frame_id = parent;
  m.child_frame_id = child;
  m.transform = toTransformMsg(T);
  return m;
}

Eigen::Isometry3d interpolate(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b, double f) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() =
      Eigen::Quaterniond(a.linear()).slerp(f, Eigen::Quaterniond(b.linear())).toRotationMatrix();
  T.translation() = (1.0 - f) * a.translation() + f * b.translation();
  return T;
}

}  // namespace

int main(int argc, char** argv) {
  std::string bag_path, truth_path, frame = "velodyne", gravity_frame = "local_utm";
  sim::DriveParams dp;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        usage();
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--bag")
      bag_path = next();
    else if (a == "--truth")
      truth_path = next();
    else if (a == "--sweeps")
      dp.sweeps = std::atoi(next().c_str());
    else if (a == "--seed")
      dp.seed = static_cast<std::uint32_t>(std::atoi(next().c_str()));
    else if (a == "--frame")
      frame = next();
    else if (a == "--gravity-frame")
      gravity_frame = next();
    else if (a == "--no-open-stretch")
      dp.open_stretch = false;
    else {
      usage();
      return 2;
    }
  }
  if (bag_path.empty() || truth_path.empty() || dp.sweeps < 2) {
    usage();
    return 2;
  }
  const auto t0 = std::chrono::steady_clock::now();
  const sim::Drive d = sim::makeDrive(dp);
  rosbag::Bag bag;
  try {
    bag.open(bag_path, rosbag::bagmode::Write);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "ll3d_simulate_drive: cannot write '%s': %s\n", bag_path.c_str(),
                 e.what());
    return 1;
  }
  std::ofstream truth(truth_path);
  if (!truth) {
    std::fprintf(stderr, "ll3d_simulate_drive: cannot write '%s'\n", truth_path.c_str());
    return 1;
  }
  truth << "# stamp tx ty tz qx qy qz qw   (" << gravity_frame << "_from_" << frame
        << ", ground truth of the sample drive, seed " << dp.seed << ")\n";
  truth.precision(9);
  // Sweeps are cast two at a time (2 cores) and written in order.
  const int n = dp.sweeps;
  std::vector<std::vector<sim::SimPoint>> batch(2);
  for (int k = 0; k < n; k += 2) {
    std::vector<std::thread> workers;
    for (int j = 0; j < 2 && k + j < n; ++j) {
      workers.emplace_back([&, j]() {
        batch[j] = sim::simulateSweep(d.scene, d.world_from_sensor[k + j], dp.lidar,
                                      dp.seed * 100003u + static_cast<std::uint32_t>(k + j));
      });
    }
    for (auto& w : workers) w.join();
    for (int j = 0; j < 2 && k + j < n; ++j) {
      const int i = k + j;
      const double stamp = d.stamps[i];
      sensor_msgs::PointCloud2 cloud;
      tools::simCloud(batch[j], &cloud);
      cloud.header.stamp = ros::Time(stamp);
      cloud.header.frame_id = frame;
      cloud.header.seq = static_cast<std::uint32_t>(i);
      // The INS-like reference at the sweep's stamp and half-way to the next (20 Hz).
      tf2_msgs::TFMessage tf;
      tf.transforms.push_back(tfMsg(d.reported[i], stamp, gravity_frame, frame));
      bag.write("/tf", ros::Time(stamp), tf);
      bag.write("/metaspin", ros::Time(stamp), cloud);
      if (i + 1 < n) {
        tf2_msgs::TFMessage mid;
        mid.transforms.push_back(tfMsg(interpolate(d.reported[i], d.reported[i + 1], 0.5),
                                       0.5 * (stamp + d.stamps[i + 1]), gravity_frame, frame));
        bag.write("/tf", ros::Time(0.5 * (stamp + d.stamps[i + 1])), mid);
      }
      const Eigen::Isometry3d& T = d.world_from_sensor[i];
      const Eigen::Quaterniond q(T.linear());
      truth << stamp << ' ' << T.translation().x() << ' ' << T.translation().y() << ' '
            << T.translation().z() << ' ' << q.x() << ' ' << q.y() << ' ' << q.z() << ' ' << q.w()
            << '\n';
    }
    if ((k + 2) % 20 == 0 || k + 2 >= n)
      std::fprintf(stderr, "ll3d_simulate_drive: %d/%d sweeps\n", std::min(k + 2, n), n);
  }
  bag.close();
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::fprintf(stderr, "\nll3d_simulate_drive: %d sweeps, %.0f m, in %.1f s -> %s, %s\n", n,
               d.length, s, bag_path.c_str(), truth_path.c_str());
  return 0;
}
