// The fuzz entry points, shared by the libFuzzer executables (fuzz_*.cpp, clang, ASan + UBSan)
// and by the regression gtest (test/test_fuzz_regressions.cpp, the normal build), which runs them
// over every file in fuzz/corpus/<target>/ and fuzz/regressions/<target>/.
//
// Input encoding (little-endian, read front to back; bytes past the end read as zero, so every
// input is valid):
//
//   cloud   := u8 nfields (mod 9), nfields × field, u32 width, u32 height, u32 point_step,
//              u32 row_step, u8 flags (bit 0 is_bigendian, bit 1 is_dense), u32 data_size,
//              min(data_size, kMax, left) bytes of data; the rest of data_size (capped at kMax)
//              repeats those bytes (zeros when there are none)
//   field   := u8 name (0-3: "x" "y" "z" "intensity"; n >= 4: the next (n - 4) % 8 bytes),
//              u32 offset, u8 datatype, u32 count
//
//   fuzzConversions: cloud
//   fuzzSweep:       u8 config, then up to kMaxSweeps × sweep
//   fuzzParams:      the text of a parameters file (config/aligner.yaml's format)
//   fuzzMap:         u8 flags (bit 0: the last 4 bytes are replaced by the CRC-32 of the rest, so
//                    that the fuzzer gets past the checksum), then a map file's bytes
//   sweep   := u8 kind (% 4: 0 raw cloud, 1 synthetic scene, 2 reset service, 3 synthetic
//              scene with corrupted bytes), the cloud or the scene, u8 frame, stamp, gravity, hint,
//              child
//   scene   := u8 seed, f32 x, f32 y, f32 yaw (the sensor pose in the scene)  [kind 3: + u8 n,
//              n × (u16 position, u8 xor)]
//   stamp   := u8 mode (% 4: 0 u32 sec, u32 nsec raw; 1 previous + u8·10 ms; 2 previous −
//              u8·10 ms; 3 f64 raw, given to the Tracker directly)
//   gravity := u8 mode (% 3: 0 none; 1 f64 ×3 raw vector, given to the Tracker directly;
//              2 f64 ×4 quaternion w x y z of gravity_frame ← cloud)
//   hint    := u8 mode (% 2: 0 none; 1 f64 ×7 translation xyz, quaternion w x y z)
//   child   := u8 mode (% 2: 0 publish to the cloud frame; 1 f64 ×7 child_from_cloud)
//
// make_seeds.cpp writes valid inputs in this encoding with the encoders below.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <exception>
#include <optional>
#include <string>
#include <vector>

#include <geometry_msgs/PoseStamped.h>
#include <geometry_msgs/Transform.h>
#include <sensor_msgs/PointCloud2.h>
#include <sensor_msgs/PointField.h>

#include "ll3d_aligner/core/map_io.hpp"
#include "ll3d_aligner/core/params.hpp"
#include "ll3d_aligner/core/session.hpp"
#include "ll3d_aligner/ros/conversions.hpp"

namespace ll3d_aligner {
namespace fuzz {

/// Caps of the decoded sizes: large enough to reach every branch, small enough to run fast.
constexpr std::size_t kMaxConversionData = 1 << 16;  // bytes of PointCloud2::data
constexpr std::size_t kMaxSweepData = 1 << 16;       // per sweep of fuzzSweep
constexpr int kMaxSweeps = 6;

/// A violated invariant: print and abort (libFuzzer and the gtest both report the abort).
inline void require(bool ok, const char* what) {
  if (ok) return;
  std::fprintf(stderr, "fuzz invariant violated: %s\n", what);
  std::abort();
}

class Input {
 public:
  Input(const std::uint8_t* data, std::size_t size) : data_(data), size_(size) {}
  std::size_t left() const { return size_ - pos_; }

  template <typename T>
  T take() {
    unsigned char bytes[sizeof(T)] = {};
    const std::size_t n = std::min(sizeof(T), left());
    if (n > 0) std::memcpy(bytes, data_ + pos_, n);
    pos_ += n;
    T v;
    std::memcpy(&v, bytes, sizeof(T));
    return v;
  }
  /// Up to n bytes (fewer at the end of the input).
  std::vector<std::uint8_t> bytes(std::size_t n) {
    n = std::min(n, left());
    std::vector<std::uint8_t> out(data_ + pos_, data_ + pos_ + n);
    pos_ += n;
    return out;
  }

