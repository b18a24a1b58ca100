// Deskewing raw sweeps: the motion law (the same as MotionModel::predict), exact values on
// hand-made points, the time bins' error bound, non-finite input, and a raw simulated sweep
// deskewed onto the scene's surfaces. Also per-point times from the azimuth.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include "ll3d_aligner/core/closed_form.hpp"
#include "ll3d_aligner/core/deskew.hpp"
#include "ll3d_aligner/core/motion_model.hpp"
#include "ll3d_aligner/core/tracker.hpp"
#include "ll3d_aligner/sim/drive.hpp"

using namespace ll3d_aligner;

namespace {

Vector6d twistOf(double wx, double wy, double wz, double vx, double vy, double vz) {
  Vector6d t;
  t << wx, wy, wz, vx, vy, vz;
  return t;
}

DeskewOptions exactOptions() {
  DeskewOptions o;
  o.time_quantum = 0.0;
  return o;
}

// The exact deskewed position, in double.
Eigen::Vector3d exactMove(const Vector6d& twist, double tau, const Eigen::Vector3f& p) {
  return constantTwistMotion(twist, tau) * p.cast<double>();
}

// The twist whose constant-twist motion takes the sensor from its pose at τ = 0 to its pose at
// τ = dt (both from the drive's truth): T(dt) = P(0)⁻¹ P(dt).
Vector6d twistBetween(const Eigen::Isometry3d& p0, const Eigen::Isometry3d& p1, double dt) {
  const Eigen::Isometry3d delta = p0.inverse() * p1;
  const Eigen::Vector3d w = logSO3(delta.linear()) / dt;
  const Eigen::Vector3d v = expSO3(-0.5 * dt * w) * delta.translation() / dt;
  Vector6d t;
  t << w, v;
  return t;
}

}  // namespace

TEST(Deskew, MotionLawIsMotionModelPredict) {
  // The pose MotionModel::predict reaches after dt from the identity is T(dt).
  for (const Vector6d& twist :
       {twistOf(0.0, 0.0, 0.4, 10.0, 0.0, 0.0), twistOf(0.1, -0.2, 0.7, 8.0, -1.0, 0.3),
        twistOf(0.0, 0.0, 0.0, 3.0, 2.0, 1.0)}) {
    for (double dt : {0.01, 0.05, 0.1}) {
      MotionModel m;
      m.reset(Eigen::Isometry3d::Identity(), Matrix6d::Identity(), twist, Matrix6d::Identity());
      m.predict(dt, ProcessNoise());
      const Eigen::Isometry3d T = constantTwistMotion(twist, dt);
      EXPECT_TRUE(m.pose().linear().isApprox(T.linear(), 1e-12)) << dt;
      EXPECT_LT((m.pose().translation() - T.translation()).norm(), 1e-12) << dt;
    }
  }
  // Negative times run the motion backwards: T(−τ) = T(τ)⁻¹.
  const Vector6d twist = twistOf(0.1, -0.2, 0.7, 8.0, -1.0, 0.3);
  const Eigen::Isometry3d fwd = constantTwistMotion(twist, 0.07);
  const Eigen::Isometry3d back = constantTwistMotion(twist, -0.07);
  EXPECT_TRUE((fwd * back).isApprox(Eigen::Isometry3d::Identity(), 1e-12));
}

TEST(Deskew, ZeroTwistIsTheIdentity) {
  PointVector pts = {{1.0f, 2.0f, 3.0f}, {-40.0f, 0.5f, -1.25f}, {0.0f, 0.0f, 0.0f}};
  const PointVector in = pts;
  const std::vector<float> times = {-0.05f, 0.0f, 0.1f};
  for (const DeskewOptions& o : {DeskewOptions(), exactOptions()}) {
    pts = in;
    DeskewStats st;
    ASSERT_TRUE(deskew(&pts, times, Vector6d::Zero(), o, &st));
    for (std::size_t i = 0; i < pts.size(); ++i) EXPECT_EQ(pts[i], in[i]) << i;
    EXPECT_EQ(st.moved, 3u);
    EXPECT_EQ(st.error_bound, 0.0);
  }
}

