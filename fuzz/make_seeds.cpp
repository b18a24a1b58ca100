// Writes the seed corpus of the fuzz targets in their input encoding (fuzz_targets.hpp):
//   make_seeds DIR   ->  DIR/fuzz_conversions/seed_*, DIR/fuzz_sweep/seed_*,
//                        DIR/fuzz_params/seed_*, DIR/fuzz_map/seed_*
// The seeds are valid clouds and plausible sweep sequences, so that the fuzzer starts from inputs
// that reach deep into the reader and the Tracker. Deterministic; the output is kept in git.
#include <sys/stat.h>

#include <cstdio>
#include <string>

#include "../test/ros/cloud_builder.hpp"
#include "fuzz_targets.hpp"

using namespace ll3d_aligner;
using namespace ll3d_aligner::fuzz;
using sensor_msgs::PointField;

namespace {

// The tests' driver layout (test/ros/cloud_builder.hpp), `width` points a row.
sensor_msgs::PointCloud2 driverCloud(const PointVector& pts, std::uint32_t width, bool f64,
                                     std::uint32_t pad) {
  return test::makeCloud(pts, width, static_cast<std::uint32_t>(pts.size() / width), f64, pad);
}

void write(const std::string& path, const Output& out) {
  FILE* f = std::fopen(path.c_str(), "wb");
  if (f == nullptr) {
    std::perror(path.c_str());
    std::exit(1);
  }
  std::fwrite(out.bytes().data(), 1, out.bytes().size(), f);
  std::fclose(f);
  std::printf("%s (%zu bytes)\n", path.c_str(), out.bytes().size());
}

void putTransform(Output* o, double x, double y, double z, double qw, double qx, double qy,
                  double qz) {
  for (double v : {x, y, z, qw, qx, qy, qz}) o->put<double>(v);
}

// One synthetic sweep (kind 1) at (x, y, yaw), stamp previous + dt_steps·10 ms, level gravity.
void syntheticSweep(Output* o, std::uint8_t seed, float x, float y, float yaw,
                    std::uint8_t dt_steps, bool hint, bool child) {
  o->put<std::uint8_t>(1);  // kind: synthetic scene
  o->put<std::uint8_t>(seed);
  o->put<float>(x);
  o->put<float>(y);
  o->put<float>(yaw);
  o->put<std::uint8_t>(0);  // frame "velodyne"
  o->put<std::uint8_t>(1);  // stamp: previous + dt
  o->put<std::uint8_t>(dt_steps);
  o->put<std::uint8_t>(2);  // gravity: quaternion of gravity_frame <- cloud
  putTransform(o, 0, 0, 0, std::cos(yaw / 2), 0, 0, std::sin(yaw / 2));
  o->put<std::uint8_t>(hint ? 1 : 0);
  if (hint) putTransform(o, 0.3, 0, 0, 1, 0, 0, 0);
  o->put<std::uint8_t>(child ? 1 : 0);
  if (child) putTransform(o, 0, 0, -1.8, 1, 0, 0, 0);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: make_seeds DIR\n");
    return 2;
  }
  const std::string dir = argv[1];
  const std::string conv = dir + "/fuzz_conversions", sweep = dir + "/fuzz_sweep";
  ::mkdir(dir.c_str(), 0755);
  ::mkdir(conv.c_str(), 0755);
  ::mkdir(sweep.c_str(), 0755);

  // ---- fuzz_conversions: valid clouds of each layout the reader supports ----
  const PointVector scene = syntheticScene(1, 0.0f, 0.0f, 0.0f);
  PointVector some(scene.begin(), scene.begin() + 64);
  some[5] = Eigen::Vector3f(NAN, 0.0f, 1.0f);  // a non-finite point is skipped
  {
    Output o;
    encodeCloud(driverCloud(some, 16, false, 0), &o);
    write(conv + "/seed_float32_driver", o);
  }
  {
    Output o;
    encodeCloud(driverCloud(some, 8, true, 24), &o);
    write(conv + "/seed_float64_row_padding", o);
  }
  {
    Output o;
    sensor_msgs::PointCloud2 msg;
    writePointCloud2(some, Eigen::Isometry3d::Identity(), std_msgs::Header(), &msg);
    encodeCloud(msg, &o);
    write(conv + "/seed_dense_xyz", o);
  }
  {
    Output o;
    sensor_msgs::PointCloud2 msg = driverCloud(some, 16, false, 0);
    msg.width = msg.height = 0;
    msg.data.clear();
    encodeCloud(msg, &o);
    write(conv + "/seed_empty", o);
  }

