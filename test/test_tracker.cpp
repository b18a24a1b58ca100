// The per-sweep pipeline and its motion model: a drive is tracked; bad sweeps are gated out
// without touching the map; stamps and gravity are untrusted; a reset keeps the pose continuous;
// a noisy hint is not adopted; a start at speed and a turn begun are followed.
#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>

#include <cmath>
#include <cstdio>
#include <limits>
#include <random>

#include "ll3d_aligner/core/motion_model.hpp"
#include "ll3d_aligner/core/tracker.hpp"
#include "ll3d_aligner/sim/drive.hpp"
#include "ll3d_aligner/sim/scene.hpp"
#include "test_geometry.hpp"

using namespace ll3d_aligner;
using namespace ll3d_aligner::test;

namespace {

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
  // The scene and the 12 sweeps are simulated once per test binary (they are the same for every
  // test: fixed seeds); each test gets its own copy.
  struct Simulated {
    sim::Scene scene;
    std::vector<Eigen::Isometry3d> truth;
    std::vector<PointVector> sweeps;
  };
  static const Simulated& simulated() {
    static const Simulated s = [] {
      Simulated r;
      r.scene = sim::makeStructuredScene(1);
      const sim::LidarModel lidar;
      for (int k = 0; k < 12; ++k) {
        r.truth.push_back(streetDrivePose(k));
        r.sweeps.push_back(
            sim::sweepPoints(sim::simulateSweep(r.scene, r.truth.back(), lidar, 10 + k)));
      }
      return r;
    }();
    return s;
  }
  void SetUp() override {
    const Simulated& s = simulated();
    scene_ = s.scene;
    truth_ = s.truth;
    sweeps_ = s.sweeps;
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

// ---- the motion model, exactly ----

TEST(MotionModel, ConstantTwistIsNearlyAnArc) {
  MotionModel m;
  Vector6d twist;
  twist << 0.0, 0.0, 0.4, 10.0, 0.0, 0.0;  // 10 m/s, turning left at 0.4 rad/s
  m.reset(Eigen::Isometry3d::Identity(), Matrix6d::Zero(), twist, Matrix6d::Identity() * 1e-4);
  ProcessNoise q;
  q.angular_velocity_time = 0.0;  // constant angular velocity
  for (int k = 0; k < 10; ++k) m.predict(0.1, q);
  // Each step moves v·dt along the heading at the step's middle: the sum of those chords' ...
  Eigen::Vector2d expected(0.0, 0.0);
  for (int k = 0; k < 10; ++k) {
    const double h = 0.04 * (k + 0.5);
    expected += Eigen::Vector2d(std::cos(h), std::sin(h));
  }
  EXPECT_NEAR(m.pose().translation().x(), expected.x(), 1e-9);
  EXPECT_NEAR(m.pose().translation().y(), expected.y(), 1e-9);
  // ... which is the circle of radius 25 m within (ω dt)²/24 of a step a step: x = R sin(0.4),
  // y = R (1 − cos(0.4)), yaw 0.4.
  EXPECT_NEAR(m.pose().translation().x(), 25.0 * std::sin(0.4), 10 * 0.04 * 0.04 / 24.0);
  EXPECT_NEAR(m.pose().translation().y(), 25.0 * (1.0 - std::cos(0.4)), 10 * 0.04 * 0.04 / 24.0);
  EXPECT_NEAR(Eigen::AngleAxisd(m.pose().linear()).angle(), 0.4, 1e-12);
  EXPECT_NEAR(m.twist()(3), 10.0, 1e-12);
  // The uncertainty grew: the twist's by the process noise, the pose's through it.
  EXPECT_GT(m.twistCovariance()(3, 3), 1e-4);
  EXPECT_GT(m.poseCovariance()(4, 4), 0.0);
}

TEST(MotionModel, AngularVelocityRevertsToZero) {
  MotionModel m;
  Vector6d twist;
  twist << 0.0, 0.0, 0.4, 10.0, 0.0, 0.0;
  m.reset(Eigen::Isometry3d::Identity(), Matrix6d::Zero(), twist, Matrix6d::Identity() * 1e-4);
  ProcessNoise q;
  q.angular_velocity_time = 2.0;
  m.predict(1.0, q);
  EXPECT_NEAR(m.twist()(2), 0.4 * std::exp(-0.5), 1e-12);
}

TEST(MotionModel, PoseUpdateIsTheKalmanUpdate) {
  // Prior pose covariance σ² = 4 cm² along x, measurement 1 cm² along x at +3 cm: the posterior
  // is 4/5 of the way, variance 4·1/5, and the squared Mahalanobis distance 3²/5.
  MotionModel m;
  Matrix6d P = Matrix6d::Identity() * 1e-6;
  P(3, 3) = 4e-4;
  m.reset(Eigen::Isometry3d::Identity(), P, Vector6d::Zero(), Matrix6d::Identity() * 1e-6);
  Matrix6d R = Matrix6d::Identity() * 1e-6;
  R(3, 3) = 1e-4;
  Eigen::Isometry3d z = Eigen::Isometry3d::Identity();
  z.translation().x() = 0.03;
  EXPECT_NEAR(m.poseMahalanobis(z, R), 0.03 * 0.03 / 5e-4, 1e-9);
  EXPECT_NEAR(m.updatePose(z, R), 0.03 * 0.03 / 5e-4, 1e-9);
  EXPECT_NEAR(m.pose().translation().x(), 0.03 * 0.8, 1e-12);
  EXPECT_NEAR(m.poseCovariance()(3, 3), 4e-4 * 1e-4 / 5e-4, 1e-12);
  // Anchoring drops the pose's uncertainty and its correlations, keeps the twist's.
  m.anchorPose();
  EXPECT_EQ(m.poseCovariance().norm(), 0.0);
  EXPECT_EQ((m.covariance().topRightCorner<6, 9>().norm()), 0.0);
  EXPECT_NEAR(m.twistCovariance()(0, 0), 1e-6, 1e-15);
}

TEST(MotionModel, TakesPoseAndAngularVelocityFromTheOtherUpdate) {
  // One prediction updated twice, with a wide and a tight covariance: the combination has the
  // tight update's pose, angular velocity and their covariance block (states 0-8), the wide
  // update's linear velocity, acceleration and theirs (9-14), and no correlation between the two.
  MotionModel a;
  Vector6d twist;
  twist << 0.0, 0.0, 0.2, 10.0, 0.0, 0.0;
  a.reset(Eigen::Isometry3d::Identity(), Matrix6d::Zero(), twist, Matrix6d::Identity() * 0.01);
  ProcessNoise q;
  q.acceleration = q.lateral_acceleration = q.angular_acceleration = 0.5;
  a.predict(0.1, q);
  MotionModel b = a;
  Eigen::Isometry3d z = a.pose();
  z.translation() += Eigen::Vector3d(0.02, -0.01, 0.003);
  z.linear() = expSO3(Eigen::Vector3d(0.001, -0.002, 0.004)) * z.linear();
  a.updatePose(z, Matrix6d::Identity() * 1e-2);  // wide
  b.updatePose(z, Matrix6d::Identity() * 1e-6);  // tight
  MotionModel c = a;
  c.takePoseAndAngularVelocity(b);
  EXPECT_TRUE(c.pose().isApprox(b.pose(), 1e-15));
  EXPECT_EQ(c.twist().head<3>(), b.twist().head<3>());
  EXPECT_EQ(c.twist().tail<3>(), a.twist().tail<3>());
  EXPECT_EQ(c.acceleration(), a.acceleration());
  EXPECT_EQ((c.covariance().topLeftCorner<9, 9>()), (b.covariance().topLeftCorner<9, 9>()));
  EXPECT_EQ((c.covariance().bottomRightCorner<6, 6>()), (a.covariance().bottomRightCorner<6, 6>()));
  EXPECT_EQ((c.covariance().topRightCorner<9, 6>().norm()), 0.0);
  EXPECT_EQ((c.covariance().bottomLeftCorner<6, 9>().norm()), 0.0);
  // The two updates differ where it matters: the tight one moved the pose nearly all the way.
  EXPECT_NEAR(b.pose().translation().x(), z.translation().x(), 1e-4);
  EXPECT_GT((a.pose().translation() - z.translation()).norm(), 1e-3);
}

TEST(MotionModel, FrameChangeMovesThePoseAndRotatesItsCovariance) {
  MotionModel m;
  Eigen::Isometry3d pose = Eigen::Isometry3d::Identity();
  pose.linear() = expSO3(Eigen::Vector3d(0.1, -0.2, 0.3));
  pose.translation() = Eigen::Vector3d(1.0, 2.0, 3.0);
  Vector6d twist;
  twist << 0.01, 0.02, 0.3, 9.0, 0.1, -0.05;
  Matrix6d pose_cov = Matrix6d::Identity() * 1e-4, twist_cov = Matrix6d::Identity() * 0.01;
  pose_cov(0, 4) = pose_cov(4, 0) = 3e-5;
  m.reset(pose, pose_cov, twist, twist_cov);
  m.predict(0.1, ProcessNoise());  // cross terms between the pose and the twist
  const MotionModel before = m;
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(0.7, Eigen::Vector3d::UnitZ()).toRotationMatrix();
  T.translation() = Eigen::Vector3d(-4.0, 5.0, 0.5);
  m.transformFrame(T);
  EXPECT_TRUE(m.pose().isApprox(T * before.pose(), 1e-15));
  EXPECT_EQ(m.twist(), before.twist());
  EXPECT_EQ(m.acceleration(), before.acceleration());
  // δθ and δp are grid-frame vectors: both rotate with the frame, the body-frame rest does not.
  MatrixS J = MatrixS::Identity();
  J.topLeftCorner<3, 3>() = J.block<3, 3>(3, 3) = T.linear();
  EXPECT_TRUE(m.covariance().isApprox(J * before.covariance() * J.transpose(), 1e-15));
  EXPECT_TRUE(m.twistCovariance().isApprox(before.twistCovariance(), 1e-15));
}

TEST(MotionModel, TwistUpdateMeasuresOnlyTheFiniteComponents) {
  MotionModel m;
  Vector6d twist;
  twist << 0.0, 0.0, 0.0, 10.0, 1.0, 0.0;
  m.reset(Eigen::Isometry3d::Identity(), Matrix6d::Zero(), twist, Matrix6d::Identity());
  Matrix6d cov = Matrix6d::Zero();
  const double inf = std::numeric_limits<double>::infinity();
  cov.diagonal() << inf, inf, inf, inf, 1.0, inf;  // v_y = 0 ± 1
  m.updateTwist(Vector6d::Zero(), cov);
  EXPECT_NEAR(m.twist()(4), 0.5, 1e-12);   // halfway: equal variances
  EXPECT_NEAR(m.twist()(3), 10.0, 1e-12);  // not measured
  EXPECT_NEAR(m.twistCovariance()(4, 4), 0.5, 1e-12);
  EXPECT_NEAR(m.twistCovariance()(3, 3), 1.0, 1e-12);
}

TEST(MotionModel, AlignmentCovarianceFollowsTheInformation) {
  // H/N diagonal: a direction of curvature λ gets σ²/(nλ) + b²/λ² (ξ units; rotations / L²).
  Matrix6d H = Matrix6d::Zero();
  H.diagonal() << 0.5, 0.5, 0.2, 0.8, 0.02, 0.9;
  const double sigma = 0.02, n = 100.0, b = 0.001, L = 10.0;
  const Matrix6d C = alignmentCovariance(H, sigma, n, b, L);
  for (int i = 0; i < 6; ++i) {
    const double l = H(i, i);
    const double expected = (sigma * sigma / (n * l) + b * b / (l * l)) / (i < 3 ? L * L : 1.0);
    EXPECT_NEAR(C(i, i), expected, 1e-12 * expected) << i;
  }
  EXPECT_NEAR(C(3, 4), 0.0, 1e-15);
  // A direction no point constrains is left to the prediction: a variance far beyond any motion.
  H(4, 4) = 0.0;
  EXPECT_GT(alignmentCovariance(H, sigma, n, b, L)(4, 4), 1e6);
}

TEST(MotionModel, MeasuredAlignmentCovarianceIsTheSandwich) {
  const double L = 10.0;
  Vector6d to_state;  // ξ = (ω·L, τ) → (ω, τ)
  to_state << 1.0 / L, 1.0 / L, 1.0 / L, 1.0, 1.0, 1.0;
  const Eigen::DiagonalMatrix<double, 6> D(to_state);
  // A dense H and S (symmetric positive definite).
  Matrix6d M1, M2;
  for (int r = 0; r < 6; ++r)
    for (int c = 0; c < 6; ++c) {
      M1(r, c) = std::sin(1.0 + 3.0 * r + 7.0 * c);
      M2(r, c) = std::cos(2.0 + 5.0 * r + c);
    }
  const Matrix6d H = 0.1 * M1 * M1.transpose() + 0.05 * Matrix6d::Identity();
  const Matrix6d S = 1e-6 * (M2 * M2.transpose());
  const double k = 3.0, b = 2e-4;
  // Without gravity: D H⁻¹ (k S + b² I) H⁻¹ D.
  const Matrix6d Hi = H.inverse();
  const Matrix6d expected = D * (Hi * (k * S + b * b * Matrix6d::Identity()) * Hi) * D;
  const Matrix6d C = measuredAlignmentCovariance(H, S, k, b, 0.0, 0.01, L);
  EXPECT_LT((C - expected).norm(), 1e-9 * expected.norm());
  // With the regularizer: A = (H + G)⁻¹, G = λ/(2L²) on the tilt axes, its noise σ_g (per tilt
  // axis, radians) in the meat.
  const double lambda = 10.0, sg = 0.001, g = lambda / (2.0 * L * L);
  Matrix6d G = Matrix6d::Zero();
  G(0, 0) = G(1, 1) = g;
  Matrix6d Sg = Matrix6d::Zero();
  Sg(0, 0) = Sg(1, 1) = sg * sg * L * L;  // σ_g in ξ
  const Matrix6d A = (H + G).inverse();
  const Matrix6d expected_g = D * (A * (k * S + b * b * Matrix6d::Identity() + G * Sg * G) * A) * D;
  const Matrix6d Cg = measuredAlignmentCovariance(H, S, k, b, lambda, sg, L);
  EXPECT_LT((Cg - expected_g).norm(), 1e-9 * expected_g.norm());
  // Points of equal independent noise (S = σ²·H/n): the classic σ²/n·H⁻¹ of alignmentCovariance.
  const double sigma = 0.02, n = 100.0;
  const Matrix6d classic = alignmentCovariance(H, sigma, n, 0.0, L);
  const Matrix6d sandwich =
      measuredAlignmentCovariance(H, sigma * sigma / n * H, 1.0, 0.0, 0.0, 0.0, L);
  EXPECT_LT((sandwich - classic).norm(), 1e-9 * classic.norm());
  // A regularizer far stronger than the geometry: the tilt is the gravity direction's, σ_g.
  const Matrix6d Cs = measuredAlignmentCovariance(H, S, k, b, 1e9, sg, L);
  EXPECT_NEAR(std::sqrt(Cs(0, 0)), sg, 1e-6 * sg);
  EXPECT_NEAR(std::sqrt(Cs(1, 1)), sg, 1e-6 * sg);
}

TEST(TrackerParams, Validation) {
  EXPECT_EQ(validate(TrackerParams()), "");
  TrackerParams p;
  p.min_inlier_fraction = 1.5;
  EXPECT_NE(validate(p).find("min_inlier_fraction"), std::string::npos);
  p = TrackerParams();
  p.innovation_gate = 0.0;
  EXPECT_NE(validate(p).find("innovation_gate"), std::string::npos);
  p = TrackerParams();
  p.max_consecutive_failures = 0;
  EXPECT_NE(validate(p).find("max_consecutive_failures"), std::string::npos);
  p = TrackerParams();
  p.acceleration_noise = -1.0;
  EXPECT_NE(validate(p).find("acceleration_noise"), std::string::npos);
}

// ---- the tracker on a drive ----

TEST_F(Drive, TracksTheDriveStartingLevel) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  const Eigen::Isometry3d G = gridFromWorld();
  Matrix6d previous_cov = Matrix6d::Zero();
  for (std::size_t k = 0; k < sweeps_.size(); ++k) {
    const SweepResult r = tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
    ASSERT_EQ(r.status, k == 0 ? SweepResult::Status::kStarted : SweepResult::Status::kAligned)
        << k << ": " << r.message;
    const Eigen::Isometry3d expected = G * truth_[k];
    // From the second sweep on (a start at 10 m/s): within 5 cm and 0.1°.
    EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, expected)) << k;
    EXPECT_GT(r.inserted, 50000u);
    // The step's covariance is what the step adds to the pose's (exactly), and a covariance.
    if (k > 0) {
      EXPECT_EQ(r.pose_covariance, previous_cov + r.step_covariance) << k;
      EXPECT_TRUE(r.step_covariance.isApprox(r.step_covariance.transpose())) << k;
      EXPECT_GT(Eigen::SelfAdjointEigenSolver<Matrix6d>(r.step_covariance).eigenvalues().minCoeff(),
                0.0)
          << k;
    }
    previous_cov = r.pose_covariance;
  }
  // The grid's z is the gravity reference's: the last pose's tilt matches it.
  EXPECT_LT(std::acos((tracker.lastPose().linear() * upInCloud(truth_.back())).z()), 0.05 * kDeg);
  EXPECT_EQ(tracker.sweepsAligned(), sweeps_.size() - 1);
  // The twist is the vehicle's: 10 m/s along its x axis.
  EXPECT_NEAR(tracker.motion().twist()(3), 10.0, 0.2);
}

