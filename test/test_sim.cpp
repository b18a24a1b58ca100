// The simulator: deterministic per seed, and its points lie on the scene's surfaces at the true
// poses (a self-check of the raycaster and of the trajectory).
#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <array>
#include <cmath>
#include <map>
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

namespace {

// FNV-1a over raw bytes: a fingerprint of what the simulator produced.
struct Fnv {
  std::uint64_t h = 1469598103934665603ull;
  void add(const void* data, std::size_t n) {
    const auto* b = static_cast<const unsigned char*>(data);
    for (std::size_t i = 0; i < n; ++i) h = (h ^ b[i]) * 1099511628211ull;
  }
  void add(const Eigen::Isometry3d& T) { add(T.matrix().data(), sizeof(double) * 16); }
};

}  // namespace

// The default drive (no effect of issue 7 switched on) is the drive of sessions 1-3, to the byte:
// the trajectory, the INS-like reference and three sweeps (the hill, the open stretch, the end).
// The fingerprints were taken from the simulator before the realistic effects were added.
TEST(Sim, DefaultDriveIsByteIdentical) {
  sim::DriveParams p;
  const sim::Drive d = sim::makeDrive(p);
  ASSERT_EQ(d.world_from_sensor.size(), 300u);
  Fnv traj;
  for (std::size_t k = 0; k < d.stamps.size(); ++k) {
    traj.add(&d.stamps[k], sizeof(double));
    traj.add(d.world_from_sensor[k]);
    traj.add(d.reported[k]);
  }
  EXPECT_EQ(traj.h, 156549029607243494ull) << "trajectory fingerprint";
  const std::uint64_t expected[3] = {5903881952177864729ull, 15152675701343585355ull,
                                     15832103188414887111ull};
  const int sweeps[3] = {0, 137, 299};
  for (int j = 0; j < 3; ++j) {
    const int k = sweeps[j];
    const auto sweep = sim::simulateSweep(d.scene, d.world_from_sensor[k], p.lidar,
                                          p.seed * 100003u + static_cast<std::uint32_t>(k));
    Fnv f;
    for (const sim::SimPoint& s : sweep) {
      f.add(s.xyz.data(), sizeof(float) * 3);
      f.add(&s.intensity, sizeof(float));
      f.add(&s.ring, sizeof(std::uint16_t));
      f.add(&s.time, sizeof(float));
    }
    EXPECT_EQ(f.h, expected[j]) << "sweep " << k << " fingerprint (" << sweep.size() << " points)";
  }
}

// ---- the realistic effects (issue 7): each one measured on what the simulator produced ----

namespace {

double planarity(const std::vector<Eigen::Vector3d>& pts) {  // λ0 / λ1 of the covariance
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& p : pts) mean += p;
  mean /= static_cast<double>(pts.size());
  Eigen::Matrix3d C = Eigen::Matrix3d::Zero();
  for (const auto& p : pts) C += (p - mean) * (p - mean).transpose();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(C);
  return es.eigenvalues()(0) / std::max(1e-12, es.eigenvalues()(1));
}

// Median planarity of the 0.5 m voxels holding >= 10 points of `label` (world frame).
double medianPlanarity(const sim::Drive& d, int k, const std::vector<sim::SimPoint>& sweep,
                       sim::Label label, std::size_t* voxels) {
  std::map<std::array<long, 3>, std::vector<Eigen::Vector3d>> cells;
  for (const sim::SimPoint& s : sweep) {
    if (s.label != label) continue;
    const Eigen::Vector3d w = d.world_from_sensor[k] * s.xyz.cast<double>();
    cells[{std::lround(std::floor(w.x() / 0.5)), std::lround(std::floor(w.y() / 0.5)),
           std::lround(std::floor(w.z() / 0.5))}]
        .push_back(w);
  }
  std::vector<double> r;
  for (const auto& c : cells)
    if (c.second.size() >= 10) r.push_back(planarity(c.second));
  *voxels = r.size();
  if (r.empty()) return 0.0;
  std::nth_element(r.begin(), r.begin() + r.size() / 2, r.end());
  return r[r.size() / 2];
}