 private:
  const std::uint8_t* data_;
  std::size_t size_;
  std::size_t pos_ = 0;
};

/// The encoder matching Input (for make_seeds.cpp and tests).
class Output {
 public:
  template <typename T>
  void put(T v) {
    unsigned char b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    bytes_.insert(bytes_.end(), b, b + sizeof(T));
  }
  void putBytes(const std::vector<std::uint8_t>& b) {
    bytes_.insert(bytes_.end(), b.begin(), b.end());
  }
  const std::vector<std::uint8_t>& bytes() const { return bytes_; }

 private:
  std::vector<std::uint8_t> bytes_;
};

inline const char* const kFieldNames[4] = {"x", "y", "z", "intensity"};

inline sensor_msgs::PointCloud2 decodeCloud(Input& in, std::size_t max_data) {
  sensor_msgs::PointCloud2 msg;
  const int nfields = in.take<std::uint8_t>() % 9;
  for (int i = 0; i < nfields; ++i) {
    sensor_msgs::PointField f;
    const std::uint8_t tag = in.take<std::uint8_t>();
    if (tag < 4) {
      f.name = kFieldNames[tag];
    } else {
      const std::vector<std::uint8_t> name = in.bytes(static_cast<std::size_t>((tag - 4) % 8));
      f.name.assign(name.begin(), name.end());
    }
    f.offset = in.take<std::uint32_t>();
    f.datatype = in.take<std::uint8_t>();
    f.count = in.take<std::uint32_t>();
    msg.fields.push_back(f);
  }
  msg.width = in.take<std::uint32_t>();
  msg.height = in.take<std::uint32_t>();
  msg.point_step = in.take<std::uint32_t>();
  msg.row_step = in.take<std::uint32_t>();
  const std::uint8_t flags = in.take<std::uint8_t>();
  msg.is_bigendian = (flags & 1) != 0;
  msg.is_dense = (flags & 2) != 0;
  const std::size_t size = std::min<std::size_t>(in.take<std::uint32_t>(), max_data);
  msg.data = in.bytes(size);
  const std::size_t given = msg.data.size();
  msg.data.resize(size);
  for (std::size_t filled = given; given > 0 && filled < size;) {
    const std::size_t n = std::min(filled, size - filled);
    std::memcpy(msg.data.data() + filled, msg.data.data(), n);
    filled += n;
  }
  return msg;
}

/// Encodes `msg` so that decodeCloud returns it (field names other than x/y/z/intensity must be
/// at most 7 bytes; data at most the decoder's cap).
inline void encodeCloud(const sensor_msgs::PointCloud2& msg, Output* out) {
  out->put<std::uint8_t>(static_cast<std::uint8_t>(msg.fields.size()));
  for (const sensor_msgs::PointField& f : msg.fields) {
    int tag = -1;
    for (int i = 0; i < 4; ++i) {
      if (f.name == kFieldNames[i]) tag = i;
    }
    if (tag >= 0) {
      out->put<std::uint8_t>(static_cast<std::uint8_t>(tag));
    } else {
      out->put<std::uint8_t>(static_cast<std::uint8_t>(4 + f.name.size()));
      out->putBytes(std::vector<std::uint8_t>(f.name.begin(), f.name.end()));
    }
    out->put<std::uint32_t>(f.offset);
    out->put<std::uint8_t>(f.datatype);
    out->put<std::uint32_t>(f.count);
  }
  out->put<std::uint32_t>(msg.width);
  out->put<std::uint32_t>(msg.height);
  out->put<std::uint32_t>(msg.point_step);
  out->put<std::uint32_t>(msg.row_step);
  out->put<std::uint8_t>(
      static_cast<std::uint8_t>((msg.is_bigendian ? 1 : 0) | (msg.is_dense ? 2 : 0)));
  out->put<std::uint32_t>(static_cast<std::uint32_t>(msg.data.size()));
  out->putBytes(msg.data);
}

/// readPointCloud2 plus the invariants of its contract (conversions.hpp).
inline std::string checkedRead(const sensor_msgs::PointCloud2& msg, PointVector* points,
                               std::size_t* non_finite) {
  *non_finite = 12345;
  const std::string err = readPointCloud2(msg, points, non_finite);
  if (!err.empty()) {
    require(points->empty(), "a rejected cloud left points in the output");
    return err;
  }
  const std::uint64_t n = static_cast<std::uint64_t>(msg.width) * msg.height;
  require(points->size() + *non_finite == n, "points + non-finite != width*height");
  for (const Eigen::Vector3f& p : *points) require(p.allFinite(), "a non-finite point was read");
  return err;
}

// ---- fuzz_conversions ------------------------------------------------------------------------

inline int fuzzConversions(const std::uint8_t* data, std::size_t size) {
  Input in(data, size);
  const sensor_msgs::PointCloud2 msg = decodeCloud(in, kMaxConversionData);
  PointVector points;
  std::size_t non_finite = 0;
  if (!checkedRead(msg, &points, &non_finite).empty()) return 0;
  // The write side on what was read: a dense FLOAT32 cloud that reads back to the same points.
  sensor_msgs::PointCloud2 back;
  writePointCloud2(points, Eigen::Isometry3d::Identity(), msg.header, &back);
  PointVector again;
  require(checkedRead(back, &again, &non_finite).empty(), "a written cloud does not read back");
  require(again == points, "a written cloud reads back different points");
  return 0;
}

// ---- fuzz_sweep ------------------------------------------------------------------------------

/// Small grid so that the whole per-sweep path runs fast: 16 m × 16 m × 10 m of 1 m voxels (the
/// synthetic scene's 0.4 m spacing puts ~6 points in a voxel of a plane: surfels, associations and
/// accepted sweeps; with 0.5 m voxels no voxel ever held a surfel and every sweep was rejected).
constexpr std::size_t kFuzzGridSlots = 16 * 16 * 10;
inline GridParams fuzzGridParams() {
  GridParams g;
  g.voxel_size = 1.0;
  g.half_extent_xy = 8.0;
  g.z_min = -4.0;
  g.z_max = 6.0;
  g.max_points_per_voxel = 20;
  return g;
}

/// Points of a small scene (ground, two walls, a back wall, poles) seen from a sensor at (x, y)
/// with heading yaw, in the sensor frame; deterministic for a seed. ~1,500 points.
inline PointVector syntheticScene(std::uint8_t seed, float x, float y, float yaw) {
  std::uint32_t rng = 0x9E3779B9u ^ (static_cast<std::uint32_t>(seed) * 2654435761u);
  auto noise = [&rng]() {
    rng ^= rng << 13;
    rng ^= rng >> 17;
    rng ^= rng << 5;
    return (static_cast<float>(rng & 0xFFFF) / 65535.0f - 0.5f) * 0.02f;
  };
  PointVector world;
  for (float a = -6.0f; a <= 6.0f; a += 0.4f) {
    for (float b = -4.8f; b <= 4.8f; b += 0.4f) world.emplace_back(a, b, -1.5f + noise());
    for (float z = -1.5f; z <= 2.0f; z += 0.4f) {
      world.emplace_back(a, 5.0f + noise(), z);
      world.emplace_back(a, -5.0f + noise(), z);
    }
  }
  for (float b = -4.8f; b <= 4.8f; b += 0.4f) {
    for (float z = -1.5f; z <= 2.0f; z += 0.4f) world.emplace_back(6.5f + noise(), b, z);
  }
  for (float z = -1.5f; z <= 2.5f; z += 0.1f) {
    world.emplace_back(2.0f + noise(), 3.0f, z);
    world.emplace_back(-3.0f, -2.0f + noise(), z);
  }
  const float c = std::cos(yaw), s = std::sin(yaw);
  PointVector out;
  out.reserve(world.size());
  for (const Eigen::Vector3f& p : world) {
    const float dx = p.x() - x, dy = p.y() - y;
    out.emplace_back(c * dx + s * dy, -s * dx + c * dy, p.z());
  }
  return out;
}

inline Eigen::Vector3d takeVector3(Input& in) {
  const double x = in.take<double>(), y = in.take<double>(), z = in.take<double>();
  return Eigen::Vector3d(x, y, z);
}

inline geometry_msgs::Transform takeTransform(Input& in) {
  geometry_msgs::Transform t;
  t.translation.x = in.take<double>();
  t.translation.y = in.take<double>();
  t.translation.z = in.take<double>();
  t.rotation.w = in.take<double>();
  t.rotation.x = in.take<double>();
  t.rotation.y = in.take<double>();
  t.rotation.z = in.take<double>();
  return t;
}

inline bool fuzzValidFrame(const std::string& f) { return !f.empty() && f[0] != '/'; }

/// Was true while levellingRotation (src/core/closed_form.cpp) was not a rotation for gravity
/// within ~1e-5 rad of straight down (fixed; reproducer fuzz/regressions/fuzz_sweep/
/// levelling_antiparallel_gravity). Kept as a switch for a future known bug: while true, the
/// rigidity checks are skipped for grids started with gravity nearly down.
constexpr bool kTolerateKnownLevellingBug = false;

inline bool nearlyDown(const std::optional<Eigen::Vector3d>& up) {
  return up && up->allFinite() && up->norm() > 1e-9 && up->normalized().z() < -1.0 + 1e-6;
}

inline void requireRigid(const Eigen::Isometry3d& T, const char* what) {
  require(T.matrix().allFinite(), what);
  require((T.linear() * T.linear().transpose() - Eigen::Matrix3d::Identity()).norm() < 1e-9, what);
}

/// The nodelet's per-sweep path without a master: the same conversion, the core Session the
/// nodelet calls (AlignerRos::processCloud), and the output conversions (publishOutputs). tf2
/// lookups are replaced by the fuzzed transforms they would return (gravity: the third row of
/// gravity_frame ← cloud, as lookupGravity; hint: cloud_prev ← cloud, as lookupMotionHint);
/// publishing is replaced by building the messages.
class SweepHarness {
 public:
  explicit SweepHarness(std::uint8_t config) {
    AlignerParams a;
    a.max_iterations = 10 + (config & 7);
    a.max_alignment_points = 300;
    a.accelerate = (config & 8) != 0;
    a.gate_distance = (config & 16) != 0 ? 0.3 : 0.0;
    TrackerParams t;
    t.coarse_levels = (config >> 5) & 3;
    t.maneuver_factor = (config & 128) != 0 ? 8.0 : 1.0;
    t.max_consecutive_failures = 3;
    Params p;
    p.grid = fuzzGridParams();
    p.aligner = a;
    p.tracker = t;
    p.node.path_length = 4;
    session_.emplace(p);
  }