TEST_F(Drive, GravityNoiseIsLearnedForThePublishedCovariance) {
  // The gravity direction tilted by white noise of 0.2° per axis, ten times what gravity_sigma
  // says: the published covariance takes the noise as seen (σ_g² plus the geometry's own tilt
  // variance) once ten sweeps have shown it. With the exact gravity it stays near the parameter.
  std::mt19937 rng(5);
  std::normal_distribution<double> n01(0.0, 1.0);
  Tracker noisy{GridParams(), AlignerParams(), TrackerParams()}, exact = noisy;
  const double sigma = 0.2 * kDeg;
  for (std::size_t k = 0; k < sweeps_.size(); ++k) {
    const Eigen::Vector3d up = upInCloud(truth_[k]);
    const Eigen::Vector3d tilted = Eigen::AngleAxisd(sigma * n01(rng), Eigen::Vector3d::UnitX()) *
                                   Eigen::AngleAxisd(sigma * n01(rng), Eigen::Vector3d::UnitY()) *
                                   up;
    EXPECT_NE(noisy.process(sweeps_[k], 0.1 * k, tilted).status, SweepResult::Status::kRejected)
        << k;
    exact.process(sweeps_[k], 0.1 * k, up);
  }
  std::printf("gravity sigma as seen: noisy %.4f deg, exact %.4f deg\n",
              noisy.gravitySigma() / kDeg, exact.gravitySigma() / kDeg);
  EXPECT_GT(noisy.gravitySigma(), 0.1 * kDeg);
  EXPECT_LT(noisy.gravitySigma(), 0.4 * kDeg);
  EXPECT_GE(exact.gravitySigma(), TrackerParams().gravity_sigma);
  EXPECT_LT(exact.gravitySigma(), 0.05 * kDeg);
}