TEST(Deskew, PureRotation) {
  // 1 rad/s about z: a point seen at τ along +x lies, at the reference instant, rotated by τ.
  const Vector6d twist = twistOf(0.0, 0.0, 1.0, 0.0, 0.0, 0.0);
  PointVector pts = {{10.0f, 0.0f, 0.0f}, {10.0f, 0.0f, 2.0f}, {0.0f, 5.0f, -1.0f}};
  const std::vector<float> times = {0.05f, -0.03f, 0.1f};
  const PointVector in = pts;
  ASSERT_TRUE(deskew(&pts, times, twist, exactOptions()));
  for (std::size_t i = 0; i < pts.size(); ++i) {
    const double a = times[i];
    const Eigen::Vector3d p = in[i].cast<double>();
    const Eigen::Vector3d expected(std::cos(a) * p.x() - std::sin(a) * p.y(),
                                   std::sin(a) * p.x() + std::cos(a) * p.y(), p.z());
    EXPECT_LT((pts[i].cast<double>() - expected).norm(), 1e-5) << i;
  }
}

TEST(Deskew, PureTranslation) {
  // 10 m/s along x: a point seen at τ is, at the reference instant, 10·τ further along x.
  const Vector6d twist = twistOf(0.0, 0.0, 0.0, 10.0, -2.0, 0.5);
  PointVector pts = {{5.0f, 1.0f, 0.0f}, {-20.0f, 3.0f, 1.0f}};
  const std::vector<float> times = {0.1f, -0.04f};
  const PointVector in = pts;
  ASSERT_TRUE(deskew(&pts, times, twist, exactOptions()));
  for (std::size_t i = 0; i < pts.size(); ++i) {
    const Eigen::Vector3d expected =
        in[i].cast<double>() + static_cast<double>(times[i]) * Eigen::Vector3d(10.0, -2.0, 0.5);
    EXPECT_LT((pts[i].cast<double>() - expected).norm(), 1e-5) << i;
  }
  // Binned: off by at most |v|·q/2 (no rotation), and that is the bound reported.
  pts = in;
  DeskewStats st;
  DeskewOptions o;
  o.time_quantum = 1e-3;
  std::vector<float> spread = {0.0f, 0.1f};  // two bins' worth of range
  ASSERT_TRUE(deskew(&pts, spread, twist, o, &st));
  const double v = Eigen::Vector3d(10.0, -2.0, 0.5).norm();
  EXPECT_NEAR(st.error_bound, v * 0.5e-3, 1e-12);
  for (std::size_t i = 0; i < pts.size(); ++i) {
    const Eigen::Vector3d expected =
        in[i].cast<double>() + static_cast<double>(spread[i]) * Eigen::Vector3d(10.0, -2.0, 0.5);
    EXPECT_LE((pts[i].cast<double>() - expected).norm(), st.error_bound + 1e-5) << i;
  }
}

TEST(Deskew, BinnedErrorWithinTheDocumentedBound) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  std::uniform_real_distribution<float> ut(-0.02f, 0.1f);
  PointVector pts;
  std::vector<float> times;
  for (int i = 0; i < 20000; ++i) {
    pts.emplace_back(100.0f * u(rng), 100.0f * u(rng), 10.0f * u(rng));
    times.push_back(ut(rng));  // any order
  }
  const PointVector in = pts;
  for (const Vector6d& twist :
       {twistOf(0.05, -0.03, 1.0, 20.0, 0.5, -0.2), twistOf(0.0, 0.0, 0.3, 10.0, 0.0, 0.0)}) {
    for (double q : {5e-5, 1e-3, 5e-3}) {
      pts = in;
      DeskewOptions o;
      o.time_quantum = q;
      DeskewStats st;
      ASSERT_TRUE(deskew(&pts, times, twist, o, &st));
      EXPECT_EQ(st.moved, pts.size());
      EXPECT_DOUBLE_EQ(st.time_quantum, q);
      EXPECT_LE(st.transforms, static_cast<std::size_t>(0.12 / q) + 2);
      // The bound of the header, evaluated by hand.
      double max_range = 0.0;
      for (const auto& p : in) max_range = std::max(max_range, p.cast<double>().norm());
      EXPECT_NEAR(st.max_range, max_range, 1e-4);
      const double wn = twist.head<3>().norm(), vn = twist.tail<3>().norm();
      const double tau_max = 0.1 + q / 2;
      const double bound = q / 2 * (wn * max_range + vn * (1.0 + wn * tau_max / 2));
      EXPECT_NEAR(st.error_bound, bound, 1e-3 * bound);
      double worst = 0.0;
      for (std::size_t i = 0; i < pts.size(); ++i) {
        const double e = (pts[i].cast<double>() - exactMove(twist, times[i], in[i])).norm();
        worst = std::max(worst, e);
      }
      // Float rounding of the transform adds ~1e-7·|p|.
      EXPECT_LE(worst, st.error_bound + 2e-5) << "q " << q;
      // ... and the bound is not vacuous: the worst point comes within a factor 2 of it.
      EXPECT_GT(worst, 0.5 * st.error_bound) << "q " << q;
    }
  }
  // The default quantum: ≈ 3 mm at 1 rad/s, 20 m/s, 100 m (the figure of the header).
  PointVector far = {{100.0f, 0.0f, 0.0f}, {100.0f, 0.0f, 0.0f}};
  DeskewStats st;
  ASSERT_TRUE(
      deskew(&far, {0.0f, 0.1f}, twistOf(0.0, 0.0, 1.0, 20.0, 0.0, 0.0), DeskewOptions(), &st));
  EXPECT_NEAR(st.error_bound, 3.0e-3, 0.05e-3);
}