  void sweep(Input& in) {
    const int kind = in.take<std::uint8_t>() % 4;
    if (kind == 2) {  // the ~reset service (AlignerRos::resetService)
      session_->reset();
      return;
    }
    sensor_msgs::PointCloud2 msg;
    if (kind == 0) {
      msg = decodeCloud(in, kMaxSweepData);
    } else {
      const std::uint8_t seed = in.take<std::uint8_t>();
      const float x = in.take<float>(), y = in.take<float>(), yaw = in.take<float>();
      writePointCloud2(syntheticScene(seed, x, y, yaw), Eigen::Isometry3d::Identity(),
                       std_msgs::Header(), &msg);
      if (kind == 3) {
        const int n = in.take<std::uint8_t>();
        for (int i = 0; i < n && !msg.data.empty(); ++i) {
          const std::size_t pos = in.take<std::uint16_t>() % msg.data.size();
          msg.data[pos] ^= in.take<std::uint8_t>();
        }
      }
    }
    static const char* const kFrames[] = {"velodyne", "grid", "", "/velodyne", "lidar"};
    msg.header.frame_id = kFrames[in.take<std::uint8_t>() % 5];
    // Stamp: as the message carries it (mode 0), or relative to the previous one.
    double core_stamp = 0.0;
    const int smode = in.take<std::uint8_t>() % 4;
    if (smode == 0) {
      msg.header.stamp.sec = in.take<std::uint32_t>();
      msg.header.stamp.nsec = in.take<std::uint32_t>();  // unnormalized nsec are possible
      core_stamp = msg.header.stamp.toSec();
    } else if (smode == 3) {
      core_stamp = in.take<double>();  // NaN, ±inf: the Tracker's own guard (not via ROS)
    } else {
      const double d = in.take<std::uint8_t>() * 0.01;
      core_stamp = prev_core_stamp_ + (smode == 1 ? d : -d);
      if (core_stamp >= 0.0 && core_stamp < 4.0e9) msg.header.stamp.fromSec(core_stamp);
    }
    std::optional<Eigen::Vector3d> up;
    const int gmode = in.take<std::uint8_t>() % 3;
    if (gmode == 1) {
      up = takeVector3(in);
    } else if (gmode == 2) {
      geometry_msgs::Transform t = takeTransform(in);
      const Eigen::Vector3d u = toEigen(t).linear().row(2).transpose();  // as lookupGravity
      if (u.allFinite()) up = u;
    }
    std::optional<geometry_msgs::Transform> hint_msg, child_msg;
    if (in.take<std::uint8_t>() % 2 == 1) hint_msg = takeTransform(in);
    if (in.take<std::uint8_t>() % 2 == 1) child_msg = takeTransform(in);
    try {
      processCloud(msg, core_stamp, up, hint_msg, child_msg);
    } catch (const std::exception&) {
      // AlignerRos::workerLoop catches, logs and goes on; what was done before the throw stays.
      ++exceptions_;
    }
  }

