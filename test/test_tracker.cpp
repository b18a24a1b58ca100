// The per-sweep pipeline: a drive is tracked; bad sweeps are gated out without touching the map;
// stamps going backwards reset the grid; a forward stamp gap is bridged on the same grid.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <limits>

#include "ll3d_aligner/core/tracker.hpp"
#include "ll3d_aligner/sim/scene.hpp"

using namespace ll3d_aligner;

namespace {

constexpr double kDeg = M_PI / 180.0;

// Sensor pose k of a drive down the structured street: 1 m per sweep (10 m/s at 10 Hz), a slow
// yaw, slightly tilted (as if the road had a cross-slope).
Eigen::Isometry3d drivePose(int k) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() = Eigen::Vector3d(-20.0 + 1.0 * k, 0.02 * k * k * 0.1, 1.8);
  T.linear() = (Eigen::AngleAxisd(0.004 * k, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(0.5 * kDeg, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  return T;
}

Eigen::Vector3d upInCloud(const Eigen::Isometry3d& world_from_cloud) {
  return world_from_cloud.linear().transpose() * Eigen::Vector3d::UnitZ();
}

// A vehicle at constant velocity on the same street: `speed` along its heading, yawing at
// `yaw_rate` (an arc), slightly tilted; world_from_cloud at time t [s] (cvPose(0) = drivePose(0)).
Eigen::Isometry3d cvPose(double t, double speed, double yaw_rate) {
  const double yaw = yaw_rate * t;
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() = Eigen::Vector3d(-20.0 + speed / yaw_rate * std::sin(yaw),
                                    speed / yaw_rate * (1.0 - std::cos(yaw)), 1.8);
  T.linear() = (Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()) *
                Eigen::AngleAxisd(0.5 * kDeg, Eigen::Vector3d::UnitX()))
                   .toRotationMatrix();
  return T;
}

double rotationError(const Eigen::Isometry3d& a, const Eigen::Isometry3d& b) {
  return Eigen::AngleAxisd(a.linear() * b.linear().transpose()).angle();
}

// The tolerance of the gap tests: < 3 cm and < 0.1° from the truth.
::testing::AssertionResult within3cmAnd0p1Deg(const Eigen::Isometry3d& got,
                                              const Eigen::Isometry3d& want) {
  const double dt = (got.translation() - want.translation()).norm();
  const double dr = rotationError(got, want);
  if (dt < 0.03 && dr < 0.1 * kDeg) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << dt << " m and " << dr / kDeg << " deg off";
}

bool sameGrid(const VoxelGrid& a, const VoxelGrid& b) {
  const auto va = a.allVoxels(), vb = b.allVoxels();
  if (va.size() != vb.size()) return false;
  for (const VoxelMoments& m : va) {
    const auto o = b.moments(m.key);
    if (!o || o->count != m.count || o->mean != m.mean || o->covariance != m.covariance ||
        o->has_surfel != m.has_surfel)
      return false;
  }
  return true;
}

class Drive : public ::testing::Test {
 protected:
  void SetUp() override {
    scene_ = sim::makeStructuredScene(1);
    for (int k = 0; k < 12; ++k) {
      truth_.push_back(drivePose(k));
      sweeps_.push_back(
          sim::sweepPoints(sim::simulateSweep(scene_, truth_.back(), lidar_, 10 + k)));
    }
  }
  // Truth expressed in the grid frame: the grid starts at the first cloud pose, levelled.
  Eigen::Isometry3d gridFromWorld() const {
    Eigen::Isometry3d G = Eigen::Isometry3d::Identity();
    G.linear() = levellingRotation(upInCloud(truth_[0])).toRotationMatrix();
    return G * truth_[0].inverse();
  }
  PointVector sweepAt(const Eigen::Isometry3d& world_from_cloud, std::uint32_t seed) const {
    return sim::sweepPoints(sim::simulateSweep(scene_, world_from_cloud, lidar_, seed));
  }
  // What the grid `before` becomes when the sweep is inserted at `grid_from_cloud` (as the tracker
  // inserts an accepted sweep).
  static VoxelGrid withSweep(const VoxelGrid& before, const PointVector& points,
                             const Eigen::Isometry3d& grid_from_cloud) {
    VoxelGrid g = before;
    g.recenter(grid_from_cloud.translation());
    g.insert(points, grid_from_cloud);
    return g;
  }
  sim::Scene scene_;
  sim::LidarModel lidar_;
  std::vector<Eigen::Isometry3d> truth_;
  std::vector<PointVector> sweeps_;
};

}  // namespace

TEST(TrackerParams, Validation) {
  EXPECT_EQ(validate(TrackerParams()), "");
  TrackerParams p;
  p.min_inlier_fraction = 1.5;
  EXPECT_NE(validate(p).find("min_inlier_fraction"), std::string::npos);
  p = TrackerParams();
  p.max_jump_translation = std::numeric_limits<double>::quiet_NaN();
  EXPECT_NE(validate(p).find("max_jump_translation"), std::string::npos);
  p = TrackerParams();
  p.max_consecutive_failures = 0;
  EXPECT_NE(validate(p).find("max_consecutive_failures"), std::string::npos);
}

TEST(Tracker, ScaleIncrement) {
  Eigen::Isometry3d D = Eigen::Isometry3d::Identity();
  D.linear() = Eigen::AngleAxisd(0.2, Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix();
  D.translation() = Eigen::Vector3d(1, -2, 0.5);
  EXPECT_TRUE(scaleIncrement(D, 1.0).isApprox(D, 1e-12));
  EXPECT_TRUE(scaleIncrement(D, 0.0).isApprox(Eigen::Isometry3d::Identity(), 1e-12));
  EXPECT_NEAR(Eigen::AngleAxisd(scaleIncrement(D, 2.0).linear()).angle(), 0.4, 1e-12);
}

TEST_F(Drive, TracksTheDriveStartingLevel) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  const Eigen::Isometry3d G = gridFromWorld();
  for (std::size_t k = 0; k < sweeps_.size(); ++k) {
    const SweepResult r = tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
    ASSERT_EQ(r.status, k == 0 ? SweepResult::Status::kStarted : SweepResult::Status::kAligned)
        << "sweep " << k << ": " << r.message;
    const Eigen::Isometry3d expected = G * truth_[k];
    EXPECT_LT((r.grid_from_cloud.translation() - expected.translation()).norm(), 0.03) << k;
    EXPECT_LT(Eigen::AngleAxisd(r.grid_from_cloud.linear() * expected.linear().transpose()).angle(),
              0.1 * kDeg)
        << k;
    EXPECT_GT(r.inserted, 50000u);
  }
  // The grid is level: gravity-up of every sweep maps to the grid's z.
  EXPECT_LT(std::acos((tracker.lastPose().linear() * upInCloud(truth_.back())).z()), 0.05 * kDeg);
  EXPECT_EQ(tracker.sweepsAligned(), sweeps_.size() - 1);
}

TEST_F(Drive, TeleportedSweepIsRejectedAndTheMapIsUnchanged) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  for (int k = 0; k < 6; ++k) tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  const VoxelGrid before = tracker.grid();
  // A sweep from 20 m away and yawed by 30° arrives as sweep 6: its cloud does not fit the
  // prediction.
  Eigen::Isometry3d far = truth_[6];
  far.translation() += Eigen::Vector3d(0.0, 20.0, 0.0);
  far.linear() =
      Eigen::AngleAxisd(30 * kDeg, Eigen::Vector3d::UnitZ()).toRotationMatrix() * far.linear();
  const PointVector wrong = sim::sweepPoints(sim::simulateSweep(scene_, far, lidar_, 99));
  const SweepResult bad = tracker.process(wrong, 0.6, upInCloud(far));
  EXPECT_EQ(bad.status, SweepResult::Status::kRejected) << bad.message;
  std::printf("teleported sweep: %s (residual RMS %.3f m, |I|/N %.3f)\n", bad.message.c_str(),
              bad.alignment.residual_rms, bad.alignment.inlier_fraction);
  EXPECT_EQ(bad.inserted, 0u);
  EXPECT_TRUE(sameGrid(before, tracker.grid()));
  EXPECT_EQ(tracker.sweepsRejected(), 1u);
  // Recovery: the next true sweeps align again (the prediction dead-reckoned over the gap).
  const Eigen::Isometry3d G = gridFromWorld();
  for (int k = 7; k < 10; ++k) {
    const SweepResult r = tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
    EXPECT_EQ(r.status, SweepResult::Status::kAligned) << k << ": " << r.message;
    EXPECT_LT(r.alignment.residual_rms, 0.05);
    EXPECT_LT((r.grid_from_cloud.translation() - (G * truth_[k]).translation()).norm(), 0.03);
  }
}