TEST(ColdStart, AtTwentyMetresASecondTheSecondSweepIsRight) {
  // 2 m between the first two sweeps: with one sweep in the map "no motion" is a minimum of the
  // cost (the ground rings of both sweeps fall in the same voxels); the forward-speed hypotheses,
  // chosen by the cost of the sweep's structure, find the motion.
  const sim::Scene scene = sim::makeStructuredScene(1);
  const sim::LidarModel lidar;
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  Eigen::Isometry3d G = Eigen::Isometry3d::Identity();
  auto truth = [](int k) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(-30.0 + 2.0 * k, 0.0, 1.8);
    return T;
  };
  G = truth(0).inverse();
  for (int k = 0; k < 6; ++k) {
    const SweepResult r =
        tracker.process(sim::sweepPoints(sim::simulateSweep(scene, truth(k), lidar, 40 + k)),
                        0.1 * k, Eigen::Vector3d::UnitZ());
    ASSERT_NE(r.status, SweepResult::Status::kRejected) << k << ": " << r.message;
    EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, G * truth(k))) << k;
    if (k == 1) {
      EXPECT_TRUE(r.wide_search);
      EXPECT_GT(r.hypotheses, 5);
    }
  }
  EXPECT_NEAR(tracker.motion().twist()(3), 20.0, 0.3);
}