TEST(Deskew, ExactModeEvaluatesOncePerRunOfEqualTimes) {
  PointVector pts(10, Eigen::Vector3f(1.0f, 2.0f, 3.0f));
  const std::vector<float> times = {0.0f, 0.0f, 0.0f, 0.01f, 0.01f, 0.02f, 0.02f, 0.0f, 0.0f, 0.0f};
  DeskewStats st;
  ASSERT_TRUE(deskew(&pts, times, twistOf(0, 0, 0.5, 10, 0, 0), exactOptions(), &st));
  EXPECT_EQ(st.transforms, 4u);  // runs 0, 0.01, 0.02, 0
  EXPECT_EQ(st.time_quantum, 0.0);
  EXPECT_EQ(st.error_bound, 0.0);
  // All points at one time: exact whatever the quantum.
  PointVector one(5, Eigen::Vector3f(1.0f, 2.0f, 3.0f));
  ASSERT_TRUE(deskew(&one, std::vector<float>(5, 0.03f), twistOf(0, 0, 0.5, 10, 0, 0),
                     DeskewOptions(), &st));
  EXPECT_EQ(st.transforms, 1u);
  EXPECT_EQ(st.error_bound, 0.0);
}

TEST(Deskew, WideTimeRangeWidensTheBins) {
  PointVector pts;
  std::vector<float> times;
  for (int i = 0; i <= 100; ++i) {
    pts.emplace_back(10.0f, 0.0f, 0.0f);
    times.push_back(static_cast<float>(i));  // 100 s: far more than 16 bins of 50 µs
  }
  const PointVector in = pts;
  DeskewOptions o;
  o.max_bins = 16;
  DeskewStats st;
  const Vector6d twist = twistOf(0.0, 0.0, 0.01, 0.1, 0.0, 0.0);
  ASSERT_TRUE(deskew(&pts, times, twist, o, &st));
  EXPECT_NEAR(st.time_quantum, 100.0 / 15.0, 1e-9);
  EXPECT_LE(st.transforms, 16u);
  for (std::size_t i = 0; i < pts.size(); ++i) {
    const double e = (pts[i].cast<double>() - exactMove(twist, times[i], in[i])).norm();
    EXPECT_LE(e, st.error_bound + 1e-5) << i;
  }
}