TEST_F(Drive, StampGoingBackwardsResetsTheGrid) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  for (int k = 0; k < 4; ++k) tracker.process(sweeps_[k], 10.0 + 0.1 * k, upInCloud(truth_[k]));
  const SweepResult r = tracker.process(sweeps_[0], 10.0, upInCloud(truth_[0]));  // bag loop
  EXPECT_TRUE(r.reset);
  EXPECT_EQ(r.status, SweepResult::Status::kStarted);
  EXPECT_EQ(tracker.resets(), 1u);
  EXPECT_NE(r.message.find("backwards"), std::string::npos);
}

TEST_F(Drive, DegenerateSweepsAreSkippedOrRejected) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  // Nothing to start a grid with.
  EXPECT_EQ(tracker.process(PointVector(), 0.0).status, SweepResult::Status::kSkipped);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  EXPECT_EQ(tracker.process(PointVector(50, Eigen::Vector3f(nan, 0, 0)), 0.0).status,
            SweepResult::Status::kSkipped);
  EXPECT_FALSE(tracker.started());
  EXPECT_EQ(tracker.process(sweeps_[0], std::numeric_limits<double>::quiet_NaN()).status,
            SweepResult::Status::kSkipped);
  tracker.process(sweeps_[0], 0.0, upInCloud(truth_[0]));
  EXPECT_TRUE(tracker.started());
  const VoxelGrid before = tracker.grid();
  EXPECT_EQ(tracker.process(PointVector(), 0.1).status, SweepResult::Status::kRejected);
  EXPECT_EQ(tracker.process(PointVector(100, Eigen::Vector3f(nan, nan, nan)), 0.2).status,
            SweepResult::Status::kRejected);
  EXPECT_TRUE(sameGrid(before, tracker.grid()));
}

