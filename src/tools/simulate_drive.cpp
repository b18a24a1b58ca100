// ll3d_simulate_drive: writes a built-in sample drive as a ROS 1 bag (/metaspin, /tf from
// local_utm to the sensor) and its ground truth as a TUM file (optionally the truth label of every
// return). Deterministic for a seed; the effects of sim::DriveParams are options.
#include <rosbag/bag.h>
#include <tf2_msgs/TFMessage.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <optional>
#include <string>
#include <thread>

#include "bag_clouds.hpp"
#include "cli.hpp"
#include "ll3d_aligner/ros/conversions.hpp"
#include "ll3d_aligner/sim/drive.hpp"

using namespace ll3d_aligner;

namespace {

void usage() {
  std::fprintf(
      stderr,
      "usage: ll3d_simulate_drive --bag OUT.bag --truth OUT.tum [--drive NAME (default)]\n"
      "         [--sweeps N] [--seed S (1)] [--frame velodyne] [--gravity-frame local_utm]\n"
      "         [--no-open-stretch] [--movers N] [--vegetation none|low|medium|high]\n"
      "         [--beam-calibration-error] [--open-field L] [--motion-distortion]\n"
      "         [--speed V] [--start-speed V] [--drop-every K] [--gaps] [--prior-noise]\n"
      "         [--start-stamp S (1000)] [--labels OUT.labels]\n"
      "  --drive NAME: one of the named drives (%s); the options after it change it.\n"
      "  Stamps and the truth are the start of each spin; with --motion-distortion each column\n"
      "  fires at stamp + its 'time' field, its points in the sensor frame of that instant.\n"
      "  OUT.labels: per published sweep, float64 stamp, uint32 n, then n uint8 labels (0 static,\n"
      "  1 ground, 2 mover, 3 vegetation) in the order of the cloud's points (little-endian).\n",
      [] {
        static std::string names;
        for (const std::string& n : sim::driveNames()) names += (names.empty() ? "" : ", ") + n;
        return names.c_str();
      }());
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

int fail(const std::string& m) { return tools::fail("ll3d_simulate_drive", m); }

}  // namespace

int main(int argc, char** argv) {
  std::string bag_path, truth_path, labels_path, frame = "velodyne", gravity_frame = "local_utm";
  sim::DriveParams dp;
  const auto number = tools::parseNumber;
  tools::Args args(argc, argv, usage);
  while (args.more()) {
    const std::string a = args.next();
    auto next = [&args]() { return args.value(); };
    if (a == "--bag")
      bag_path = next();
    else if (a == "--truth")
      truth_path = next();
    else if (a == "--sweeps") {
      double v = 0.0;
      if (!number(next(), &v) || v != std::floor(v) || v < 2.0 || v > 1e6) {
        std::fprintf(stderr, "ll3d_simulate_drive: --sweeps needs a whole number in [2, 1e6]\n");
        return 2;
      }
      dp.sweeps = static_cast<int>(v);
    } else if (a == "--seed") {
      double v = 0.0;
      if (!number(next(), &v) || v != std::floor(v) || v < 0.0 || v > 4294967295.0) {
        std::fprintf(stderr, "ll3d_simulate_drive: --seed needs a whole number in [0, 2^32)\n");
        return 2;
      }
      dp.seed = static_cast<std::uint32_t>(v);
    } else if (a == "--frame")
      frame = next();
    else if (a == "--gravity-frame")
      gravity_frame = next();
    else if (a == "--no-open-stretch")
      dp.open_stretch = false;
    else if (a == "--drive") {
      const std::string name = next();
      if (!sim::namedDrive(name, &dp)) {
        std::fprintf(stderr, "ll3d_simulate_drive: unknown drive '%s'\n", name.c_str());
        usage();
        return 2;
      }
    } else if (a == "--vegetation") {
      const std::string v = next();
      if (v == "none")
        dp.vegetation = sim::VegetationLevel::kNone;
      else if (v == "low")
        dp.vegetation = sim::VegetationLevel::kLow;
      else if (v == "medium")
        dp.vegetation = sim::VegetationLevel::kMedium;
      else if (v == "high")
        dp.vegetation = sim::VegetationLevel::kHigh;
      else {
        usage();
        return 2;
      }
    } else if (a == "--beam-calibration-error")
      dp.beam_calibration_error = true;
    else if (a == "--motion-distortion")
      dp.motion_distortion = true;
    else if (a == "--gaps")
      dp.gaps = true;
    else if (a == "--prior-noise")
      dp.prior_noise = true;
    else if (a == "--labels")
      labels_path = next();
    else if (a == "--start-stamp") {
      double v = 0.0;
      if (!number(next(), &v) || v < tools::kMinBagStamp || v > tools::kMaxBagStamp) {
        std::fprintf(stderr, "ll3d_simulate_drive: --start-stamp needs seconds in [1, 4e9]\n");
        return 2;
      }
      dp.start_stamp = v;
    } else if (a == "--movers" || a == "--open-field" || a == "--speed" || a == "--start-speed" ||
               a == "--drop-every") {
      double v = 0.0;
      if (!number(next(), &v) || v < 0.0 || v > 1e6) {
        std::fprintf(stderr, "ll3d_simulate_drive: %s needs a number >= 0\n", a.c_str());
        return 2;
      }
      if (a == "--movers") dp.movers = static_cast<int>(v);
      if (a == "--open-field") dp.open_field = v;
      if (a == "--speed") dp.speed = v;
      if (a == "--start-speed") dp.start_speed = v;
      if (a == "--drop-every") dp.drop_every = static_cast<int>(v);
    } else {
      usage();
      return 2;
    }
  }
  if (dp.speed <= 0.0) {
    std::fprintf(stderr, "ll3d_simulate_drive: --speed must be > 0\n");
    return 2;
  }
  if (bag_path.empty() || truth_path.empty() || dp.sweeps < 2) {
    usage();
    return 2;
  }
  const auto t0 = std::chrono::steady_clock::now();
  const sim::Drive d = sim::makeDrive(dp);
  // Every output under a temporary name until all are complete (tools::AtomicOutput).
  tools::AtomicOutput bag_file(bag_path), truth_file(truth_path);
  std::optional<tools::AtomicOutput> labels_file;
  rosbag::Bag bag;
  try {
    bag.open(bag_file.temp(), rosbag::bagmode::Write);
  } catch (const std::exception& e) {
    return fail("cannot write '" + bag_path + "': " + e.what());
  }
  std::ofstream truth(truth_file.temp());
  if (!truth) return fail("cannot write '" + truth_path + "'");
  truth << "# stamp tx ty tz qx qy qz qw   (" << gravity_frame << "_from_" << frame
        << ", ground truth of the sample drive, seed " << dp.seed << ")\n";
  truth.precision(9);
  std::ofstream labels;
  if (!labels_path.empty()) {
    labels_file.emplace(labels_path);
    labels.open(labels_file->temp(), std::ios::binary);
    if (!labels) return fail("cannot write '" + labels_path + "'");
  }
  std::size_t counts[4] = {0, 0, 0, 0}, written = 0;
  // Sweeps are cast two at a time (2 cores) and written in order.
  const int n = dp.sweeps;
  std::vector<std::vector<sim::SimPoint>> batch(2);
  for (int k = 0; k < n; k += 2) {
    std::vector<std::thread> workers;
    for (int j = 0; j < 2 && k + j < n; ++j) {
      workers.emplace_back([&, j]() {
        if (d.published[static_cast<std::size_t>(k + j)]) {
          batch[j] = sim::simulateDriveSweep(d, k + j);
        } else {
          batch[j].clear();
        }
      });
    }
    for (auto& w : workers) w.join();
    for (int j = 0; j < 2 && k + j < n; ++j) {
      const int i = k + j;
      const double stamp = d.stamps[i];
      // The INS-like reference at the sweep's stamp and half-way to the next (20 Hz), also for
      // sweeps missing from the bag.
      tf2_msgs::TFMessage tf;
      tf.transforms.push_back(tfMsg(d.reported[i], stamp, gravity_frame, frame));
      bag.write("/tf", ros::Time(stamp), tf);
      if (d.published[static_cast<std::size_t>(i)]) {
        ++written;
        sensor_msgs::PointCloud2 cloud;
        tools::simCloud(batch[j], &cloud);
        cloud.header.stamp = ros::Time(stamp);
        cloud.header.frame_id = frame;
        cloud.header.seq = static_cast<std::uint32_t>(i);
        bag.write("/metaspin", ros::Time(stamp), cloud);
        if (labels.is_open()) {
          const std::uint32_t np = static_cast<std::uint32_t>(batch[j].size());
          std::vector<std::uint8_t> l(np);
          for (std::uint32_t q = 0; q < np; ++q)
            l[q] = static_cast<std::uint8_t>(batch[j][q].label);
          labels.write(reinterpret_cast<const char*>(&stamp), sizeof(stamp));
          labels.write(reinterpret_cast<const char*>(&np), sizeof(np));
          labels.write(reinterpret_cast<const char*>(l.data()), static_cast<std::streamsize>(np));
        }
        for (const sim::SimPoint& sp : batch[j]) ++counts[static_cast<int>(sp.label) & 3];
        const Eigen::Isometry3d& T = d.world_from_sensor[i];
        const Eigen::Quaterniond q(T.linear());
        truth << tools::stampText(stamp) << ' ' << T.translation().x() << ' ' << T.translation().y()
              << ' ' << T.translation().z() << ' ' << q.x() << ' ' << q.y() << ' ' << q.z() << ' '
              << q.w() << '\n';
      }
      if (i + 1 < n) {
        tf2_msgs::TFMessage mid;
        mid.transforms.push_back(tfMsg(interpolate(d.reported[i], d.reported[i + 1], 0.5),
                                       0.5 * (stamp + d.stamps[i + 1]), gravity_frame, frame));
        bag.write("/tf", ros::Time(0.5 * (stamp + d.stamps[i + 1])), mid);
      }
    }
    if ((k + 2) % 20 == 0 || k + 2 >= n)
      std::fprintf(stderr, "ll3d_simulate_drive: %d/%d sweeps\n", std::min(k + 2, n), n);
  }
  bag.close();
  truth.close();
  if (!truth) return fail("writing '" + truth_path + "' failed");
  if (labels.is_open()) {
    labels.close();
    if (!labels) return fail("writing '" + labels_path + "' failed");
  }
  for (tools::AtomicOutput* f : {&bag_file, &truth_file, labels_file ? &*labels_file : nullptr}) {
    if (f == nullptr) continue;
    if (const std::string e = f->commit(); !e.empty()) return fail(e);
  }
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double all = std::max<double>(1.0, counts[0] + counts[1] + counts[2] + counts[3]);
  std::fprintf(stderr,
               "\nll3d_simulate_drive: %zu of %d sweeps written, %.0f m, in %.1f s -> %s, %s\n"
               "  returns: static %.1f %%, ground %.1f %%, movers %.1f %%, vegetation %.1f %%\n",
               written, n, d.length, s, bag_path.c_str(), truth_path.c_str(),
               100.0 * counts[0] / all, 100.0 * counts[1] / all, 100.0 * counts[2] / all,
               100.0 * counts[3] / all);
  return 0;
}