TEST(Deskew, NonFiniteInput) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  PointVector pts = {{nan, 1.0f, 2.0f},  {1.0f, inf, 2.0f},  {1.0f, 2.0f, 3.0f},
                     {4.0f, 5.0f, 6.0f}, {7.0f, 8.0f, 9.0f}, {-inf, nan, 0.0f}};
  const std::vector<float> times = {0.01f, 0.02f, nan, inf, 0.03f, -inf};
  const PointVector in = pts;
  const Vector6d twist = twistOf(0.1, 0.2, 0.3, 1.0, 2.0, 3.0);
  for (const DeskewOptions& o : {DeskewOptions(), exactOptions()}) {
    pts = in;
    DeskewStats st;
    ASSERT_TRUE(deskew(&pts, times, twist, o, &st));
    // Non-finite points stay non-finite (every coordinate).
    EXPECT_FALSE(pts[0].array().isFinite().any());
    EXPECT_FALSE(pts[1].array().isFinite().any());
    // A non-finite time leaves its point as it was, bit for bit.
    EXPECT_EQ(std::memcmp(pts[2].data(), in[2].data(), sizeof(float) * 3), 0);
    EXPECT_EQ(std::memcmp(pts[3].data(), in[3].data(), sizeof(float) * 3), 0);
    EXPECT_EQ(std::memcmp(pts[5].data(), in[5].data(), sizeof(float) * 3), 0);
    EXPECT_LE((pts[4].cast<double>() - exactMove(twist, 0.03, in[4])).norm(),
              st.error_bound + 1e-5);
    EXPECT_EQ(st.moved, 1u);
    EXPECT_EQ(st.non_finite_points, 2u);
    EXPECT_EQ(st.non_finite_times, 3u);
    EXPECT_FLOAT_EQ(static_cast<float>(st.time_min), 0.01f);
    EXPECT_FLOAT_EQ(static_cast<float>(st.time_max), 0.03f);
    EXPECT_TRUE(std::isfinite(st.error_bound));
  }
  // No finite time at all: nothing moves.
  pts = in;
  DeskewStats st;
  ASSERT_TRUE(deskew(&pts, std::vector<float>(pts.size(), nan), twist, DeskewOptions(), &st));
  EXPECT_EQ(st.moved, 0u);
  EXPECT_EQ(st.non_finite_times, pts.size());
  // Empty input.
  PointVector none;
  EXPECT_TRUE(deskew(&none, {}, twist));
}

TEST(Deskew, RefusesInconsistentArguments) {
  PointVector pts = {{1.0f, 2.0f, 3.0f}};
  const PointVector in = pts;
  const Vector6d twist = twistOf(0, 0, 1, 1, 0, 0);
  EXPECT_FALSE(deskew(&pts, {0.1f, 0.2f}, twist));  // size mismatch
  EXPECT_FALSE(deskew(nullptr, {0.1f}, twist));
  Vector6d bad = twist;
  bad(2) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_FALSE(deskew(&pts, {0.1f}, bad));
  DeskewOptions o;
  o.time_quantum = -1e-3;
  EXPECT_FALSE(deskew(&pts, {0.1f}, twist, o));
  o.time_quantum = std::numeric_limits<double>::infinity();
  EXPECT_FALSE(deskew(&pts, {0.1f}, twist, o));
  o = DeskewOptions();
  o.max_bins = 0;
  EXPECT_FALSE(deskew(&pts, {0.1f}, twist, o));
  EXPECT_EQ(pts[0], in[0]);
}

namespace {

struct SurfaceErrors {
  double max = 0.0, p99 = 0.0, median = 0.0;
};

SurfaceErrors surfaceErrors(const sim::Drive& d, const Eigen::Isometry3d& world_from_cloud,
                            const PointVector& pts) {
  std::vector<double> e;
  for (std::size_t i = 0; i < pts.size(); i += 7) {
    e.push_back(d.scene.distanceToSurface(world_from_cloud * pts[i].cast<double>()));
  }
  std::sort(e.begin(), e.end());
  SurfaceErrors s;
  s.max = e.back();
  s.p99 = e[static_cast<std::size_t>(0.99 * static_cast<double>(e.size() - 1))];
  s.median = e[e.size() / 2];
  return s;
}

}  // namespace