TEST_F(Drive, DuplicateStampIsSkippedAndTheMapIsUnchanged) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  for (int k = 0; k < 3; ++k) tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  const VoxelGrid before = tracker.grid();
  const SweepResult r = tracker.process(sweeps_[2], 0.2, upInCloud(truth_[2]));
  EXPECT_EQ(r.status, SweepResult::Status::kSkipped);
  EXPECT_NE(r.message.find("duplicate"), std::string::npos);
  EXPECT_FALSE(r.reset);
  EXPECT_TRUE(sameGrid(before, tracker.grid()));
  // The next sweep is aligned as if the duplicate had not come.
  const SweepResult next = tracker.process(sweeps_[3], 0.3, upInCloud(truth_[3]));
  EXPECT_EQ(next.status, SweepResult::Status::kAligned) << next.message;
  EXPECT_LT(
      (next.grid_from_cloud.translation() - (gridFromWorld() * truth_[3]).translation()).norm(),
      0.03);
}

// A 5 s gap without a motion hint (a dropped sensor, sweeps dropped under overload) at constant
// velocity (2.5 m/s on an arc of 1°/s: 12.5 m and 5° further): no reset. The prediction
// extrapolates the whole gap, the sweep is aligned coarse-to-fine on the old grid, which keeps its
// voxels and gains exactly this sweep's; tracking goes on on that grid.
TEST_F(Drive, LongForwardGapAtConstantVelocityIsBridgedOnTheSameGrid) {
  const double speed = 2.5, yaw_rate = 1.0 * kDeg;
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  const Eigen::Isometry3d G = gridFromWorld();
  for (int k = 0; k < 4; ++k) {
    const Eigen::Isometry3d W = cvPose(0.1 * k, speed, yaw_rate);
    const SweepResult r = tracker.process(sweepAt(W, 10 + k), 0.1 * k, upInCloud(W));
    ASSERT_EQ(r.status, k == 0 ? SweepResult::Status::kStarted : SweepResult::Status::kAligned)
        << k << ": " << r.message;
  }
  const VoxelGrid before = tracker.grid();
  const double t = 0.3 + 5.0;
  const Eigen::Isometry3d W = cvPose(t, speed, yaw_rate);
  const Eigen::Isometry3d expected = G * W;
  const PointVector points = sweepAt(W, 20);
  const SweepResult r = tracker.process(points, t, upInCloud(W));
  ASSERT_EQ(r.status, SweepResult::Status::kAligned) << r.message;
  std::printf("5 s gap: %s (prediction %.3f m / %.3f deg off, |I|/N %.3f)\n", r.message.c_str(),
              (r.prediction.translation() - expected.translation()).norm(),
              rotationError(r.prediction, expected) / kDeg, r.alignment.inlier_fraction);
  EXPECT_TRUE(r.time_gap);
  EXPECT_FALSE(r.reset);
  EXPECT_EQ(tracker.resets(), 0u);
  EXPECT_EQ(r.message.rfind("stamp jumped forward by 5 s > max_stamp_gap 1 s without odometry: "
                            "velocity unknown, aligned coarse-to-fine from the constant-velocity "
                            "prediction (gates widened x5)",
                            0),
            0u)
      << r.message;
  // The prediction extrapolated the whole gap (capped at 3 sweep intervals it would be 11.75 m
  // short): only the arc's bend and the velocity's noise separate it from the truth.
  // (The velocity's noise is extrapolated 50 times: decimetres.)
  EXPECT_LT((r.prediction.translation() - expected.translation()).norm(), 2.0);
  EXPECT_LT(rotationError(r.prediction, expected), 2.0 * kDeg);
  // Aligned on the old grid frame G (a reset would have put the sweep at a new grid's origin).
  EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, expected));
  EXPECT_GT(r.inserted, 50000u);
  // The grid is the old one plus this sweep, exactly; of the old voxels only those the box left
  // behind (it follows the vehicle) are gone.
  EXPECT_TRUE(sameGrid(withSweep(before, points, r.grid_from_cloud), tracker.grid()));
  std::size_t kept = 0;
  for (const VoxelMoments& m : before.allVoxels()) {
    const auto now = tracker.grid().moments(m.key);
    if (now) {
      ++kept;
      EXPECT_GE(now->count, m.count);
    } else {
      EXPECT_FALSE(tracker.grid().contains(m.key));  // dropped only when outside the box
    }
  }
  std::printf("5 s gap: %zu of the %zu voxels kept\n", kept, before.numVoxels());
  EXPECT_GT(kept, before.numVoxels() * 8 / 10);
  // Tracking goes on on that grid (coarse-to-fine again until a velocity is re-estimated).
  for (int j = 1; j <= 3; ++j) {
    const Eigen::Isometry3d Wj = cvPose(t + 0.1 * j, speed, yaw_rate);
    const SweepResult n = tracker.process(sweepAt(Wj, 20 + j), t + 0.1 * j, upInCloud(Wj));
    ASSERT_EQ(n.status, SweepResult::Status::kAligned) << j << ": " << n.message;
    EXPECT_FALSE(n.time_gap);
    EXPECT_LT((n.grid_from_cloud.translation() - (G * Wj).translation()).norm(), 0.03) << j;
    EXPECT_LT(rotationError(n.grid_from_cloud, G * Wj), 0.1 * kDeg) << j;
  }
  EXPECT_EQ(tracker.resets(), 0u);
  EXPECT_EQ(tracker.sweepsRejected(), 0u);
}