  int exceptions() const { return exceptions_; }

 private:
  void processCloud(const sensor_msgs::PointCloud2& msg, double stamp,
                    const std::optional<Eigen::Vector3d>& up,
                    const std::optional<geometry_msgs::Transform>& hint_msg,
                    const std::optional<geometry_msgs::Transform>& child_msg) {
    // As AlignerRos::processCloud: the conversion, the session step, the outputs.
    PointVector points;
    std::size_t non_finite = 0;
    SweepInput in;
    in.refused = checkedRead(msg, &points, &non_finite);
    in.points = &points;
    in.stamp = stamp;
    in.frame = msg.header.frame_id;
    in.gravity_up = up;
    if (hint_msg) {  // the odometry frame's pose of the cloud: the fuzzed motions chained
      odom_ = odom_ * toEigen(*hint_msg);
      if (odom_.matrix().allFinite())
        in.odom_pose = odom_;
      else
        odom_ = Eigen::Isometry3d::Identity();
    }
    const std::vector<VoxelGrid::StoredVoxel> before = session_->tracker().grid().storedVoxels();
    const SessionResult res = session_->process(in);
    const SweepResult& result = res.sweep;
    if (std::isfinite(stamp)) prev_core_stamp_ = stamp;
    // A sweep that was refused, skipped or rejected leaves the map as it was (unless the grid
    // was dropped: a new frame, a reset after failures).
    const bool untouched = res.outcome == SessionResult::Outcome::kRefused ||
                           res.outcome == SessionResult::Outcome::kSkipped ||
                           res.outcome == SessionResult::Outcome::kPredicted;
    if (untouched && !res.cleared && !result.reset) {
      const std::vector<VoxelGrid::StoredVoxel> after = session_->tracker().grid().storedVoxels();
      require(after.size() == before.size(), "a rejected sweep changed the map");
      for (std::size_t i = 0; i < after.size(); ++i) {
        require(after[i].key == before[i].key &&
                    std::memcmp(&after[i].count, &before[i].count, sizeof(float)) == 0 &&
                    std::memcmp(after[i].cov, before[i].cov, sizeof(after[i].cov)) == 0,
                "a rejected sweep changed the map");
      }
    }
    if (result.status == SweepResult::Status::kStarted) {
      skip_rigidity_ = kTolerateKnownLevellingBug && nearlyDown(up);
    }
    if (!res.publish) return;
    // What the nodelet publishes must be a rigid transform: tf2 refuses NaN, and a sheared
    // rotation would distort everything downstream.
    if (!skip_rigidity_) {
      requireRigid(result.grid_from_cloud,
                   "the published grid_from_cloud is not a finite rigid transform");
    }
    require(result.twist.allFinite() && result.pose_covariance.allFinite() &&
                result.twist_covariance.allFinite(),
            "the published odometry is not finite");
    require(session_->path().size() <= 4, "the path is not bounded by path_length");
    publishOutputs(msg, points, result, child_msg);
    // The diagnostics' latency, (ros::Time::now() - stamp).toSec(), with "now" in 2023.
    latency_ = (ros::Time(1700000000, 0) - msg.header.stamp).toSec();
  }