TEST(Deskew, RawSimulatedSweepLandsOnTheSurfaces) {
  sim::DriveParams p;
  ASSERT_TRUE(sim::namedDrive("raw", &p));
  p.sweeps = 200;
  p.lidar.range_noise = 0.0;
  const sim::Drive d = sim::makeDrive(p);
  ASSERT_TRUE(d.motion_distortion);
  const double period = d.lidar.period;
  // On the hill (straight, pitching), and in the first corner (turning at ~0.4 rad/s).
  for (int k : {40, 160}) {
    const std::vector<sim::SimPoint> sweep = sim::simulateDriveSweep(d, k);
    ASSERT_GT(sweep.size(), 60000u);
    PointVector raw;
    std::vector<float> times;
    for (const sim::SimPoint& sp : sweep) {
      raw.push_back(sp.xyz);
      times.push_back(sp.time);
    }
    const Vector6d twist = twistBetween(d.poseAt(k, 0.0), d.poseAt(k, period), period);
    if (k == 160) {
      EXPECT_GT(twist.head<3>().norm(), 0.3);
    }
    // The raw sweep, taken as if measured at the stamp, is far off (up to v·period ≈ 1 m).
    const SurfaceErrors e_raw = surfaceErrors(d, d.world_from_sensor[k], raw);
    EXPECT_GT(e_raw.max, 0.3) << k;
    for (const DeskewOptions& o : {DeskewOptions(), exactOptions()}) {
      // Deskewed to the stamp (τ = 0): onto the surfaces seen from world_from_sensor[k].
      PointVector pts = raw;
      DeskewStats st;
      ASSERT_TRUE(deskew(&pts, times, twist, o, &st));
      EXPECT_EQ(st.moved, pts.size());
      const SurfaceErrors e = surfaceErrors(d, d.world_from_sensor[k], pts);
      EXPECT_LT(e.max, 5e-3) << "sweep " << k << " q " << o.time_quantum;
      EXPECT_LT(e.p99, 2e-3) << "sweep " << k << " q " << o.time_quantum;
      std::printf(
          "sweep %d, q %.0e: raw max %.3f m p99 %.3f m; deskewed max %.2f mm p99 %.2f mm "
          "median %.3f mm (bound %.2f mm)\n",
          k, o.time_quantum, e_raw.max, e_raw.p99, 1e3 * e.max, 1e3 * e.p99, 1e3 * e.median,
          1e3 * st.error_bound);
      // Deskewed to the end of the spin instead (times negative): onto the surfaces seen from
      // the pose at τ = period.
      pts = raw;
      std::vector<float> to_end = times;
      for (float& t : to_end) t -= static_cast<float>(period);
      ASSERT_TRUE(deskew(&pts, to_end, twist, o, &st));
      const SurfaceErrors e_end = surfaceErrors(d, d.poseAt(k, period), pts);
      EXPECT_LT(e_end.max, 5e-3) << "sweep " << k << " to the end";
    }
  }
}

TEST(TimesFromAzimuth, ReproducesTheSimulatorsFiringTimes) {
  sim::DriveParams p;
  ASSERT_TRUE(sim::namedDrive("raw", &p));
  p.sweeps = 50;
  const sim::Drive d = sim::makeDrive(p);
  const std::vector<sim::SimPoint> sweep = sim::simulateDriveSweep(d, 20);
  PointVector pts;
  std::vector<float> truth;
  for (const sim::SimPoint& sp : sweep) {
    pts.push_back(sp.xyz);
    truth.push_back(sp.time);
  }
  ASSERT_EQ(truth.front(), 0.0f);  // the first point is in column 0
  // The simulator spins counter-clockwise: azimuth a·2π/columns fires at period·a/columns.
  std::vector<float> times;
  timesFromAzimuth(pts, d.lidar.period, SpinDirection::kCounterClockwise, &times);
  ASSERT_EQ(times.size(), pts.size());
  double worst = 0.0;
  for (std::size_t i = 0; i < pts.size(); ++i) {
    ASSERT_TRUE(std::isfinite(times[i])) << i;
    ASSERT_GE(times[i], 0.0f);
    ASSERT_LT(times[i], static_cast<float>(d.lidar.period));
    // (The last columns lie just before the first one's azimuth: near the period, not 0.)
    worst = std::max(worst, std::fabs(static_cast<double>(times[i]) - truth[i]));
  }
  EXPECT_LT(worst, 1e-6);
  // The wrong direction gets them wrong (times mirrored about the start).
  timesFromAzimuth(pts, d.lidar.period, SpinDirection::kClockwise, &times);
  double mirrored = 0.0;
  for (std::size_t i = 0; i < pts.size(); ++i)
    mirrored = std::max(mirrored, std::fabs(static_cast<double>(times[i]) - truth[i]));
  EXPECT_GT(mirrored, 0.05);
  // A clockwise sensor: the mirror image of the sweep (y → −y) read clockwise.
  PointVector mirror = pts;
  for (auto& q : mirror) q.y() = -q.y();
  timesFromAzimuth(mirror, d.lidar.period, SpinDirection::kClockwise, &times);
  worst = 0.0;
  for (std::size_t i = 0; i < pts.size(); ++i)
    worst = std::max(worst, std::fabs(static_cast<double>(times[i]) - truth[i]));
  EXPECT_LT(worst, 1e-6);
}