// Drive: 10 m/s, 0.23°/sweep of yaw (drivePose). 2.5 s after sweep 3 the constant-velocity
// prediction is 25 m further; the vehicle is `extra` metres beyond that and yawed `extra_yaw`
// more. The widened gates for 2.5 s: 2 m x 2.5 = 5 m, 0.17 rad x 2.5 = 0.425 rad.
class Gap : public Drive {
 protected:
  SweepResult afterGap(double extra, double extra_yaw, Eigen::Isometry3d* W, PointVector* points) {
    for (int k = 0; k < 4; ++k) tracker_.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
    before_ = tracker_.grid();
    *W = drivePose(3);
    W->translation().x() += 25.0 + extra;
    W->linear() =
        Eigen::AngleAxisd(0.004 * 25 + extra_yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix() *
        W->linear();
    *points = sweepAt(*W, 30);
    const SweepResult r = tracker_.process(*points, 0.3 + 2.5, upInCloud(*W));
    std::printf("2.5 s gap, %+.1f m, %+.1f deg beyond the prediction: %s\n", extra,
                extra_yaw / kDeg, r.message.c_str());
    EXPECT_TRUE(r.time_gap);
    EXPECT_FALSE(r.reset);
    return r;
  }
  Tracker tracker_{GridParams(), AlignerParams(), TrackerParams()};
  VoxelGrid before_;
};

// Within the widened gates (and the coarse-to-fine basin): beyond the sweep-to-sweep gate, the
// sweep is aligned correctly on the old grid.
TEST_F(Gap, SpeedChangeWithinTheWidenedGateIsAligned) {
  // 28 m instead of 25 m: 3 m from the prediction (> max_jump_translation, < 5 m).
  Eigen::Isometry3d W;
  PointVector points;
  const SweepResult r = afterGap(3.0, 0.0, &W, &points);
  const Eigen::Isometry3d expected = gridFromWorld() * W;
  EXPECT_GT((r.prediction.translation() - expected.translation()).norm(), 2.5);
  ASSERT_EQ(r.status, SweepResult::Status::kAligned) << r.message;
  EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, expected));
  EXPECT_TRUE(sameGrid(withSweep(before_, points, r.grid_from_cloud), tracker_.grid()));
}

TEST_F(Gap, HeadingChangeWithinTheWidenedGateIsAligned) {
  // Turned 10° less than predicted: 0.175 rad from the prediction (> max_jump_rotation, < 0.425).
  Eigen::Isometry3d W;
  PointVector points;
  const SweepResult r = afterGap(0.0, -10.0 * kDeg, &W, &points);
  const Eigen::Isometry3d expected = gridFromWorld() * W;
  EXPECT_GT(rotationError(r.prediction, expected), 0.17);
  ASSERT_EQ(r.status, SweepResult::Status::kAligned) << r.message;
  EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, expected));
  EXPECT_TRUE(sameGrid(withSweep(before_, points, r.grid_from_cloud), tracker_.grid()));
}

// 30.5 m instead of 25 m: the alignment finds the sweep, but 5.5 m from the prediction is beyond
// the widened gate: rejected, the map untouched, the prediction published.
TEST_F(Gap, JumpBeyondTheWidenedGateIsRejected) {
  Eigen::Isometry3d W;
  PointVector points;
  const SweepResult r = afterGap(5.5, 0.0, &W, &points);
  ASSERT_EQ(r.status, SweepResult::Status::kRejected) << r.message;
  EXPECT_LT(
      (r.alignment.grid_from_cloud.translation() - (gridFromWorld() * W).translation()).norm(),
      0.05);
  EXPECT_NE(r.message.find("; rejected: jump of "), std::string::npos) << r.message;
  EXPECT_NE(r.message.find(" m from the prediction > max_jump_translation x 2.5 = 5 m"),
            std::string::npos)
      << r.message;
  EXPECT_TRUE(r.grid_from_cloud.isApprox(r.prediction, 1e-12));
  EXPECT_EQ(r.inserted, 0u);
  EXPECT_TRUE(sameGrid(before_, tracker_.grid()));
}

// Turned 20° more than predicted: outside what coarse-to-fine recovers from; the failed alignment
// is rejected by the absolute gates (|I|/N), the map untouched.
TEST_F(Gap, TurnThePredictionCannotBridgeIsRejectedWithoutTouchingTheMap) {
  Eigen::Isometry3d W;
  PointVector points;
  const SweepResult r = afterGap(0.0, 20.0 * kDeg, &W, &points);
  ASSERT_EQ(r.status, SweepResult::Status::kRejected) << r.message;
  EXPECT_NE(r.message.find("; rejected: |I|/N "), std::string::npos) << r.message;
  EXPECT_EQ(r.inserted, 0u);
  EXPECT_TRUE(sameGrid(before_, tracker_.grid()));
  EXPECT_EQ(tracker_.resets(), 0u);
}