TEST(ColdStart, WrongStartHypothesesAreDroppedAfterOneSweep) {
  // The same start at 20 m/s, where the search is right: the other hypotheses' first window sweep
  // fits their maps far worse (each map holds a sweep placed at a wrong speed), so they are
  // dropped then instead of being aligned to the window's end. The published poses are the
  // search's, bit for bit, as with one hypothesis.
  const sim::Scene scene = sim::makeStructuredScene(1);
  const sim::LidarModel lidar;
  TrackerParams single;
  single.start_hypotheses = 1;
  Tracker one{GridParams(), AlignerParams(), single};
  Tracker three{GridParams(), AlignerParams(), TrackerParams()};
  std::vector<std::size_t> followed;
  for (int k = 0; k < 6; ++k) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(-30.0 + 2.0 * k, 0.0, 1.8);
    const PointVector points = sim::sweepPoints(sim::simulateSweep(scene, T, lidar, 40 + k));
    const SweepResult a = one.process(points, 0.1 * k, Eigen::Vector3d::UnitZ());
    const SweepResult b = three.process(points, 0.1 * k, Eigen::Vector3d::UnitZ());
    EXPECT_EQ(b.grid_from_cloud.matrix(), a.grid_from_cloud.matrix()) << k;
    EXPECT_FALSE(b.hypothesis_switched) << k;
    followed.push_back(three.hypothesesFollowed());
  }
  std::printf("hypotheses followed by sweep: %zu %zu %zu %zu %zu %zu\n", followed[0], followed[1],
              followed[2], followed[3], followed[4], followed[5]);
  EXPECT_EQ(followed[0], 1u);
  EXPECT_GT(followed[1], 1u);  // the start's alternates exist (the test is not vacuous)
  for (int k = 2; k < 6; ++k) EXPECT_EQ(followed[k], 1u) << k;
  EXPECT_EQ(three.hypothesisSwitches(), 0u);
}

TEST(ColdStart, StartHypothesesKeepTheSpeedTheNextSweepsFit) {
  // The hard-short drive of seed 2 (traffic, vegetation, beam calibration error) at 10 m/s: on
  // its second sweep the search (votes, then the structure's cost, against a one-sweep map) takes
  // ~17.6 m/s. With start_hypotheses the search's other distinct poses are followed too; on the
  // next sweep the 10 m/s hypothesis fits its map best by far and is kept, re-based so that its
  // pose at the last sweep is the one published then: the step published at the switch is its.
  sim::DriveParams p;
  ASSERT_TRUE(sim::namedDrive("hard-short", &p));
  p.seed = 2;
  const sim::Drive d = sim::makeDrive(p);
  TrackerParams single;
  single.start_hypotheses = 1;
  Tracker one{GridParams(), AlignerParams(), single};
  Tracker three{GridParams(), AlignerParams(), TrackerParams()};
  int switched_at = -1;
  std::vector<std::size_t> followed;
  Eigen::Isometry3d G = Eigen::Isometry3d::Identity(), previous = G;
  Matrix6d previous_cov = Matrix6d::Zero();
  const int n = 9;
  for (int k = 0; k < n; ++k) {
    const PointVector points = sim::sweepPoints(sim::simulateDriveSweep(d, k));
    const Eigen::Vector3d up = upInCloud(d.world_from_sensor[k]);
    const SweepResult a = one.process(points, d.stamps[k], up);
    const SweepResult b = three.process(points, d.stamps[k], up);
    ASSERT_NE(b.status, SweepResult::Status::kRejected) << k << ": " << b.message;
    if (k == 0) G = b.grid_from_cloud * d.world_from_sensor[0].inverse();
    // The pose's covariance is the sum of the steps' throughout, the switch included.
    if (k > 0) {
      EXPECT_EQ(b.pose_covariance, previous_cov + b.step_covariance) << k;
    }
    previous_cov = b.pose_covariance;
    if (b.hypothesis_switched) {
      EXPECT_EQ(switched_at, -1) << k;
      switched_at = k;
      EXPECT_NE(b.message.find("start hypothesis switched"), std::string::npos) << b.message;
      // tf continues from the pose published for the last sweep, with this sweep's step already
      // the chosen hypothesis's (checked below), not the followed one's (~1.76 m).
      const double followed_step =
          (a.grid_from_cloud.translation() - previous.translation()).norm();
      EXPECT_GT(followed_step, 1.5);
    }
    if (switched_at < 0) {
      // Until the choice the published pose is the search's, bit for bit; the covariances also
      // hold the hypotheses' spread (~7 m/s, 0.7 m a step).
      EXPECT_EQ(b.grid_from_cloud.matrix(), a.grid_from_cloud.matrix()) << k;
      if (k >= 1) {
        EXPECT_GT(b.step_covariance(3, 3), a.step_covariance(3, 3) + 0.05) << k;
        EXPECT_GT(b.twist_covariance(3, 3), a.twist_covariance(3, 3) + 5.0) << k;
      }
    } else {
      // From it on (its own step included): the steps are the truth's, within 5 cm and 0.1°.
      const Eigen::Isometry3d step = previous.inverse() * b.grid_from_cloud;
      const Eigen::Isometry3d truth = d.world_from_sensor[k - 1].inverse() * d.world_from_sensor[k];
      EXPECT_LT((step.translation() - truth.translation()).norm(), 0.05) << k;
      EXPECT_LT(rotationError(step, truth), 0.1 * kDeg) << k;
    }
    previous = b.grid_from_cloud;
    followed.push_back(three.hypothesesFollowed());
  }
  // All start_hypotheses (5) are followed. On the first window sweep the published ~17.6 m/s one is
  // more than kHypothesisDrop (20 %) behind the 10 m/s one, as three others are: they are dropped,
  // and the choice is made at once.
  EXPECT_EQ(followed[1], static_cast<std::size_t>(TrackerParams().start_hypotheses));
  for (int k = 2; k < n; ++k) EXPECT_EQ(followed[k], 1u) << k;
  const double speed =
      (d.world_from_sensor[n - 1].translation() - d.world_from_sensor[n - 2].translation()).norm() /
      (d.stamps[n - 1] - d.stamps[n - 2]);
  std::printf("truth %.2f m/s; the search alone %.2f m/s; with the hypotheses %.2f m/s\n", speed,
              one.motion().twist()(3), three.motion().twist()(3));
  // The case this test is about: the search alone is wrong here (if it no longer is, this drive
  // does not test the hypotheses: choose another).
  ASSERT_GT(std::abs(one.motion().twist()(3) - speed), 3.0);
  EXPECT_EQ(switched_at, 2);
  EXPECT_NEAR(three.motion().twist()(3), speed, 0.3);
  EXPECT_EQ(three.hypothesisSwitches(), 1u);
}

