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
#include "ll3d_aligner/io/kitti_bin.hpp"

using namespace ll3d_aligner;

int main(int argc, char** argv) {
  std::string dir, out, frame = "velodyne";
  double rate = 10.0, start = 1000.0;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--frame" && i + 1 < argc)
      frame = argv[++i];
    else if (a == "--rate" && i + 1 < argc)
      rate = std::atof(argv[++i]);
    else if (a == "--start" && i + 1 < argc)
      start = std::atof(argv[++i]);
    else if (dir.empty())
      dir = a;
    else if (out.empty())
      out = a;
    else
      dir.clear(), i = argc;
  }
  if (dir.empty() || out.empty() || !(rate > 0.0)) {
    std::fprintf(
        stderr,
        "usage: ll3d_kitti_to_bag DIR OUT.bag [--frame velodyne] [--rate 10] [--start 1000]\n");
    return 2;
  }
  std::vector<std::string> files;
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator(dir, ec))
    if (e.path().extension() == ".bin") files.push_back(e.path().string());
  if (ec) {
    std::fprintf(stderr, "ll3d_kitti_to_bag: cannot read '%s': %s\n", dir.c_str(),
                 ec.message().c_str());
    return 1;
  }
  if (files.empty()) {
    std::fprintf(stderr, "ll3d_kitti_to_bag: no .bin file in '%s'\n", dir.c_str());
    return 1;
  }
  std::sort(files.begin(), files.end());
  rosbag::Bag bag;
  try {
    bag.open(out, rosbag::bagmode::Write);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "ll3d_kitti_to_bag: cannot write '%s': %s\n", out.c_str(), e.what());
    return 1;
  }
  PointVector xyz;
  std::vector<float> intensity;
  for (std::size_t k = 0; k < files.size(); ++k) {
    const std::string err = io::readKittiBin(files[k], &xyz, &intensity);
    if (!err.empty()) {
      std::fprintf(stderr, "ll3d_kitti_to_bag: %s\n", err.c_str());
      return 1;
    }
    sensor_msgs::PointCloud2 msg;
    tools::xyziCloud(xyz, intensity, &msg);
    msg.header.stamp = ros::Time(start + k / rate);
    msg.header.frame_id = frame;
    msg.header.seq = static_cast<std::uint32_t>(k);
    bag.write("/metaspin", msg.header.stamp, msg);
  }
  bag.close();
  std::fprintf(stderr, "ll3d_kitti_to_bag: %zu sweeps -> %s\n", files.size(), out.c_str());
  return 0;
}