// A gap the prediction cannot bridge: at 10 m/s, then 2.5 s later still at the last pose (the
// vehicle stopped). The prediction is 25 m ahead, beyond the widened gate (5 m): rejected, the map
// untouched, the prediction published (dead-reckoned). Stopped, the next sweeps are rejected too
// (still no velocity, the dead-reckoning runs on): after max_consecutive_failures the grid is
// rebuilt, as after any run of failures. The map is never corrupted meanwhile.
TEST_F(Drive, GapTheVehicleStoppedInIsRejectedWithoutTouchingTheMap) {
  TrackerParams params;
  Tracker tracker{GridParams(), AlignerParams(), params};
  for (int k = 0; k < 4; ++k) tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  const VoxelGrid before = tracker.grid();
  const Eigen::Isometry3d last = tracker.lastPose();
  double t = 0.3 + 2.5;
  const SweepResult r = tracker.process(sweepAt(truth_[3], 40), t, upInCloud(truth_[3]));
  std::printf("stopped over a 2.5 s gap: %s\n", r.message.c_str());
  EXPECT_TRUE(r.time_gap);
  EXPECT_FALSE(r.reset);
  ASSERT_EQ(r.status, SweepResult::Status::kRejected) << r.message;
  EXPECT_EQ(r.message.rfind("stamp jumped forward by 2.5 s", 0), 0u) << r.message;
  EXPECT_NE(r.message.find("; rejected: "), std::string::npos) << r.message;
  EXPECT_NEAR((r.prediction.translation() - last.translation()).norm(), 25.0, 0.5);
  EXPECT_TRUE(r.grid_from_cloud.isApprox(r.prediction, 1e-12));
  EXPECT_EQ(r.inserted, 0u);
  EXPECT_TRUE(sameGrid(before, tracker.grid()));
  for (int j = 1; j < params.max_consecutive_failures; ++j) {
    t += 0.1;
    const SweepResult n = tracker.process(sweepAt(truth_[3], 40 + j), t, upInCloud(truth_[3]));
    EXPECT_FALSE(n.time_gap);
    ASSERT_EQ(n.status, SweepResult::Status::kRejected) << j << ": " << n.message;
    if (j < params.max_consecutive_failures - 1) {
      EXPECT_FALSE(n.reset) << j;
      EXPECT_TRUE(sameGrid(before, tracker.grid())) << j;
    } else {
      EXPECT_TRUE(n.reset);
      EXPECT_NE(n.message.find("too many consecutive failures"), std::string::npos) << n.message;
    }
  }
  EXPECT_EQ(tracker.resets(), 1u);
  EXPECT_EQ(tracker.sweepsAligned(), 3u);
}

// The prediction over a gap is bounded: over at most kGapHorizon·max_stamp_gap (10 s), to at most
// the grid's half_extent_xy; the gate widens by at most kGapHorizon.
TEST_F(Drive, PredictionOverAGapIsBounded) {
  {
    // 2.5 m/s, 30 s later: extrapolated over 10 s, 25 m.
    Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
    for (int k = 0; k < 4; ++k) {
      const Eigen::Isometry3d W = cvPose(0.1 * k, 2.5, 1.0 * kDeg);
      tracker.process(sweepAt(W, 50 + k), 0.1 * k, upInCloud(W));
    }
    const VoxelGrid before = tracker.grid();
    const Eigen::Isometry3d last = tracker.lastPose();
    const SweepResult r = tracker.process(sweeps_[0], 30.3, upInCloud(truth_[0]));
    EXPECT_TRUE(r.time_gap);
    EXPECT_NEAR((r.prediction.translation() - last.translation()).norm(), 25.0, 0.5);
    EXPECT_NE(r.message.find("(gates widened x10)"), std::string::npos) << r.message;
    // The sweep is where the vehicle started, 25 m from the prediction (gate 20 m): rejected.
    EXPECT_EQ(r.status, SweepResult::Status::kRejected) << r.message;
    EXPECT_TRUE(sameGrid(before, tracker.grid()));
  }
  {
    // 10 m/s, an hour later (a clock jump): 10 s would be 100 m; the grid reaches 50 m.
    Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
    for (int k = 0; k < 4; ++k) tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
    const Eigen::Isometry3d last = tracker.lastPose();
    const SweepResult r = tracker.process(sweeps_[4], 3600.0, upInCloud(truth_[4]));
    EXPECT_TRUE(r.time_gap);
    EXPECT_NEAR((r.prediction.translation() - last.translation()).norm(),
                GridParams().half_extent_xy, 1e-6);
    EXPECT_EQ(r.status, SweepResult::Status::kRejected) << r.message;
  }
}

// max_stamp_gap = 0: no gap handling. The same 2.5 s gap at 10 m/s is no time gap: the
// prediction is capped at 3 sweep intervals (3 m), the sweep 22 m from it is rejected.
TEST_F(Drive, ZeroMaxStampGapCapsThePredictionAtThreeIntervals) {
  TrackerParams params;
  params.max_stamp_gap = 0.0;
  Tracker tracker{GridParams(), AlignerParams(), params};
  for (int k = 0; k < 4; ++k) tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  const VoxelGrid before = tracker.grid();
  const Eigen::Isometry3d last = tracker.lastPose();
  const Eigen::Isometry3d W = drivePose(3 + 25);
  const SweepResult r = tracker.process(sweepAt(W, 60), 0.3 + 2.5, upInCloud(W));
  EXPECT_FALSE(r.time_gap);
  EXPECT_FALSE(r.reset);
  EXPECT_NEAR((r.prediction.translation() - last.translation()).norm(), 3.0, 0.05);
  EXPECT_EQ(r.status, SweepResult::Status::kRejected) << r.message;
  EXPECT_TRUE(sameGrid(before, tracker.grid()));
}

