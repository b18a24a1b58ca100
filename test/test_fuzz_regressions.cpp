// The fuzz targets' entry functions (fuzz/fuzz_targets.hpp) over every input kept in git: the
// seed corpus (fuzz/corpus/<target>/) and each crash reproducer the fuzzer found
// (fuzz/regressions/<target>/). Built with GCC in the normal build (and under ASan + UBSan in the
// LL3D_SANITIZE build), so a fixed crash stays fixed without clang. A crash aborts this test.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <string>
#include <vector>

#include "../fuzz/fuzz_targets.hpp"

namespace fs = std::filesystem;

namespace {

const fs::path kFuzzDir = fs::path(__FILE__).parent_path().parent_path() / "fuzz";

std::vector<fs::path> inputs(const std::string& sub, const std::string& target) {
  std::vector<fs::path> out;
  const fs::path dir = kFuzzDir / sub / target;
  if (!fs::is_directory(dir)) return out;
  for (const fs::directory_entry& e : fs::directory_iterator(dir)) {
    if (e.is_regular_file() && e.path().filename().string()[0] != '.') out.push_back(e.path());
  }
  std::sort(out.begin(), out.end());
  return out;
}

std::vector<std::uint8_t> readFile(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return std::vector<std::uint8_t>(std::istreambuf_iterator<char>(f),
                                   std::istreambuf_iterator<char>());
}

// Runs `entry` over every file of the corpus and of the regressions of `target`; returns the count.
std::size_t runAll(const std::string& target, int (*entry)(const std::uint8_t*, std::size_t)) {
  std::size_t n = 0;
  for (const char* sub : {"corpus", "regressions"}) {
    for (const fs::path& p : inputs(sub, target)) {
      // Printed before running: a crash aborts the test, and the last line names its input.
      std::fprintf(stderr, "[fuzz input] %s\n", p.c_str());
      std::fflush(stderr);
      const std::vector<std::uint8_t> bytes = readFile(p);
      EXPECT_EQ(entry(bytes.data(), bytes.size()), 0) << p;
      ++n;
    }
  }
  return n;
}

}  // namespace

TEST(FuzzRegressions, Conversions) {
  ASSERT_FALSE(inputs("corpus", "fuzz_conversions").empty()) << kFuzzDir;
  EXPECT_GT(runAll("fuzz_conversions", ll3d_aligner::fuzz::fuzzConversions), 0u);
}

TEST(FuzzRegressions, Sweep) {
  ASSERT_FALSE(inputs("corpus", "fuzz_sweep").empty()) << kFuzzDir;
  EXPECT_GT(runAll("fuzz_sweep", ll3d_aligner::fuzz::fuzzSweep), 0u);
}

TEST(FuzzRegressions, Params) {
  ASSERT_FALSE(inputs("corpus", "fuzz_params").empty()) << kFuzzDir;
  EXPECT_GT(runAll("fuzz_params", ll3d_aligner::fuzz::fuzzParams), 0u);
}

TEST(FuzzRegressions, Map) {
  ASSERT_FALSE(inputs("corpus", "fuzz_map").empty()) << kFuzzDir;
  EXPECT_GT(runAll("fuzz_map", ll3d_aligner::fuzz::fuzzMap), 0u);
}

TEST(FuzzRegressions, EmptyAndTinyInputs) {
  // Every input is valid in the encoding, down to no byte at all.
  const std::uint8_t bytes[16] = {};
  for (std::size_t n = 0; n <= sizeof(bytes); ++n) {
    EXPECT_EQ(ll3d_aligner::fuzz::fuzzConversions(bytes, n), 0);
    EXPECT_EQ(ll3d_aligner::fuzz::fuzzSweep(bytes, n), 0);
    EXPECT_EQ(ll3d_aligner::fuzz::fuzzParams(bytes, n), 0);
    EXPECT_EQ(ll3d_aligner::fuzz::fuzzMap(bytes, n), 0);
  }
}