TEST(TimesFromAzimuth, StartsAtTheFirstPointAndSkipsNonFinite) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  // First usable point at azimuth 90°; a NaN point and a point on the axis before it.
  const PointVector pts = {{nan, 0.0f, 0.0f},   {0.0f, 0.0f, 5.0f},  {0.0f, 2.0f, 0.0f},
                           {-3.0f, 0.0f, 1.0f}, {0.0f, -1.0f, 0.0f}, {1.0f, 0.0f, 0.0f}};
  std::vector<float> t;
  timesFromAzimuth(pts, 0.1, SpinDirection::kCounterClockwise, &t);
  ASSERT_EQ(t.size(), pts.size());
  EXPECT_TRUE(std::isnan(t[0]));
  EXPECT_NEAR(t[1], 0.075, 1e-7);  // on the axis: azimuth 0, 270° after the start
  EXPECT_NEAR(t[2], 0.0, 1e-7);
  EXPECT_NEAR(t[3], 0.025, 1e-7);
  EXPECT_NEAR(t[4], 0.05, 1e-7);
  EXPECT_NEAR(t[5], 0.075, 1e-7);
  timesFromAzimuth(pts, 0.1, SpinDirection::kClockwise, &t);
  EXPECT_NEAR(t[3], 0.075, 1e-7);
  EXPECT_NEAR(t[5], 0.025, 1e-7);
  // Nothing to start from, or no valid period: all NaN.
  timesFromAzimuth({{0.0f, 0.0f, 1.0f}, {nan, 1.0f, 1.0f}}, 0.1, SpinDirection::kClockwise, &t);
  EXPECT_TRUE(std::isnan(t[0]) && std::isnan(t[1]));
  timesFromAzimuth(pts, 0.0, SpinDirection::kClockwise, &t);
  EXPECT_TRUE(std::all_of(t.begin(), t.end(), [](float x) { return std::isnan(x); }));
  timesFromAzimuth({}, 0.1, SpinDirection::kClockwise, &t);
  EXPECT_TRUE(t.empty());
}

// The tracker on raw sweeps from a start at 10 m/s: the first sweep goes into the map smeared
// (its motion is unknown); the second measures the motion, the map is rebuilt from the first
// deskewed (SweepResult::reseeded) and every step is then within a few cm of the truth. Without
// the rebuild the second sweep was 44 cm off (the smeared map).
TEST(Deskew, TrackerOnRawSweepsRebuildsTheFirstSweepDeskewed) {
  sim::DriveParams p;
  ASSERT_TRUE(sim::namedDrive("raw", &p));
  p.sweeps = 8;
  const sim::Drive d = sim::makeDrive(p);
  ASSERT_TRUE(d.motion_distortion);
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  auto up = [&](int k) {
    return Eigen::Vector3d(d.world_from_sensor[k].linear().transpose() * Eigen::Vector3d::UnitZ());
  };
  Eigen::Isometry3d G = Eigen::Isometry3d::Identity();
  G.linear() = levellingRotation(up(0)).toRotationMatrix();
  G = G * d.world_from_sensor[0].inverse();
  for (int k = 0; k < p.sweeps; ++k) {
    PointVector raw;
    std::vector<float> times;
    for (const sim::SimPoint& sp : sim::simulateDriveSweep(d, k)) {
      raw.push_back(sp.xyz);
      times.push_back(sp.time);
    }
    const SweepResult r = tracker.process(raw, d.stamps[k], up(k), std::nullopt, &times);
    ASSERT_EQ(r.status, k == 0 ? SweepResult::Status::kStarted : SweepResult::Status::kAligned)
        << k << ": " << r.message;
    EXPECT_EQ(r.reseeded, k == 1) << k;
    if (k == 0) continue;
    EXPECT_TRUE(r.deskewed) << k;
    const Eigen::Isometry3d truth = G * d.world_from_sensor[k];
    const double dt = (r.grid_from_cloud.translation() - truth.translation()).norm();
    const double dr =
        Eigen::AngleAxisd(r.grid_from_cloud.linear() * truth.linear().transpose()).angle() * 180.0 /
        M_PI;
    // Measured 7-15 mm (Release), 27-29 mm (the ASan/UBSan build takes other minima); 44 cm
    // before the rebuild.
    EXPECT_LT(dt, 0.05) << "sweep " << k;
    EXPECT_LT(dr, 0.1) << "sweep " << k;
    std::printf("raw sweep %d: %.1f mm, %.3f deg off\n", k, 1e3 * dt, dr);
  }
}