std::array<std::size_t, 4> labelCounts(const std::vector<sim::SimPoint>& sweep) {
  std::array<std::size_t, 4> c{0, 0, 0, 0};
  for (const sim::SimPoint& s : sweep) ++c[static_cast<std::size_t>(s.label)];
  return c;
}

sim::DriveParams named(const std::string& name) {
  sim::DriveParams p;
  EXPECT_TRUE(sim::namedDrive(name, &p)) << name;
  return p;
}

}  // namespace

TEST(Sim, NamedDrivesAreDeterministic) {
  for (const std::string& name : sim::driveNames()) {
    sim::DriveParams p = named(name);
    p.lidar.azimuth_step_deg = 1.0;  // a sparse sensor: this is about the drive, not the rays
    const sim::Drive a = sim::makeDrive(p), b = sim::makeDrive(p);
    ASSERT_EQ(a.stamps.size(), static_cast<std::size_t>(p.sweeps)) << name;
    EXPECT_EQ(a.published, b.published) << name;
    const int k = p.sweeps / 2;
    EXPECT_EQ(a.world_from_sensor[k].matrix(), b.world_from_sensor[k].matrix()) << name;
    EXPECT_EQ(a.reported[k].matrix(), b.reported[k].matrix()) << name;
    const auto sa = sim::simulateDriveSweep(a, k), sb = sim::simulateDriveSweep(b, k);
    ASSERT_EQ(sa.size(), sb.size()) << name;
    ASSERT_GT(sa.size(), 3000u) << name;
    for (std::size_t i = 0; i < sa.size(); ++i) {
      ASSERT_EQ(sa[i].xyz, sb[i].xyz) << name << " point " << i;
      ASSERT_EQ(sa[i].label, sb[i].label) << name << " point " << i;
    }
  }
  sim::DriveParams p;
  EXPECT_FALSE(sim::namedDrive("no-such-drive", &p));
}

TEST(Sim, MoversMoveBySpeedTimesTheInterval) {
  const sim::DriveParams p = named("traffic");
  const sim::Drive d = sim::makeDrive(p);
  // The truck the ego vehicle follows (mover 0) during its window: the returns labelled mover
  // within ±1.5 m of the road's centreline 8-35 m ahead are its back, which moves between two
  // sweeps as the truck does.
  const int k = 100;
  std::vector<sim::Box> b0, b1;
  d.moversAt(d.stamps[k], &b0);
  d.moversAt(d.stamps[k + 1], &b1);
  std::vector<double> along[2];
  for (int j = 0; j < 2; ++j) {
    const auto sweep = sim::simulateDriveSweep(d, k + j);
    const Eigen::Isometry3d& T = d.world_from_sensor[k + j];
    for (const sim::SimPoint& s : sweep) {
      if (s.label != sim::Label::kMover) continue;
      const Eigen::Vector3d q = s.xyz.cast<double>();
      if (q.x() < 8.0 || q.x() > 35.0 || std::abs(q.y()) > 1.5) continue;
      along[j].push_back((T * q).x());  // the first street runs along world x
    }
  }
  ASSERT_GT(along[0].size(), 200u);
  ASSERT_GT(along[1].size(), 200u);
  auto mean = [](const std::vector<double>& v) {
    double s = 0.0;
    for (double x : v) s += x;
    return s / static_cast<double>(v.size());
  };
  // The truck is the box nearest ahead in the lane; its own displacement from the model.
  double expected = -1.0;
  for (std::size_t i = 0; i < b0.size(); ++i) {
    const Eigen::Vector3d rel = d.world_from_sensor[k].inverse() * b0[i].centre;
    if (rel.x() > 8.0 && rel.x() < 45.0 && std::abs(rel.y()) < 1.0)
      expected = (b1[i].centre - b0[i].centre).norm();
  }
  ASSERT_GT(expected, 0.0) << "no vehicle ahead at sweep " << k;
  EXPECT_GT(expected, 0.5);  // it drives (10 m/s ± the gap's change)
  EXPECT_NEAR(mean(along[1]) - mean(along[0]), expected, 0.03);
  // Oncoming traffic drives at 5-15 m/s against the route: every mover's displacement over one
  // interval is its speed x 0.1 s.
  std::vector<sim::Box> a0, a1;
  d.moversAt(1010.0, &a0);
  d.moversAt(1010.1, &a1);
  ASSERT_EQ(a0.size(), a1.size());
  int vehicles = 0, pedestrians = 0;
  for (std::size_t i = 0; i < a0.size(); ++i) {
    // (On a straight: in a turn a mover off the centreline runs on another radius.)
    if (std::abs(a1[i].yaw - a0[i].yaw) > 1e-9) continue;
    const double v = (a1[i].centre - a0[i].centre).head<2>().norm() / 0.1;
    if (a0[i].half_size.x() < 0.5) {
      EXPECT_NEAR(v, 1.4, 0.01);
      ++pedestrians;
    } else {
      EXPECT_GT(v, 4.9);
      EXPECT_LT(v, 17.0);  // (a lead vehicle: the ego's 10 m/s ± the gap's change)
      ++vehicles;
    }
  }
  EXPECT_GT(vehicles, 3);
  EXPECT_GT(pedestrians, 0);
}