// A gap below max_stamp_gap but longer than 3 sweep intervals (sweeps dropped under overload):
// 0.6 s at 10 m/s, 6 m. The constant velocity is extrapolated over the whole gap (capped at 3
// intervals it would land 3 m short and be rejected), the sweep aligned coarse-to-fine on the same
// grid with the usual gates; no reset, no time gap (the velocity stays known), and the next sweeps
// are aligned fine from the mean velocity over the gap.
TEST_F(Drive, GapOfSixSweepIntervalsIsPredictedOverTheWholeGap) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  const Eigen::Isometry3d G = gridFromWorld();
  for (int k = 0; k < 4; ++k) {
    const SweepResult r = tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
    ASSERT_EQ(r.status, k == 0 ? SweepResult::Status::kStarted : SweepResult::Status::kAligned)
        << k << ": " << r.message;
  }
  const VoxelGrid before = tracker.grid();
  const Eigen::Isometry3d last = tracker.lastPose();
  const Eigen::Isometry3d expected = G * truth_[9];
  const SweepResult r = tracker.process(sweeps_[9], 0.9, upInCloud(truth_[9]));
  std::printf("0.6 s gap: %s (prediction %.3f m / %.3f deg off, |I|/N %.3f)\n", r.message.c_str(),
              (r.prediction.translation() - expected.translation()).norm(),
              rotationError(r.prediction, expected) / kDeg, r.alignment.inlier_fraction);
  ASSERT_EQ(r.status, SweepResult::Status::kAligned) << r.message;
  EXPECT_FALSE(r.time_gap);
  EXPECT_FALSE(r.reset);
  EXPECT_EQ(tracker.resets(), 0u);
  EXPECT_EQ(r.message.rfind("stamp gap 0.6 s > 3 sweep intervals (3 x 0.1 s) without odometry: "
                            "constant-velocity prediction over the whole gap: aligned from it "
                            "fine and coarse-to-fine, kept the ",
                            0),
            0u)
      << r.message;
  // Over the whole gap: 6 m on, within decimetres of the truth (the cap would stop at 3 m).
  EXPECT_NEAR((r.prediction.translation() - last.translation()).norm(), 6.0, 0.1);
  EXPECT_LT((r.prediction.translation() - expected.translation()).norm(), 0.2);
  EXPECT_LT(rotationError(r.prediction, expected), 0.2 * kDeg);
  // Aligned on the old grid frame G; the grid is the old one plus this sweep, exactly.
  EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, expected));
  EXPECT_GT(r.inserted, 50000u);
  EXPECT_TRUE(sameGrid(withSweep(before, sweeps_[9], r.grid_from_cloud), tracker.grid()));
  for (int k = 10; k < 12; ++k) {
    const SweepResult n = tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
    ASSERT_EQ(n.status, SweepResult::Status::kAligned) << k << ": " << n.message;
    EXPECT_TRUE(n.message.empty()) << k << ": " << n.message;
    EXPECT_LT((n.grid_from_cloud.translation() - (G * truth_[k]).translation()).norm(), 0.03) << k;
    EXPECT_LT(rotationError(n.grid_from_cloud, G * truth_[k]), 0.1 * kDeg) << k;
  }
  EXPECT_EQ(tracker.resets(), 0u);
  EXPECT_EQ(tracker.sweepsRejected(), 0u);
}

// Why such a sweep is aligned coarse-to-fine too: a 0.9 s gap in which the vehicle braked
// (3.7 m/s²: 1.5 m short of the constant-velocity prediction). Coarse-to-fine finds it; the fine
// alignment alone, from the same prediction, stays where the street's ring aliasing holds it, over
// a metre off (with an |I|/N and residual that the gates would not tell from a right pose); its
// cost is higher, so the coarse-to-fine result is kept.
TEST_F(Drive, SpeedChangeOverAGapBelowMaxStampGapIsFoundCoarseToFine) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  for (int k = 0; k < 4; ++k) tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  const VoxelGrid before = tracker.grid();
  // drivePose at 1.2 sweeps' time after sweep 3 would be the constant velocity; 1.5 m short.
  Eigen::Isometry3d W = drivePose(12);
  W.translation() -= 1.5 * (W.linear() * Eigen::Vector3d::UnitX());
  const PointVector points = sweepAt(W, 70);
  const Eigen::Isometry3d expected = gridFromWorld() * W;
  const SweepResult r = tracker.process(points, 1.2, upInCloud(W));
  std::printf("0.9 s gap, braked: %s (prediction %.3f m off)\n", r.message.c_str(),
              (r.prediction.translation() - expected.translation()).norm());
  EXPECT_FALSE(r.time_gap);
  EXPECT_GT((r.prediction.translation() - expected.translation()).norm(), 1.3);
  ASSERT_EQ(r.status, SweepResult::Status::kAligned) << r.message;
  EXPECT_NE(r.message.find("kept the coarse-to-fine result (lower cost)"), std::string::npos)
      << r.message;
  EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, expected));
  EXPECT_TRUE(sameGrid(withSweep(before, points, r.grid_from_cloud), tracker.grid()));
  const AlignResult fine =
      Aligner(AlignerParams()).align(before, points, r.prediction, upInCloud(W));
  std::printf(
      "  the fine alignment alone: %.3f m off, |I|/N %.3f, RMS %.3f m, converged %d, cost %.1f "
      "(kept: %.1f)\n",
      (fine.grid_from_cloud.translation() - expected.translation()).norm(), fine.inlier_fraction,
      fine.residual_rms, fine.converged, fine.regularized_cost, r.alignment.regularized_cost);
  EXPECT_GT((fine.grid_from_cloud.translation() - expected.translation()).norm(), 0.5);
  EXPECT_GT(fine.regularized_cost, r.alignment.regularized_cost);
}