  void publishOutputs(const sensor_msgs::PointCloud2& msg, const PointVector& points,
                      const SweepResult& result,
                      const std::optional<geometry_msgs::Transform>& child_msg) {
    const Eigen::Isometry3d& grid_from_cloud = result.grid_from_cloud;
    geometry_msgs::Transform t;
    if (!child_msg) {
      t = toTransformMsg(grid_from_cloud);
    } else {
      t = toTransformMsg(grid_from_cloud * toEigen(*child_msg).inverse());
    }
    const Eigen::Isometry3d back = toEigen(toTransformMsg(grid_from_cloud));
    require(skip_rigidity_ || (back.matrix() - grid_from_cloud.matrix()).cwiseAbs().maxCoeff() <=
                                  1e-9 * (1.0 + grid_from_cloud.translation().norm()),
            "toTransformMsg/toEigen do not round-trip the published pose");
    const geometry_msgs::Pose pose = toPoseMsg(grid_from_cloud);
    if (!skip_rigidity_) requireRigid(toEigen(pose), "toPoseMsg/toEigen gives a non-rigid pose");
    std_msgs::Header header;
    header.stamp = msg.header.stamp;
    header.frame_id = grid_frame_;
    sensor_msgs::PointCloud2 aligned;
    writePointCloud2(points, grid_from_cloud, header, &aligned);
    PointVector again;
    std::size_t non_finite = 0;
    require(checkedRead(aligned, &again, &non_finite).empty(),
            "the aligned cloud does not read back");
    // ~surfels (AlignerRos::publishSurfels): every surfel of the grid as a square in its plane.
    const VoxelGrid& grid = session_->tracker().grid();
    visualization_msgs::Marker marker;
    surfelMarker(grid, header, &marker);
    require(marker.points.size() == marker.colors.size() && marker.points.size() % 6 == 0,
            "a surfel marker's points and colours do not pair up in triangles");
    require(marker.points.size() <= 6 * grid.numSurfels(),
            "more surfels drawn than the grid counts");
    for (const geometry_msgs::Point& q : marker.points) {
      require(std::isfinite(q.x) && std::isfinite(q.y) && std::isfinite(q.z),
              "a surfel marker is not finite");
    }
    require(grid.numVoxels() <= kFuzzGridSlots, "more voxels than the bounded volume holds");
  }