TEST(Sim, VegetationReturnsAreScatterNotPlanes) {
  const sim::DriveParams p = named("vegetation");
  const sim::Drive d = sim::makeDrive(p);
  double veg_fraction_min = 1.0, veg_fraction_max = 0.0;
  for (int k : {20, 80, 130}) {  // the town streets
    const auto sweep = sim::simulateDriveSweep(d, k);
    const auto c = labelCounts(sweep);
    const double f = static_cast<double>(c[3]) / static_cast<double>(sweep.size());
    veg_fraction_min = std::min(veg_fraction_min, f);
    veg_fraction_max = std::max(veg_fraction_max, f);
    if (k == 20) {
      std::size_t nv = 0, ns = 0;
      const double veg = medianPlanarity(d, k, sweep, sim::Label::kVegetation, &nv);
      const double facades = medianPlanarity(d, k, sweep, sim::Label::kStatic, &ns);
      EXPECT_GT(nv, 30u);
      EXPECT_GT(ns, 30u);
      EXPECT_GT(veg, 0.15) << "vegetation voxels are not planar";
      EXPECT_LT(facades, 0.02) << "facades, cars and poles are";
    }
  }
  // High vegetation: 10-25 % of a sweep's returns in the town.
  EXPECT_GT(veg_fraction_min, 0.10);
  EXPECT_LT(veg_fraction_max, 0.25);
  // A crown alone: some rays pass through it, the others return from a depth spread along the ray
  // (exponential, mean 0.35 m) behind where the crown begins.
  sim::Scene crown;
  crown.removeGround();
  crown.addVegetation({{10.0, 0.0, 0.0}, {2.0, 2.0, 1.6}, 0.0, true, 0.35, 0.3});
  int passed = 0;
  std::vector<double> depth;
  for (std::uint64_t key = 0; key < 4000; ++key) {
    sim::Label l;
    const double t =
        crown.raycast(Eigen::Vector3d::Zero(), Eigen::Vector3d::UnitX(), 50.0, key, nullptr, &l);
    if (t < 0.0) {
      ++passed;
      continue;
    }
    EXPECT_EQ(l, sim::Label::kVegetation);
    depth.push_back(t - 8.0);
  }
  EXPECT_NEAR(passed / 4000.0, 0.3, 0.03);
  double mean_depth = 0.0;
  for (double x : depth) mean_depth += x / static_cast<double>(depth.size());
  EXPECT_NEAR(mean_depth, 0.35, 0.03);
}

