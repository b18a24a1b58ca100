// The simulator: deterministic per seed, and its points lie on the scene's surfaces at the true
// poses (a self-check of the raycaster and of the trajectory).
#include <gtest/gtest.h>

#include <random>

#include "ll3d_aligner/sim/drive.hpp"

using namespace ll3d_aligner;

TEST(Sim, IndexedRaycastEqualsBruteForce) {
  sim::DriveParams p;
  p.sweeps = 5;
  sim::Drive d = sim::makeDrive(p);
  sim::Scene brute = d.scene;
  // Rebuilding an index with no cells covering would fall back; emulate brute force with a huge
  // cell: every primitive in one cell.
  brute.buildIndex(1e5);
  std::mt19937 rng(1);
  std::normal_distribution<double> n(0.0, 1.0);
  for (int k = 0; k < 20000; ++k) {
    const Eigen::Vector3d o = d.world_from_sensor[k % 5].translation();
    Eigen::Vector3d dir(n(rng), n(rng), 0.3 * n(rng) - 0.1);
    dir.normalize();
    const double a = d.scene.raycast(o, dir, 100.0), b = brute.raycast(o, dir, 100.0);
    ASSERT_NEAR(a, b, 1e-9) << k;
  }
}

TEST(Sim, DeterministicForASeed) {
  sim::DriveParams p;
  p.sweeps = 3;
  const sim::Drive a = sim::makeDrive(p), b = sim::makeDrive(p);
  ASSERT_EQ(a.world_from_sensor.size(), 3u);
  for (int k = 0; k < 3; ++k) {
    EXPECT_EQ(a.world_from_sensor[k].matrix(), b.world_from_sensor[k].matrix());
    EXPECT_EQ(a.reported[k].matrix(), b.reported[k].matrix());
  }
  const auto sa = sim::simulateSweep(a.scene, a.world_from_sensor[2], p.lidar, 7);
  const auto sb = sim::simulateSweep(b.scene, b.world_from_sensor[2], p.lidar, 7);
  ASSERT_EQ(sa.size(), sb.size());
  for (std::size_t i = 0; i < sa.size(); ++i) ASSERT_EQ(sa[i].xyz, sb[i].xyz);
  p.seed = 2;
  const sim::Drive c = sim::makeDrive(p);
  EXPECT_NE(c.scene.boxes().size() + 1000 * c.scene.cylinders().size(),
            a.scene.boxes().size() + 1000 * a.scene.cylinders().size());
}

TEST(Sim, PointsLieOnSurfacesAtTheTruePoses) {
  sim::DriveParams p;
  p.sweeps = 300;
  p.lidar.range_noise = 0.0;
  const sim::Drive d = sim::makeDrive(p);
  EXPECT_NEAR(d.length, 299.0, 1e-9);
  for (int k : {0, 120, 299}) {  // on the hill, on the open stretch, after the turns
    const auto sweep = sim::simulateSweep(d.scene, d.world_from_sensor[k], p.lidar, 3);
    EXPECT_GT(sweep.size(), 60000u) << k;
    double worst = 0.0;
    for (std::size_t i = 0; i < sweep.size(); i += 13) {
      const Eigen::Vector3d w = d.world_from_sensor[k] * sweep[i].xyz.cast<double>();
      worst = std::max(worst, d.scene.distanceToSurface(w));
    }
    EXPECT_LT(worst, 2e-3) << "sweep " << k;
    // The sensor rides 1.8 m above the road along the road normal.
    const Eigen::Vector3d o = d.world_from_sensor[k].translation();
    EXPECT_NEAR(o.z() - d.scene.groundHeight(o.x(), o.y()), 1.8, 0.02);
  }
  // Pitch and roll follow the road: the hill tilts the sensor by several degrees.
  double max_tilt = 0.0;
  for (const auto& T : d.world_from_sensor)
    max_tilt = std::max(max_tilt, std::acos(T.linear()(2, 2)));
  EXPECT_GT(max_tilt * 180.0 / M_PI, 3.0);
  EXPECT_LT(max_tilt * 180.0 / M_PI, 8.0);
}