  std::optional<Session> session_;
  const std::string grid_frame_ = "grid";
  Eigen::Isometry3d odom_ = Eigen::Isometry3d::Identity();
  double prev_core_stamp_ = 0.0;
  double latency_ = 0.0;
  bool skip_rigidity_ = false;  // kTolerateKnownLevellingBug
  int exceptions_ = 0;
};

inline int fuzzSweep(const std::uint8_t* data, std::size_t size) {
  Input in(data, size);
  SweepHarness harness(in.take<std::uint8_t>());
  for (int i = 0; i < kMaxSweeps && in.left() > 0; ++i) harness.sweep(in);
  return 0;
}

// ---- fuzz_params -----------------------------------------------------------------------------

/// loadParamsText: an error leaves the parameters as they were; what it accepts is written back
/// by paramText (config/aligner.yaml's writer) to text that reads as the same value.
inline int fuzzParams(const std::uint8_t* data, std::size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  Params p;
  p.grid.voxel_size = 0.37;  // not a default: a partial read would show
  p.node.grid_frame = "before";
  const Params before = p;
  const std::string err = loadParamsText(text, "fuzz", &p);
  for (const ParamSpec& s : paramTable()) {
    if (!err.empty()) {
      require(paramText(p, s) == paramText(before, s), "a refused file changed a parameter");
      continue;
    }
    Params q;
    const std::string t = paramText(p, s);
    require(setParamText(&q, s.name, t).empty(), "a value read does not read back from its text");
    require(paramText(q, s) == t, "a value read reads back different from its text");
  }
  if (err.empty()) (void)validate(p);  // every range checked without a crash
  return 0;
}

// ---- fuzz_map --------------------------------------------------------------------------------

/// decodeMap: a refused file leaves the grid and the info as they were; an accepted one is a
/// grid within the bounded volume that encodes and decodes to itself, and that a tracker can
/// resume on.
inline int fuzzMap(const std::uint8_t* data, std::size_t size) {
  if (size == 0) return 0;
  std::vector<std::uint8_t> bytes(data + 1, data + size);
  if ((data[0] & 1) != 0 && bytes.size() >= 8) {
    const std::uint32_t crc = crc32(bytes.data(), bytes.size() - 4);
    std::memcpy(bytes.data() + bytes.size() - 4, &crc, 4);  // little-endian, as the format
  }
  const GridParams gp = fuzzGridParams();
  VoxelGrid grid(gp);
  grid.insert(syntheticScene(7, 0.0f, 0.0f, 0.0f), Eigen::Isometry3d::Identity());
  MapInfo info;
  info.frame_id = "unchanged";
  const std::vector<VoxelGrid::StoredVoxel> before = grid.storedVoxels();
  const MapStatus st = decodeMap(bytes.data(), bytes.size(), gp, &grid, &info);
  auto same = [](const std::vector<VoxelGrid::StoredVoxel>& a,
                 const std::vector<VoxelGrid::StoredVoxel>& b) {
    if (a.size() != b.size()) return false;
    for (std::size_t i = 0; i < a.size(); ++i) {
      if (a[i].key != b[i].key || std::memcmp(&a[i].count, &b[i].count, sizeof(float)) != 0 ||
          std::memcmp(a[i].mean.data(), b[i].mean.data(), 3 * sizeof(float)) != 0 ||
          std::memcmp(a[i].cov, b[i].cov, sizeof(a[i].cov)) != 0)
        return false;
    }
    return true;
  };
  if (!st.ok) {
    require(!st.message.empty(), "a refused map gives no reason");
    require(info.frame_id == "unchanged", "a refused map changed the info");
    require(same(grid.storedVoxels(), before), "a refused map changed the grid");
    return 0;
  }
  require(grid.numVoxels() <= kFuzzGridSlots, "a loaded map holds more voxels than the volume");
  std::vector<std::uint8_t> again;
  require(encodeMap(grid, info, &again).ok, "a loaded map does not encode");
  VoxelGrid grid2(gp);
  MapInfo info2;
  require(decodeMap(again.data(), again.size(), gp, &grid2, &info2).ok,
          "a loaded map, encoded again, does not decode");
  require(same(grid2.storedVoxels(), grid.storedVoxels()), "a map does not round-trip");
  // Resumed on: one sweep from the saved pose.
  Params p;
  p.grid = gp;
  Tracker tracker(p.grid, p.aligner, p.tracker);
  const Eigen::Isometry3d pose = info.has_pose && info.grid_from_sensor.matrix().allFinite()
                                     ? info.grid_from_sensor
                                     : Eigen::Isometry3d::Identity();
  tracker.resume(std::move(grid), pose);
  const SweepResult r =
      tracker.process(syntheticScene(7, 0.5f, 0.0f, 0.0f), 1.0, Eigen::Vector3d::UnitZ());
  if (r.status != SweepResult::Status::kSkipped) {
    requireRigid(r.grid_from_cloud, "a pose on a loaded map is not a finite rigid transform");
  }
  return 0;
}

}  // namespace fuzz
}  // namespace ll3d_aligner
