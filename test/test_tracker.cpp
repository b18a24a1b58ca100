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

TEST_F(Drive, LongForwardGapResetsUnlessOdometryBridgesIt) {
  // Without a motion hint: a 5 s gap (a dropped sensor) starts a new grid at this sweep.
  Tracker cv{GridParams(), AlignerParams(), TrackerParams()};
  for (int k = 0; k < 3; ++k) cv.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  const SweepResult r = cv.process(sweeps_[8], 5.2, upInCloud(truth_[8]));
  EXPECT_TRUE(r.reset);
  EXPECT_EQ(r.status, SweepResult::Status::kStarted);
  EXPECT_NE(r.message.find("forward"), std::string::npos) << r.message;
  EXPECT_EQ(cv.resets(), 1u);
  // With odometry over the gap the grid is kept and the sweep is aligned.
  Tracker odo{GridParams(), AlignerParams(), TrackerParams()};
  for (int k = 0; k < 3; ++k) odo.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  const Eigen::Isometry3d hint = truth_[2].inverse() * truth_[8];
  const SweepResult h = odo.process(sweeps_[8], 5.2, upInCloud(truth_[8]), hint);
  EXPECT_FALSE(h.reset);
  EXPECT_EQ(h.status, SweepResult::Status::kAligned) << h.message;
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