// Why the fine alignment is kept as a candidate: on the rostests' street (test_faults'
// TimeJumpForwardIsBridgedOnTheSameGrid, replayed), after a 2.5 s gap bridged and 3 sweeps, a
// 0.6 s gap at constant velocity: the prediction is 5 cm off, but coarse-to-fine diverges from it
// (the x8 grid turns the sweep by tens of degrees even from the truth). The fine result, of lower
// cost, is kept.
TEST(RostestStreet, GapOfSixSweepIntervalsKeepsTheFineResultWhereCoarseToFineDiverges) {
  const sim::Scene scene = sim::makeStructuredScene(1);
  sim::LidarModel lidar;  // as ros_test_helpers.hpp's Drive
  lidar.azimuth_step_deg = 0.35;
  lidar.range_noise = 0.01;
  auto W = [](int k) {  // test_faults' drivePose(k, true)
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(1.0 * k, 0.0, 1.8);
    T.linear() = (Eigen::AngleAxisd(0.5 * kDeg * k, Eigen::Vector3d::UnitZ()) *
                  Eigen::AngleAxisd(-1.5 * kDeg, Eigen::Vector3d::UnitY()) *
                  Eigen::AngleAxisd(1.0 * kDeg, Eigen::Vector3d::UnitX()))
                     .toRotationMatrix();
    return T;
  };
  auto sweep = [&](int k, std::uint32_t seed) {
    return sim::sweepPoints(sim::simulateSweep(scene, W(k), lidar, seed));
  };
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  Eigen::Isometry3d G = Eigen::Isometry3d::Identity();
  G.linear() = levellingRotation(upInCloud(W(0))).toRotationMatrix();
  G = G * W(0).inverse();
  double t = 100.0;
  struct Step {
    int k;
    double dt;
    std::uint32_t seed;
  };
  const Step drive[] = {{0, 0.0, 600},  {1, 0.1, 601},  {2, 0.1, 602},
                        {3, 0.1, 603},  {4, 0.1, 604},  {29, 2.5, 610},
                        {30, 0.1, 621}, {31, 0.1, 622}, {32, 0.1, 623}};
  for (const auto& [k, dt, seed] : drive) {
    t += dt;
    const SweepResult r = tracker.process(sweep(k, seed), t, upInCloud(W(k)));
    ASSERT_NE(r.status, SweepResult::Status::kRejected) << k << ": " << r.message;
    EXPECT_LT((r.grid_from_cloud.translation() - (G * W(k)).translation()).norm(), 0.03) << k;
  }
  const VoxelGrid before = tracker.grid();
  const PointVector points = sweep(38, 630);
  const Eigen::Isometry3d expected = G * W(38);
  const SweepResult r = tracker.process(points, t + 0.6, upInCloud(W(38)));
  std::printf("rostest street, 0.6 s gap: %s (prediction %.3f m off)\n", r.message.c_str(),
              (r.prediction.translation() - expected.translation()).norm());
  ASSERT_EQ(r.status, SweepResult::Status::kAligned) << r.message;
  EXPECT_NE(r.message.find("kept the fine result (lower cost)"), std::string::npos) << r.message;
  EXPECT_LT((r.prediction.translation() - expected.translation()).norm(), 0.1);
  EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, expected));
  EXPECT_EQ(tracker.resets(), 0u);
  // The coarse-to-fine candidate alone, from the same prediction, diverged.
  AlignerParams coarse_params;
  coarse_params.gate_distance = 0.0;
  Eigen::Isometry3d init = r.prediction;
  for (int f = 8; f >= 2; f /= 2) {
    init = Aligner(coarse_params)
               .align(before.coarsened(f), points, init, upInCloud(W(38)))
               .grid_from_cloud;
  }
  const AlignResult c2f = Aligner(AlignerParams()).align(before, points, init, upInCloud(W(38)));
  std::printf("  coarse-to-fine alone: %.3f m off, |I|/N %.3f, cost %.1f (kept: %.1f)\n",
              (c2f.grid_from_cloud.translation() - expected.translation()).norm(),
              c2f.inlier_fraction, c2f.regularized_cost, r.alignment.regularized_cost);
  EXPECT_GT((c2f.grid_from_cloud.translation() - expected.translation()).norm(), 1.0);
}

// A bad sweep after such a gap (the teleported one) is rejected: not inserted, dead-reckoned with
// the velocity kept, no reset; the next sweep, 0.1 s later where the vehicle really is, is aligned.
TEST_F(Drive, RejectedSweepAfterAGapBelowMaxStampGapKeepsTheMapAndTheVelocity) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  for (int k = 0; k < 4; ++k) tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  const VoxelGrid before = tracker.grid();
  const Eigen::Isometry3d last = tracker.lastPose();
  Eigen::Isometry3d far = truth_[9];
  far.translation() += Eigen::Vector3d(0.0, 20.0, 0.0);
  far.linear() =
      Eigen::AngleAxisd(30 * kDeg, Eigen::Vector3d::UnitZ()).toRotationMatrix() * far.linear();
  const SweepResult bad = tracker.process(sweepAt(far, 71), 0.9, upInCloud(far));
  std::printf("bad sweep after a 0.6 s gap: %s\n", bad.message.c_str());
  ASSERT_EQ(bad.status, SweepResult::Status::kRejected) << bad.message;
  EXPECT_FALSE(bad.time_gap);
  EXPECT_FALSE(bad.reset);
  EXPECT_EQ(bad.message.rfind("stamp gap 0.6 s > 3 sweep intervals", 0), 0u) << bad.message;
  EXPECT_NE(bad.message.find("; rejected: "), std::string::npos) << bad.message;
  EXPECT_TRUE(bad.grid_from_cloud.isApprox(bad.prediction, 1e-12));
  EXPECT_NEAR((bad.prediction.translation() - last.translation()).norm(), 6.0, 0.1);
  EXPECT_EQ(bad.inserted, 0u);
  EXPECT_TRUE(sameGrid(before, tracker.grid()));
  const SweepResult next = tracker.process(sweeps_[10], 1.0, upInCloud(truth_[10]));
  ASSERT_EQ(next.status, SweepResult::Status::kAligned) << next.message;
  EXPECT_LT(
      (next.grid_from_cloud.translation() - (gridFromWorld() * truth_[10]).translation()).norm(),
      0.03);
  EXPECT_EQ(tracker.resets(), 0u);
}