TEST(Sim, BeamErrorsAreWithinTheirSigmaAndReportedAlongTheNominalRays) {
  const std::vector<sim::BeamError> e = sim::drawBeamErrors(64, 1);
  ASSERT_EQ(e.size(), 64u);
  auto rms = [&](auto get) {
    double s = 0.0;
    for (const auto& x : e) s += get(x) * get(x);
    return std::sqrt(s / static_cast<double>(e.size()));
  };
  // σ 0.08°, 0.1°, 2 cm, 0.1 %: the RMS of 64 draws within ±35 %.
  EXPECT_NEAR(rms([](const sim::BeamError& x) { return x.elevation_deg; }), 0.08, 0.028);
  EXPECT_NEAR(rms([](const sim::BeamError& x) { return x.azimuth_deg; }), 0.1, 0.035);
  EXPECT_NEAR(rms([](const sim::BeamError& x) { return x.range_bias; }), 0.02, 0.007);
  EXPECT_NEAR(rms([](const sim::BeamError& x) { return x.range_scale; }), 0.001, 0.00035);
  // Flat ground 1.8 m below a level sensor: each return lies along its ring's nominal direction,
  // at the range the true (offset) ray travels, scaled and biased.
  sim::Scene flat;
  flat.setFlatGround(-1.8);
  sim::LidarModel m;
  m.range_noise = 0.0;
  m.beam_errors = e;
  const auto sweep = sim::simulateSweep(flat, Eigen::Isometry3d::Identity(), m, 1);
  ASSERT_GT(sweep.size(), 50000u);
  double worst_direction = 0.0, worst_range = 0.0;
  for (const sim::SimPoint& s : sweep) {
    const sim::BeamError& be = e[s.ring];
    const double nominal =
        (m.elevation_min_deg + (m.elevation_max_deg - m.elevation_min_deg) * s.ring / 63.0) * M_PI /
        180.0;
    const Eigen::Vector3d q = s.xyz.cast<double>();
    worst_direction = std::max(worst_direction, std::abs(std::asin(q.z() / q.norm()) - nominal));
    const double true_range = 1.8 / -std::sin(nominal + be.elevation_deg * M_PI / 180.0);
    worst_range = std::max(
        worst_range, std::abs(q.norm() - (true_range * (1.0 + be.range_scale) + be.range_bias)));
  }
  EXPECT_LT(worst_direction, 1e-5);
  EXPECT_LT(worst_range, 2e-4);
}

TEST(Sim, RawSweepPointsLieOnSurfacesAtTheirColumnPoses) {
  sim::DriveParams p = named("raw");
  p.lidar.range_noise = 0.0;
  const sim::Drive d = sim::makeDrive(p);
  const int k = 40;
  const auto raw = sim::simulateDriveSweep(d, k);
  double worst = 0.0, worst_at_stamp = 0.0;
  for (std::size_t i = 0; i < raw.size(); i += 7) {
    const Eigen::Vector3d q = raw[i].xyz.cast<double>();
    worst = std::max(worst, d.scene.distanceToSurface(d.poseAt(k, raw[i].time) * q));
    worst_at_stamp =
        std::max(worst_at_stamp, d.scene.distanceToSurface(d.world_from_sensor[k] * q));
  }
  EXPECT_LT(worst, 3e-3) << "moved by its own column's pose, a point is on its surface";
  EXPECT_GT(worst_at_stamp, 0.3) << "taken at the stamp's pose, the sweep is smeared";
  // The time field is the column's instant, within the spin, increasing.
  EXPECT_EQ(raw.front().time, 0.0f);
  EXPECT_GT(raw.back().time, 0.099f);
  EXPECT_LT(raw.back().time, 0.1f);
  // The column poses are the trajectory: at τ = 0.1 s the next sweep's pose.
  const Eigen::Isometry3d next = d.poseAt(k, 0.1);
  EXPECT_LT((next.translation() - d.world_from_sensor[k + 1].translation()).norm(), 1e-9);
}

