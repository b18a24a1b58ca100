// ll3d_kitti_to_bag: converts a folder of KITTI Velodyne .bin sweeps into a bag (/metaspin,
// x y z intensity float32), stamped at a fixed rate, so real scans run through the same tools.
#include <rosbag/bag.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "bag_clouds.hpp"
#include "cli.hpp"
#include "ll3d_aligner/io/kitti_bin.hpp"

using namespace ll3d_aligner;

namespace {
void usage() {
  std::fprintf(
      stderr,
      "usage: ll3d_kitti_to_bag DIR OUT.bag [--frame velodyne] [--rate 10] [--start 1000]\n");
}
int fail(const std::string& m) { return tools::fail("ll3d_kitti_to_bag", m); }
}  // namespace

int main(int argc, char** argv) {
  std::string dir, out, frame = "velodyne";
  double rate = 10.0, start = 1000.0;
  tools::Args args(argc, argv, usage);
  while (args.more()) {
    const std::string a = args.next();
    if (a == "--frame") {
      frame = args.value();
    } else if (a == "--rate" || a == "--start") {
      const std::string v = args.value();
      double x = 0.0;
      const bool ok = tools::parseNumber(v, &x) &&
                      (a == "--rate" ? x > 0.0 && x <= 1e6
                                     : x >= tools::kMinBagStamp && x <= tools::kMaxBagStamp);
      if (!ok) {
        std::fprintf(stderr, "ll3d_kitti_to_bag: %s '%s': %s\n", a.c_str(), v.c_str(),
                     a == "--rate" ? "a rate in (0, 1e6] Hz is needed"
                                   : "a stamp in [1, 4e9] s is needed (a bag's time range)");
        return 2;
      }
      (a == "--rate" ? rate : start) = x;
    } else if (a == "-h" || a == "--help") {
      usage();
      return 0;
    } else if (!a.empty() && a[0] != '-' && dir.empty()) {
      dir = a;
    } else if (!a.empty() && a[0] != '-' && out.empty()) {
      out = a;
    } else {
      usage();
      return 2;
    }
  }
  if (dir.empty() || out.empty()) {
    usage();
    return 2;
  }
  std::vector<std::string> files;
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator(dir, ec))
    if (e.path().extension() == ".bin") files.push_back(e.path().string());
  if (ec) return fail("cannot read '" + dir + "': " + ec.message());
  if (files.empty()) return fail("no .bin file in '" + dir + "'");
  std::sort(files.begin(), files.end());
  if (start + static_cast<double>(files.size() - 1) / rate > 4294967295.0)
    return fail("the last sweep's stamp (--start + its index / --rate) is past a bag's time range");
  // Written under a temporary name: a bad .bin leaves no partial bag.
  tools::AtomicOutput out_file(out);
  rosbag::Bag bag;
  try {
    bag.open(out_file.temp(), rosbag::bagmode::Write);
  } catch (const std::exception& e) {
    return fail("cannot write '" + out + "': " + e.what());
  }
  PointVector xyz;
  std::vector<float> intensity;
  for (std::size_t k = 0; k < files.size(); ++k) {
    const std::string err = io::readKittiBin(files[k], &xyz, &intensity);
    if (!err.empty()) {
      bag.close();
      return fail(err + " (no bag written)");
    }
    sensor_msgs::PointCloud2 msg;
    tools::xyziCloud(xyz, intensity, &msg);
    msg.header.stamp = ros::Time(start + k / rate);
    msg.header.frame_id = frame;
    msg.header.seq = static_cast<std::uint32_t>(k);
    bag.write("/metaspin", msg.header.stamp, msg);
  }
  bag.close();
  if (const std::string e = out_file.commit(); !e.empty()) return fail(e);
  std::fprintf(stderr, "ll3d_kitti_to_bag: %zu sweeps -> %s\n", files.size(), out.c_str());
  return 0;
}