TEST_F(Drive, TeleportedSweepIsRejectedAndTheMapIsUnchanged) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  for (int k = 0; k < 4; ++k) tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  const VoxelGrid before = tracker.grid();
  // A sweep taken 20 m to the side and turned 30°: nothing of it fits where it is predicted.
  Eigen::Isometry3d far = truth_[4];
  far.translation() += Eigen::Vector3d(0.0, 20.0, 0.0);
  far.linear() =
      Eigen::AngleAxisd(30 * kDeg, Eigen::Vector3d::UnitZ()).toRotationMatrix() * far.linear();
  const SweepResult bad = tracker.process(sweepAt(far, 99), 0.4, upInCloud(far));
  EXPECT_EQ(bad.status, SweepResult::Status::kRejected) << bad.message;
  EXPECT_EQ(bad.inserted, 0u);
  EXPECT_TRUE(sameGrid(before, tracker.grid()));
  EXPECT_EQ(tracker.sweepsRejected(), 1u);
  // Dead reckoning: the published pose is the prediction.
  EXPECT_TRUE(bad.grid_from_cloud.isApprox(bad.prediction, 1e-12));
  const Eigen::Isometry3d G = gridFromWorld();
  for (int k = 5; k < 8; ++k) {
    const SweepResult r = tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
    EXPECT_EQ(r.status, SweepResult::Status::kAligned) << k << ": " << r.message;
    EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, G * truth_[k])) << k;
  }
}

TEST_F(Drive, DegenerateSweepsAreSkippedOrRejected) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  const float nan = std::numeric_limits<float>::quiet_NaN();
  EXPECT_EQ(tracker.process(PointVector(), 0.0).status, SweepResult::Status::kSkipped);
  EXPECT_EQ(tracker.process(PointVector(50, Eigen::Vector3f(nan, 0, 0)), 0.0).status,
            SweepResult::Status::kSkipped);
  EXPECT_FALSE(tracker.started());
  const SweepResult bad_stamp =
      tracker.process(sweeps_[0], std::numeric_limits<double>::quiet_NaN());
  EXPECT_EQ(bad_stamp.status, SweepResult::Status::kSkipped);
  EXPECT_EQ(bad_stamp.skip, SweepResult::Skip::kNonFiniteStamp);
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
  EXPECT_EQ(r.skip, SweepResult::Skip::kDuplicateStamp);
  EXPECT_FALSE(r.reset);
  EXPECT_TRUE(sameGrid(before, tracker.grid()));
  const SweepResult next = tracker.process(sweeps_[3], 0.3, upInCloud(truth_[3]));
  EXPECT_EQ(next.status, SweepResult::Status::kAligned) << next.message;
  EXPECT_TRUE(within3cmAnd0p1Deg(next.grid_from_cloud, gridFromWorld() * truth_[3]));
}

// One sweep stamped an hour late, then one stamped 0: each is skipped and counted, the map is
// not touched, nothing is reset, and the next good sweep is aligned where the vehicle is.
TEST_F(Drive, SingleAbsurdStampsAreSkippedWithoutTouchingTheMap) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  for (int k = 0; k < 4; ++k) tracker.process(sweeps_[k], 100.0 + 0.1 * k, upInCloud(truth_[k]));
  const VoxelGrid before = tracker.grid();
  const SweepResult late = tracker.process(sweeps_[4], 100.4 + 3600.0, upInCloud(truth_[4]));
  EXPECT_EQ(late.status, SweepResult::Status::kSkipped);
  EXPECT_EQ(late.skip, SweepResult::Skip::kStampJump) << late.message;
  EXPECT_TRUE(sameGrid(before, tracker.grid()));
  const SweepResult zero = tracker.process(sweeps_[5], 0.0, upInCloud(truth_[5]));
  EXPECT_EQ(zero.status, SweepResult::Status::kSkipped);
  EXPECT_EQ(zero.skip, SweepResult::Skip::kEarlierStamp) << zero.message;
  EXPECT_TRUE(sameGrid(before, tracker.grid()));
  const SweepResult next = tracker.process(sweeps_[6], 100.6, upInCloud(truth_[6]));
  ASSERT_EQ(next.status, SweepResult::Status::kAligned) << next.message;
  EXPECT_TRUE(within3cmAnd0p1Deg(next.grid_from_cloud, gridFromWorld() * truth_[6]));
  EXPECT_EQ(tracker.resets(), 0u);
}