// With odometry over a gap there is no time gap: the hint is the prediction; aligned as usual.
TEST_F(Drive, LongForwardGapWithOdometryIsAlignedFromTheHint) {
  Tracker odo{GridParams(), AlignerParams(), TrackerParams()};
  for (int k = 0; k < 3; ++k) odo.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  const Eigen::Isometry3d hint = truth_[2].inverse() * truth_[8];
  const SweepResult h = odo.process(sweeps_[8], 5.2, upInCloud(truth_[8]), hint);
  EXPECT_FALSE(h.reset);
  EXPECT_FALSE(h.time_gap);
  EXPECT_EQ(h.status, SweepResult::Status::kAligned) << h.message;
  EXPECT_TRUE(h.message.empty()) << h.message;
  EXPECT_LT((h.grid_from_cloud.translation() - (gridFromWorld() * truth_[8]).translation()).norm(),
            0.03);
}

// A straight tunnel: floor, two walls and a ceiling, featureless along x. Translation along the
// tunnel is unobservable; the tracker must report it as degenerate and keep the prediction there
// (the odometry's error), not slide, while the constrained directions stay accurate.
TEST(Tunnel, AlongTunnelErrorStaysBoundedByThePrediction) {
  sim::Scene scene;
  scene.setFlatGround(0.0);
  const double length = 400.0;
  scene.addBox({Eigen::Vector3d(150.0, 4.25, 3.0), Eigen::Vector3d(length / 2, 0.25, 3.0)});
  scene.addBox({Eigen::Vector3d(150.0, -4.25, 3.0), Eigen::Vector3d(length / 2, 0.25, 3.0)});
  scene.addBox({Eigen::Vector3d(150.0, 0.0, 6.25), Eigen::Vector3d(length / 2, 4.5, 0.25)});
  const sim::LidarModel lidar;
  auto truth = [](int k) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(1.0 * k, 0.3 * std::sin(0.05 * k), 1.8);
    return T;
  };
  // Odometry that over-reports the distance by 3 %: the prediction's own error grows 3 cm a sweep.
  const double scale_error = 0.03;
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  int degenerate_sweeps = 0;
  double max_lateral = 0.0, max_along_excess = 0.0;
  Eigen::Isometry3d odo_pose = Eigen::Isometry3d::Identity();  // dead-reckoned odometry alone
  const int sweeps = 40;
  for (int k = 0; k < sweeps; ++k) {
    const PointVector pts = sim::sweepPoints(
        sim::simulateSweep(scene, truth(k), lidar, 500 + static_cast<unsigned>(k)));
    std::optional<Eigen::Isometry3d> hint;
    if (k > 0) {
      Eigen::Isometry3d d = truth(k - 1).inverse() * truth(k);
      d.translation() *= 1.0 + scale_error;
      hint = d;
      odo_pose = odo_pose * d;
    }
    const SweepResult r = tracker.process(pts, 0.1 * k, Eigen::Vector3d::UnitZ(), hint);
    ASSERT_NE(r.status, SweepResult::Status::kSkipped) << k << ": " << r.message;
    if (k == 0) continue;
    EXPECT_EQ(r.status, SweepResult::Status::kAligned) << k << ": " << r.message;
    const Eigen::Isometry3d expected = truth(0).inverse() * truth(k);  // grid = first cloud
    const Eigen::Vector3d e = r.grid_from_cloud.translation() - expected.translation();
    const double odo_err = std::abs(odo_pose.translation().x() - expected.translation().x());
    max_lateral = std::max(max_lateral, std::hypot(e.y(), e.z()));
    max_along_excess = std::max(max_along_excess, std::abs(e.x()) - odo_err);
    if (!r.degenerate_directions.empty()) {
      ++degenerate_sweeps;
      // The weakest direction is the translation along the tunnel.
      const Eigen::Matrix<double, 6, 1>& v = r.degenerate_directions.front();
      EXPECT_GT(std::abs(v(3)), 0.9) << k;
    }
  }
  std::printf(
      "tunnel: %d of %d sweeps degenerate; along-tunnel error minus the odometry's: max %.3f m; "
      "lateral/vertical error max %.3f m\n",
      degenerate_sweeps, sweeps - 1, max_along_excess, max_lateral);
  EXPECT_GE(degenerate_sweeps, sweeps - 2);
  EXPECT_LT(max_along_excess, 0.05);  // never worse than the prediction (+ 5 cm)
  EXPECT_LT(max_lateral, 0.03);
}