TEST(Sim, OpenFieldRollsGentlyAndHasNoWalls) {
  const sim::DriveParams p = named("field");
  const sim::Drive d = sim::makeDrive(p);
  // The field runs from ~189 m to ~339 m along the route (sweeps ~184-334): grades from the truth.
  double max_grade = 0.0, min_grade = 1.0, max_cross = 0.0;
  for (int k = 200; k < 320; ++k) {
    const Eigen::Matrix3d& R = d.world_from_sensor[k].linear();
    const double grade = R(2, 0) / std::hypot(R(0, 0), R(1, 0));
    max_grade = std::max(max_grade, grade);
    min_grade = std::min(min_grade, grade);
    max_cross = std::max(max_cross, std::abs(R(2, 1)));
  }
  EXPECT_GT(max_grade - min_grade, 0.02) << "the ground rolls";
  EXPECT_LT(max_grade - min_grade, 0.12);
  EXPECT_LT(max_cross, 0.1);
  const auto sweep = sim::simulateDriveSweep(d, 260);
  const auto c = labelCounts(sweep);
  EXPECT_LT(static_cast<double>(c[0]) / static_cast<double>(sweep.size()), 0.03)
      << "posts and poles only";
  EXPECT_GT(c[3], 200u) << "tussocks";
  EXPECT_GT(static_cast<double>(c[1]) / static_cast<double>(sweep.size()), 0.9);
}

TEST(Sim, SpeedsStartsDropsAndGaps) {
  {
    const sim::Drive d = sim::makeDrive(named("cold-start-20"));
    EXPECT_NEAR(
        (d.world_from_sensor[1].translation() - d.world_from_sensor[0].translation()).norm(), 2.0,
        0.01);
  }
  {
    const sim::Drive d = sim::makeDrive(named("standstill"));
    EXPECT_NEAR(
        (d.world_from_sensor[1].translation() - d.world_from_sensor[0].translation()).norm(),
        0.5 * 1.5 * 0.01, 1e-3);  // ½at² from rest
    const double late =
        (d.world_from_sensor[200].translation() - d.world_from_sensor[199].translation()).norm();
    EXPECT_NEAR(late, 1.0, 0.01);  // 10 m/s reached after 6.7 s
  }
  {
    const sim::Drive d = sim::makeDrive(named("drops"));
    int published = 0, runs = 0;
    double longest = 0.0, shortest_gap = 1e9;
    double last = d.stamps[0];
    for (std::size_t k = 0; k < d.stamps.size(); ++k) {
      if (!d.published[k]) continue;
      ++published;
      const double gap = d.stamps[k] - last;
      if (gap > 0.25) {
        ++runs;
        longest = std::max(longest, gap);
        shortest_gap = std::min(shortest_gap, gap);
      }
      last = d.stamps[k];
    }
    EXPECT_TRUE(d.published[0]);
    EXPECT_LT(published, 150);  // every second sweep, and the gaps
    EXPECT_GT(published, 110);
    EXPECT_GE(runs, 2);
    EXPECT_LE(longest, 1.25);  // a gap of <= 1 s between two published sweeps of a 0.2 s grid
  }
  {
    const sim::Drive d = sim::makeDrive(named("gnss"));
    double pos2 = 0.0, att2 = 0.0;
    for (std::size_t k = 0; k < d.stamps.size(); ++k) {
      pos2 += (d.reported[k].translation() - d.world_from_sensor[k].translation()).squaredNorm();
      const Eigen::Vector3d up = d.reported[k].linear().row(2);
      const Eigen::Vector3d up_true = d.world_from_sensor[k].linear().row(2);
      att2 += std::pow(std::acos(std::min(1.0, up.dot(up_true))), 2);
    }
    const double n = static_cast<double>(d.stamps.size());
    const double pos_sigma = std::sqrt(pos2 / (3.0 * n));
    EXPECT_GT(pos_sigma, 0.2);  // σ 0.5 m per axis, τ 2 s: ~15 independent values in 30 s
    EXPECT_LT(pos_sigma, 0.9);
    // Tilt error: two axes of σ 0.05° (a Rayleigh RMS of 0.071°).
    EXPECT_NEAR(std::sqrt(att2 / n) * 180.0 / M_PI, 0.0707, 0.015);
  }
}

TEST(Sim, HardDriveHasEveryKindOfReturn) {
  const sim::Drive d = sim::makeDrive(named("hard"));
  EXPECT_EQ(d.stamps.size(), 400u);
  const auto sweep = sim::simulateDriveSweep(d, 90);
  const auto c = labelCounts(sweep);
  for (int l = 0; l < 4; ++l) EXPECT_GT(c[static_cast<std::size_t>(l)], 500u) << "label " << l;
}