// A bag looping: sweeps stamped before the last one, following each other. The first two are
// skipped; the third restarts: a new grid, at the pose where the vehicle was (no jump of the
// published pose; the motion is unknown again).
TEST_F(Drive, SustainedEarlierStampsRestartWithoutAJump) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  for (int k = 0; k < 6; ++k) tracker.process(sweeps_[k], 100.0 + 0.1 * k, upInCloud(truth_[k]));
  const Eigen::Isometry3d last = tracker.lastPose();
  for (int j = 0; j < 2; ++j) {
    const SweepResult r = tracker.process(sweeps_[j], 50.0 + 0.1 * j, upInCloud(truth_[j]));
    EXPECT_EQ(r.skip, SweepResult::Skip::kEarlierStamp) << j;
  }
  const SweepResult r = tracker.process(sweeps_[2], 50.2, upInCloud(truth_[2]));
  EXPECT_TRUE(r.restarted);
  EXPECT_TRUE(r.reset);
  EXPECT_EQ(r.status, SweepResult::Status::kStarted);
  EXPECT_TRUE(r.grid_from_cloud.isApprox(last, 1e-9));
  EXPECT_EQ(tracker.resets(), 1u);
}

// A real 2.5 s dropout: the first sweep after it is held until the next one confirms the new
// time line, which is then predicted over the whole gap and aligned on the same grid.
TEST_F(Drive, ConfirmedForwardGapIsBridgedOnTheSameGrid) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  const Eigen::Isometry3d G = gridFromWorld();
  for (int k = 0; k < 3; ++k) tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  // 25 m later at 10 m/s: the street's end is beyond the fixture's sweeps, use k = 8..9 at 0.8 s
  // gaps instead (a gap > max_stamp_gap would need 1 s + of street).
  TrackerParams p;
  p.max_stamp_gap = 0.4;
  Tracker t2{GridParams(), AlignerParams(), p};
  for (int k = 0; k < 3; ++k) t2.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  const SweepResult held = t2.process(sweeps_[8], 0.8, upInCloud(truth_[8]));
  EXPECT_EQ(held.skip, SweepResult::Skip::kStampJump) << held.message;
  const SweepResult r = t2.process(sweeps_[9], 0.9, upInCloud(truth_[9]));
  ASSERT_EQ(r.status, SweepResult::Status::kAligned) << r.message;
  EXPECT_NEAR(r.time_gap, 0.7, 1e-9);
  EXPECT_FALSE(r.reset);
  EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, G * truth_[9]));
  EXPECT_EQ(t2.resets(), 0u);
}

// A gap made by sweeps the caller dropped (the nodelet's mailbox under overload) is no stamp jump:
// the first sweep after it is aligned, predicted over the gap. A dropped stamp beyond the sweep's
// explains nothing.
TEST_F(Drive, GapOfDroppedSweepsIsPredictedOver) {
  TrackerParams p;
  p.max_stamp_gap = 0.4;
  Tracker t{GridParams(), AlignerParams(), p};
  const Eigen::Isometry3d G = gridFromWorld();
  for (int k = 0; k < 3; ++k) t.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  t.noteDropped(1e6);  // an absurd stamp, dropped
  const SweepResult held = t.process(sweeps_[8], 0.8, upInCloud(truth_[8]));
  EXPECT_EQ(held.skip, SweepResult::Skip::kStampJump) << held.message;
  Tracker u{GridParams(), AlignerParams(), p};
  for (int k = 0; k < 3; ++k) u.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  for (int k = 3; k < 8; ++k) u.noteDropped(0.1 * k);
  const SweepResult r = u.process(sweeps_[8], 0.8, upInCloud(truth_[8]));
  ASSERT_EQ(r.status, SweepResult::Status::kAligned) << r.message;
  EXPECT_NEAR(r.time_gap, 0.6, 1e-9);
  EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, G * truth_[8]));
  EXPECT_EQ(u.resets(), 0u);
}

// A sensor mounted upside down (its z along the world's −z, u ≈ −ẑ): the grid still starts
// level (levellingRotation's antiparallel case) and the drive is tracked.
TEST_F(Drive, UpsideDownSensorTracksLevel) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  const Eigen::Isometry3d flip(Eigen::AngleAxisd(M_PI, Eigen::Vector3d::UnitX()));
  std::vector<Eigen::Isometry3d> truth;
  for (int k = 0; k < 6; ++k) truth.push_back(streetDrivePose(k) * flip);
  ASSERT_LT(upInCloud(truth[0]).z(), -0.99);
  Eigen::Isometry3d G = Eigen::Isometry3d::Identity();
  G.linear() = levellingRotation(upInCloud(truth[0])).toRotationMatrix();
  G = G * truth[0].inverse();
  for (std::size_t k = 0; k < truth.size(); ++k) {
    const SweepResult r = tracker.process(sweepAt(truth[k], 40 + static_cast<std::uint32_t>(k)),
                                          0.1 * k, upInCloud(truth[k]));
    ASSERT_EQ(r.status, k == 0 ? SweepResult::Status::kStarted : SweepResult::Status::kAligned)
        << k << ": " << r.message;
    EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, G * truth[k])) << k;
    // The grid's z is up: the cloud's up maps to +z.
    EXPECT_GT((r.grid_from_cloud.linear() * upInCloud(truth[k])).z(), std::cos(0.05 * kDeg)) << k;
  }
}

// A saved map resumed ten minutes later with the vehicle 3 m further on (it was moved while the
// node was down): the wide search around the saved pose relocalizes it on the same grid.
TEST_F(Drive, ResumedMapRelocalizesAVehicleThatMoved) {
  Tracker first{GridParams(), AlignerParams(), TrackerParams()};
  for (int k = 0; k <= 5; ++k) first.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  ASSERT_EQ(first.sweepsAligned(), 5u);
  VoxelGrid saved = first.grid();
  Tracker resumed{GridParams(), AlignerParams(), TrackerParams()};
  resumed.resume(std::move(saved), first.lastPose());
  const Eigen::Isometry3d G = gridFromWorld();
  const SweepResult r = resumed.process(sweeps_[8], 600.0, upInCloud(truth_[8]));
  ASSERT_EQ(r.status, SweepResult::Status::kAligned) << r.message;
  EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, G * truth_[8]));
  EXPECT_FALSE(r.reset);
  const SweepResult next = resumed.process(sweeps_[9], 600.1, upInCloud(truth_[9]));
  ASSERT_EQ(next.status, SweepResult::Status::kAligned) << next.message;
  EXPECT_TRUE(within3cmAnd0p1Deg(next.grid_from_cloud, G * truth_[9]));
  EXPECT_EQ(resumed.resets(), 0u);
}