  // ---- fuzz_sweep: drives through the small scene ----
  {
    // Straight ahead, 0.3 m and 100 ms a sweep, level gravity, constant-velocity prediction.
    Output o;
    o.put<std::uint8_t>(0x6F);  // config: 17 iterations, accelerate, coarse levels 3
    for (int i = 0; i < 6; ++i)
      syntheticSweep(&o, static_cast<std::uint8_t>(i), 0.3f * i, 0, 0, 10, false, false);
    write(sweep + "/seed_straight", o);
  }
  {
    // With an odometry hint and publish_child_frame, turning slowly.
    Output o;
    o.put<std::uint8_t>(0xAB);  // gate on, require convergence, coarse levels 1
    for (int i = 0; i < 6; ++i) {
      syntheticSweep(&o, static_cast<std::uint8_t>(i), 0.3f * i, 0.02f * i, 0.01f * i, 10, true,
                     true);
    }
    write(sweep + "/seed_hint_child", o);
  }
  {
    // Time trouble: a duplicate stamp, a stamp going backwards, a reset request, a raw cloud.
    Output o;
    o.put<std::uint8_t>(0x2C);
    syntheticSweep(&o, 1, 0, 0, 0, 10, false, false);
    syntheticSweep(&o, 2, 0.3f, 0, 0, 10, false, false);
    syntheticSweep(&o, 3, 0.6f, 0, 0, 0, false, false);  // duplicate stamp
    o.put<std::uint8_t>(1);                              // backwards by 50 ms
    o.put<std::uint8_t>(4);
    o.put<float>(0.9f);
    o.put<float>(0.0f);
    o.put<float>(0.0f);
    o.put<std::uint8_t>(0);
    o.put<std::uint8_t>(2);
    o.put<std::uint8_t>(5);
    o.put<std::uint8_t>(0);
    o.put<std::uint8_t>(0);
    o.put<std::uint8_t>(0);
    o.put<std::uint8_t>(2);  // the reset service
    o.put<std::uint8_t>(0);  // a raw driver-layout cloud, stamped (sec, nsec)
    encodeCloud(driverCloud(PointVector(scene.begin(), scene.begin() + 512), 64, true, 0), &o);
    o.put<std::uint8_t>(0);
    o.put<std::uint8_t>(0);
    o.put<std::uint32_t>(1700000000u);
    o.put<std::uint32_t>(500000000u);
    o.put<std::uint8_t>(1);  // gravity as a raw vector
    for (double v : {0.0, 0.0, 1.0}) o.put<double>(v);
    o.put<std::uint8_t>(0);
    o.put<std::uint8_t>(0);
    write(sweep + "/seed_time_trouble", o);
  }

  // ---- fuzz_params: the generated file, a short one, one with an error ----
  const std::string params = dir + "/fuzz_params", map = dir + "/fuzz_map";
  ::mkdir(params.c_str(), 0755);
  ::mkdir(map.c_str(), 0755);
  auto text = [](const std::string& t) {
    Output o;
    o.putBytes(std::vector<std::uint8_t>(t.begin(), t.end()));
    return o;
  };
  write(params + "/seed_config_aligner_yaml", text(annotatedYaml()));
  write(params + "/seed_short",
        text("voxel_size: 1  # m\ngrid_frame: 'map'\ndeskew: off\nmax_speed: 2.5e1\n"
             "accelerate: false\nodom_frame: \"\"\n"));
  write(params + "/seed_error", text("voxel_size: 0.5\nvoxel_sise: 0.5\n"));

  // ---- fuzz_map: a valid map of the small scene (as is; and flagged for the CRC fix-up) ----
  {
    VoxelGrid grid(fuzzGridParams());
    grid.insert(syntheticScene(3, 0.0f, 0.0f, 0.0f), Eigen::Isometry3d::Identity());
    grid.insert(syntheticScene(4, 0.3f, 0.0f, 0.0f), Eigen::Isometry3d::Identity());
    MapInfo info;
    info.frame_id = "grid";
    info.sensor_frame = "velodyne";
    info.has_pose = true;
    info.grid_from_sensor.translation() = Eigen::Vector3d(0.3, 0.0, 0.0);
    std::vector<std::uint8_t> bytes;
    if (!encodeMap(grid, info, &bytes).ok) return 1;
    for (std::uint8_t flags : {0, 1}) {
      Output o;
      o.put<std::uint8_t>(flags);
      o.putBytes(bytes);
      write(map + (flags ? "/seed_map_crc_fixed" : "/seed_map"), o);
    }
  }
  return 0;
}
