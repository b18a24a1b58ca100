// The per-sweep pipeline: a drive is tracked; bad sweeps are gated out without touching the map;
// stamps going backwards reset the grid.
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