// A gravity reference flipped upside down (a wrong tf) is refused and the sweep aligned without
// it; the tilt stays right.
TEST_F(Drive, FlippedGravityIsRefused) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  const Eigen::Isometry3d G = gridFromWorld();
  for (int k = 0; k < 4; ++k) tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  for (int k = 4; k < 8; ++k) {
    const SweepResult r = tracker.process(sweeps_[k], 0.1 * k, -upInCloud(truth_[k]));
    EXPECT_TRUE(r.gravity_refused) << k;
    EXPECT_FALSE(r.alignment.regularized) << k;
    ASSERT_EQ(r.status, SweepResult::Status::kAligned) << k << ": " << r.message;
    EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, G * truth_[k])) << k;
  }
}

// After max_consecutive_failures rejected sweeps the grid is rebuilt where the vehicle is by dead
// reckoning: the published pose does not jump.
TEST_F(Drive, ResetAfterFailuresKeepsThePoseContinuous) {
  TrackerParams p;
  p.max_consecutive_failures = 3;
  Tracker tracker{GridParams(), AlignerParams(), p};
  for (int k = 0; k < 4; ++k) tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
  Eigen::Isometry3d previous = tracker.lastPose();
  for (int j = 0; j < 3; ++j) {  // sweeps from elsewhere: rejected
    Eigen::Isometry3d far = truth_[4 + j];
    far.translation() += Eigen::Vector3d(0.0, 25.0, 0.0);
    far.linear() =
        Eigen::AngleAxisd(40 * kDeg, Eigen::Vector3d::UnitZ()).toRotationMatrix() * far.linear();
    const SweepResult r = tracker.process(sweepAt(far, 200 + j), 0.4 + 0.1 * j, upInCloud(far));
    EXPECT_EQ(r.status, SweepResult::Status::kRejected) << j;
    EXPECT_EQ(r.reset, j == 2) << j;
    // Dead reckoning at ~10 m/s: the published pose moves about 1 m a sweep, no teleport.
    EXPECT_NEAR((r.grid_from_cloud.translation() - previous.translation()).norm(), 1.0, 0.2);
    previous = r.grid_from_cloud;
  }
  EXPECT_EQ(tracker.resets(), 1u);
  EXPECT_FALSE(tracker.started());
  // The new grid starts at the dead-reckoned pose of its first sweep.
  const SweepResult s = tracker.process(sweeps_[7], 0.7, upInCloud(truth_[7]));
  EXPECT_EQ(s.status, SweepResult::Status::kStarted);
  EXPECT_NEAR((s.grid_from_cloud.translation() - previous.translation()).norm(), 1.0, 0.2);
}

// An odometry hint with a 0.5 m error a sweep (a GNSS-like position difference) is a measurement,
// not the answer: where the geometry is strong the geometry wins.
TEST_F(Drive, NoisyHintIsNotAdopted) {
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  const Eigen::Isometry3d G = gridFromWorld();
  for (std::size_t k = 0; k < sweeps_.size(); ++k) {
    std::optional<Eigen::Isometry3d> hint;
    if (k > 0) {
      Eigen::Isometry3d d = truth_[k - 1].inverse() * truth_[k];
      d.translation() += Eigen::Vector3d(k % 2 ? 0.5 : -0.5, 0.3, 0.0);
      hint = d;
    }
    const SweepResult r = tracker.process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]), hint);
    ASSERT_NE(r.status, SweepResult::Status::kRejected) << k << ": " << r.message;
    EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, G * truth_[k])) << k;
  }
}

// An INS-like hint whose heading increments are noisy (white, 0.05° a sweep: within its
// parameters) on a straight drive out of a street into bare ground, with a 30 m sensor: once the
// street is out of range no point constrains the heading. The prediction has been seen to be far
// surer than its process noise says (the vehicle drives straight on): the hint is weighed against
// that, and its heading noise does not become the trajectory's. Weighed by the filter's
// covariances alone, the heading follows the hint's random walk (measured: 0.301° of its 0.307°;
// weighed 0.019°; over hint seeds 1–5 weighed 0.02–0.08°, 4–48 % of the hint's walk, and the
// covariances alone 99 %).
TEST(OpenGround, HintHeadingNoiseIsNotAdoptedWhereTheHeadingIsUnseen) {
  sim::Scene scene;
  scene.setFlatGround(0.0);
  for (int i = 0; i < 8; ++i) {
    const double x = -20.0 + 7.0 * i;
    scene.addBox(
        {Eigen::Vector3d(x, 9.0 + (i % 3), 4.0), Eigen::Vector3d(2.5, 1.5, 4.0), 0.1 * (i % 4)});
    scene.addBox({Eigen::Vector3d(x + 3.0, -10.0 - (i % 2), 3.0), Eigen::Vector3d(2.0, 2.0, 3.0),
                  -0.15 * (i % 3)});
  }
  scene.buildIndex();
  sim::LidarModel lidar;
  lidar.max_range = 30.0;
  auto truth = [](int k) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(1.0 * k, 0.0, 1.8);
    return T;
  };
  // The street's last wall ends at x = 36.5: from sweep 67 on nothing but ground is in range.
  const int settled = 70, sweeps = 100;
  std::mt19937 rng(1);
  std::normal_distribution<double> g(0.0, 1.0);
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  double hint_heading = 0.0, max_hint_heading = 0.0;  // the hint's own, since `settled`
  double heading_at_settled = 0.0, max_change = 0.0;
  for (int k = 0; k < sweeps; ++k) {
    const PointVector pts = sim::sweepPoints(
        sim::simulateSweep(scene, truth(k), lidar, 900 + static_cast<unsigned>(k)));
    std::optional<Eigen::Isometry3d> hint;
    if (k > 0) {
      const double yaw = 0.05 * kDeg * g(rng);
      Eigen::Isometry3d d = truth(k - 1).inverse() * truth(k);
      d.linear() = Eigen::AngleAxisd(yaw, Eigen::Vector3d::UnitZ()).toRotationMatrix();
      d.translation() += 0.01 * Eigen::Vector3d(g(rng), g(rng), 0.0);
      hint = d;
      if (k > settled) hint_heading += yaw;
      max_hint_heading = std::max(max_hint_heading, std::abs(hint_heading));
    }
    const SweepResult r = tracker.process(pts, 0.1 * k, Eigen::Vector3d::UnitZ(), hint);
    ASSERT_EQ(r.status, k == 0 ? SweepResult::Status::kStarted : SweepResult::Status::kAligned)
        << k << ": " << r.message;
    const Eigen::Matrix3d e = truth(k).linear().transpose() * r.grid_from_cloud.linear();
    const double heading = std::atan2(e(1, 0), e(0, 0));
    if (k == settled) heading_at_settled = heading;
    if (k > settled) max_change = std::max(max_change, std::abs(heading - heading_at_settled));
  }
  std::printf("open ground: heading change since sweep %d max %.3f deg; the hint's own %.3f deg\n",
              settled, max_change / kDeg, max_hint_heading / kDeg);
  ASSERT_GT(max_hint_heading, 0.2 * kDeg);  // the seed gives a hint worth refusing
  EXPECT_LT(max_change, 0.5 * max_hint_heading);
  EXPECT_LT(max_change, 0.1 * kDeg);
}