TEST(FuzzRegressions, QuaternionsOfAnyScaleGiveTheSameRotation) {
  // fuzz_sweep found a quaternion with components ~1e-158 (its squared norm underflows) coming
  // out of toEigen as a sheared matrix (det 0.99999991); huge ones came out as the identity.
  const Eigen::Quaterniond unit = Eigen::Quaterniond(0.3, -0.5, 0.2, 0.7).normalized();
  const Eigen::Matrix3d R = unit.toRotationMatrix();
  for (const double scale : {1.0, 1e-158, 1e-200, 1e-310, 1e200, 1e300}) {
    geometry_msgs::Transform t;
    t.rotation.w = unit.w() * scale;
    t.rotation.x = unit.x() * scale;
    t.rotation.y = unit.y() * scale;
    t.rotation.z = unit.z() * scale;
    geometry_msgs::Pose p;
    p.orientation = t.rotation;
    for (const Eigen::Isometry3d& T : {ll3d_aligner::toEigen(t), ll3d_aligner::toEigen(p)}) {
      EXPECT_LT((T.linear() - R).cwiseAbs().maxCoeff(), 1e-12) << "scale " << scale;
      EXPECT_LT((T.linear() * T.linear().transpose() - Eigen::Matrix3d::Identity()).norm(), 1e-12)
          << "scale " << scale;
    }
  }
  geometry_msgs::Transform zero;  // all zero: the identity, as before
  EXPECT_TRUE(ll3d_aligner::toEigen(zero).linear().isIdentity());
  zero.rotation.x = std::numeric_limits<double>::quiet_NaN();  // non-finite stays non-finite
  EXPECT_FALSE(ll3d_aligner::toEigen(zero).matrix().allFinite());
}

// Found by fuzz_map (fuzz/regressions/fuzz_map/pose_not_orthonormal_to_1e-9): decodeMap accepts
// a stored rotation within 1e-6 of orthonormal, and a tracker resumed at it published poses 2.6e-9
// off a rotation. The decoded pose is now the nearest rotation; an orthonormal one is kept bit
// for bit. Fixed in src/core/map_io.cpp.
TEST(FuzzRegressions, DecodedMapPoseIsARotation) {
  using namespace ll3d_aligner;
  VoxelGrid grid(fuzz::fuzzGridParams());
  grid.insert(fuzz::syntheticScene(7, 0.0f, 0.0f, 0.0f), Eigen::Isometry3d::Identity());
  for (const double eps : {0.0, 3e-8, 4e-7}) {
    MapInfo info;
    info.frame_id = "grid";
    info.has_pose = true;
    info.grid_from_sensor.linear() =
        Eigen::AngleAxisd(0.3, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
    info.grid_from_sensor.linear()(0, 1) += eps;  // off a rotation by ~eps
    info.grid_from_sensor.translation() << 0.3, -1.0, 2.0;
    std::vector<std::uint8_t> bytes;
    ASSERT_TRUE(encodeMap(grid, info, &bytes).ok);
    VoxelGrid loaded(fuzz::fuzzGridParams());
    MapInfo out;
    ASSERT_TRUE(decodeMap(bytes.data(), bytes.size(), fuzz::fuzzGridParams(), &loaded, &out).ok)
        << "eps " << eps;
    const Eigen::Matrix3d R = out.grid_from_sensor.linear();
    EXPECT_LT((R * R.transpose() - Eigen::Matrix3d::Identity()).norm(), 1e-14) << "eps " << eps;
    EXPECT_LT((R - info.grid_from_sensor.linear()).norm(), 2.0 * eps + 1e-15) << "eps " << eps;
    if (eps == 0.0) {
      EXPECT_EQ(R, info.grid_from_sensor.linear());
    }
  }
}

// Found by fuzz_sweep (fuzz/regressions/fuzz_sweep/levelling_antiparallel_gravity): for gravity
// within ~1e-5 rad of straight down, levellingRotation (Eigen's FromTwoVectors) was up to 1e-4 off
// a rotation, and the first sweep's pose and the map built under it were sheared. Fixed in
// src/core/closed_form.cpp.
TEST(FuzzRegressions, LevellingRotationIsARotationForGravityNearlyDown) {
  for (const double tilt : {0.0, 1e-9, 1e-7, 3.7e-6, 1e-5, 1e-3, 0.5, 3.0}) {
    const Eigen::Vector3d up(tilt, 0.004 * tilt, -1.0);
    const Eigen::Matrix3d R = ll3d_aligner::levellingRotation(up).toRotationMatrix();
    EXPECT_LT((R * R.transpose() - Eigen::Matrix3d::Identity()).norm(), 1e-12) << "tilt " << tilt;
    // Levelled to 1e-6 rad (Eigen's exactly-antiparallel branch is off by the tilt itself).
    EXPECT_LT((R * up.normalized() - Eigen::Vector3d::UnitZ()).norm(), 1e-6) << "tilt " << tilt;
  }
}