// A turn begun from a straight: the yaw rate jumps from 0 to 0.3 rad/s, 1.7° a sweep more than the
// prediction expects; every sweep is still aligned (no rejection, no dead reckoning).
TEST(Maneuver, TurnBegunFromAStraightIsFollowed) {
  const sim::Scene scene = sim::makeStructuredScene(1);
  const sim::LidarModel lidar;
  auto truth = [](int k) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    if (k <= 5) {
      T.translation() = Eigen::Vector3d(-20.0 + k, 0.0, 1.8);
      return T;
    }
    const double t = 0.1 * (k - 5), w = 0.3, v = 10.0;
    T.translation() =
        Eigen::Vector3d(-15.0 + v / w * std::sin(w * t), v / w * (1.0 - std::cos(w * t)), 1.8);
    T.linear() = Eigen::AngleAxisd(w * t, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    return T;
  };
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  const Eigen::Isometry3d G = truth(0).inverse();
  for (int k = 0; k < 12; ++k) {
    const SweepResult r =
        tracker.process(sim::sweepPoints(sim::simulateSweep(scene, truth(k), lidar, 70 + k)),
                        0.1 * k, Eigen::Vector3d::UnitZ());
    ASSERT_NE(r.status, SweepResult::Status::kRejected) << k << ": " << r.message;
    EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, G * truth(k))) << k;
  }
}

// A straight tunnel: floor, two walls and a ceiling, featureless along x. Translation along the
// tunnel is unobservable; the motion model carries it (the odometry's error, 3 % over-reported
// distance, is not made worse), while the constrained directions stay accurate.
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
  const double scale_error = 0.03;
  Tracker tracker{GridParams(), AlignerParams(), TrackerParams()};
  int weak_sweeps = 0;
  double max_lateral = 0.0, max_along_excess = 0.0;
  Eigen::Isometry3d odo_pose = Eigen::Isometry3d::Identity();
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
    const Eigen::Isometry3d expected = truth(0).inverse() * truth(k);
    const Eigen::Vector3d e = r.grid_from_cloud.translation() - expected.translation();
    const double odo_err = std::abs(odo_pose.translation().x() - expected.translation().x());
    max_lateral = std::max(max_lateral, std::hypot(e.y(), e.z()));
    max_along_excess = std::max(max_along_excess, std::abs(e.x()) - odo_err);
    // The weakest direction is the translation along the tunnel, taken from the prediction.
    bool along = false;
    for (const Vector6d& v : r.weak_directions) along = along || std::abs(v(3)) > 0.9;
    if (along) ++weak_sweeps;
  }
  std::printf(
      "tunnel: %d of %d sweeps carried along the tunnel by the prediction; along-tunnel error "
      "minus the odometry's: max %.3f m; lateral/vertical error max %.3f m\n",
      weak_sweeps, sweeps - 1, max_along_excess, max_lateral);
  EXPECT_GE(weak_sweeps, sweeps - 3);
  EXPECT_LT(max_along_excess, 0.05);
  EXPECT_LT(max_lateral, 0.03);
}

// GridParams::free_space_hold_sweeps in the tracker: a car that appears beside the sensor, where
// the sweeps before saw through to the street's buildings, and keeps pace with it, is held out of
// the map, and its points (and its column's) are not aligned from the sweep after it appeared
// (SweepResult::moved_in); without the hold every point is aligned. Either way the drive is
// tracked. (A car, not a van: a van 2 m away is 30 % of the sweep, and its first sweep, all of it
// new, falls just at the inlier-fraction gate.)
TEST_F(Drive, WhatMovesInBesideTheSensorIsNotAligned) {
  for (const int hold : {30, 0}) {
    SCOPED_TRACE("hold " + std::to_string(hold));
    GridParams gp;
    gp.free_space_hold_sweeps = hold;
    Tracker tracker{gp, AlignerParams(), TrackerParams()};
    const Eigen::Isometry3d G = gridFromWorld();
    std::size_t moved_in = 0;
    for (std::size_t k = 0; k < sweeps_.size(); ++k) {
      PointVector points = sweeps_[k];
      if (k >= 5) {  // a car 3.5 m to the left, its side 2.6 m from the sensor, driving alongside
        sim::Scene with_van = scene_;
        const Eigen::Vector3d c = truth_[k] * Eigen::Vector3d(0.5, 3.5, -1.05);
        const double yaw = std::atan2(truth_[k].linear()(1, 0), truth_[k].linear()(0, 0));
        with_van.addBox({c, Eigen::Vector3d(2.25, 0.9, 0.75), yaw});
        points = sim::sweepPoints(sim::simulateSweep(with_van, truth_[k], lidar_, 10 + k));
      }
      const SweepResult r = tracker.process(points, 0.1 * k, upInCloud(truth_[k]));
      ASSERT_EQ(r.status, k == 0 ? SweepResult::Status::kStarted : SweepResult::Status::kAligned)
          << k << ": " << r.message;
      EXPECT_TRUE(within3cmAnd0p1Deg(r.grid_from_cloud, G * truth_[k])) << k;
      if (hold == 0 || k <= 5) {  // nothing is held before the car's second sweep
        EXPECT_EQ(r.moved_in, 0u) << k;
        if (k > 0) {
          EXPECT_EQ(r.moved_in_tested, points.size()) << k;
        }
      } else {
        // Only the fine alignment's sample is tested (twice what it selects from).
        EXPECT_EQ(r.moved_in_tested, 2u * AlignerParams().max_alignment_points) << k;
        EXPECT_GT(r.moved_in, 500u) << k;
        moved_in += r.moved_in;
      }
    }
    std::printf("[WhatMovesIn] hold %d: %zu points of the samples not aligned over sweeps 6-11\n",
                hold, moved_in);
    if (hold > 0) {
      EXPECT_GT(moved_in, 5000u);
    }
  }
}
