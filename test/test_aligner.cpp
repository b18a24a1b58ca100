// End-to-end alignment on synthetic scenes, the regularizer's effect, and degenerate inputs.
#include <gtest/gtest.h>

#include <array>
#include <set>

#include <cmath>
#include <limits>
#include <map>
#include <optional>
#include <tuple>

#include "ll3d_aligner/core/aligner.hpp"
#include "ll3d_aligner/sim/scene.hpp"
#include "test_geometry.hpp"

using namespace ll3d_aligner;

namespace {

using test::kDeg;
using test::pose;
using test::rotationErrorDeg;

// Pitch of the cloud frame's gravity-up seen in the grid (deg): 0 when level.
double tiltDeg(const Eigen::Isometry3d& grid_from_cloud, const Eigen::Vector3d& up_in_cloud) {
  return std::acos(std::min(1.0, (grid_from_cloud.linear() * up_in_cloud).z())) / kDeg;
}

}  // namespace

// finitePoint is Eigen's allFinite() for every class of float in every coordinate: finite ones
// up to the largest (whose sum would overflow), subnormals, ±0, ±inf and NaN.
TEST(Types, FinitePointIsAllFinite) {
  using L = std::numeric_limits<float>;
  const float values[] = {0.f,           -0.f,           1.f,           -3.5e7f,
                          L::max(),      -L::max(),      L::min(),      L::denorm_min(),
                          L::infinity(), -L::infinity(), L::quiet_NaN()};
  int finite = 0;
  for (float x : values)
    for (float y : values)
      for (float z : values) {
        const Eigen::Vector3f p(x, y, z);
        EXPECT_EQ(finitePoint(p), p.allFinite()) << x << " " << y << " " << z;
        finite += finitePoint(p) ? 1 : 0;
      }
  EXPECT_EQ(finite, 8 * 8 * 8);
}

TEST(Aligner, ParamsValidation) {
  EXPECT_EQ(validate(AlignerParams()), "");
  AlignerParams p;
  p.max_iterations = 0;
  EXPECT_NE(validate(p).find("max_iterations"), std::string::npos);
  p = AlignerParams();
  p.pitch_roll_weight = std::numeric_limits<double>::quiet_NaN();
  EXPECT_NE(validate(p).find("pitch_roll_weight"), std::string::npos);
  p = AlignerParams();
  p.translation_tolerance = -1.0;
  EXPECT_NE(validate(p).find("translation_tolerance"), std::string::npos);
  p = AlignerParams();
  p.threads = 0;
  EXPECT_NE(validate(p).find("threads"), std::string::npos);
  p = AlignerParams();
  p.max_alignment_points = -5;
  EXPECT_NE(validate(p).find("max_alignment_points"), std::string::npos);
}

class StructuredScene : public ::testing::Test {
 protected:
  void SetUp() override {
    scene_ = sim::makeStructuredScene(1);
    truth_ = pose(0.0, 0.0, 1.8, 0.0, 0.0, 0.0);
    sim::LidarModel m;
    m.range_noise = 0.01;
    points_ = sim::sweepPoints(sim::simulateSweep(scene_, truth_, m, 1));
    // The map from another sweep (1.5 m back, yawed 1°, its own noise): the sweep aligned is not
    // the map's own points.
    const Eigen::Isometry3d map_pose = pose(-1.5, 0.2, 1.8, 0.0, 0.0, 1.0 * kDeg);
    grid_.insert(sim::sweepPoints(sim::simulateSweep(scene_, map_pose, m, 2)), map_pose);
  }
  sim::Scene scene_;
  Eigen::Isometry3d truth_;
  PointVector points_;
  VoxelGrid grid_;
};

TEST_F(StructuredScene, SweepHasRealisticSize) {
  EXPECT_GT(points_.size(), 60000u);
  EXPECT_GT(grid_.numSurfels(), 3000u);
}

TEST_F(StructuredScene, AlignsPerturbedSweepBack) {
  AlignerParams p;
  p.max_iterations = 100;
  p.pitch_roll_weight = 0.0;  // geometry alone
  Aligner aligner(p);
  const Eigen::Isometry3d perturbations[] = {
      pose(0.5, 0.0, 0.0, 0.0, 0.0, 3.0 * kDeg),
      pose(-0.4, 0.3, 0.1, 1.0 * kDeg, -1.0 * kDeg, -3.0 * kDeg),
      pose(0.3, -0.4, -0.1, 0.0, 2.0 * kDeg, 2.5 * kDeg)};
  for (const Eigen::Isometry3d& d : perturbations) {
    const Eigen::Isometry3d init = truth_ * d;
    ASSERT_GE((init.translation() - truth_.translation()).norm(), 0.5);
    ASSERT_GE(rotationErrorDeg(init, truth_), 3.0);
    const AlignResult r = aligner.align(grid_, points_, init);
    std::printf("iterations %d converged %d dt %.4f m dr %.4f deg\n", r.iterations, r.converged,
                (r.grid_from_cloud.translation() - truth_.translation()).norm(),
                rotationErrorDeg(r.grid_from_cloud, truth_));
    // Measured: 2.5-3.8 mm, 0.022-0.025°, |I|/N 0.799 (a fifth of the sweep sees what the map's
    // sweep did not).
    EXPECT_LT((r.grid_from_cloud.translation() - truth_.translation()).norm(), 0.006);
    EXPECT_LT(rotationErrorDeg(r.grid_from_cloud, truth_), 0.04);
    EXPECT_TRUE(r.converged);
    EXPECT_GT(r.inlier_fraction, 0.75) << r.inlier_fraction;
    EXPECT_FALSE(r.regularized);
    EXPECT_EQ(r.num_points, static_cast<std::size_t>(p.max_alignment_points));
    EXPECT_EQ(static_cast<int>(r.iteration_costs.size()), r.iterations);
    // iteration_costs are over the active points (the coarse subset first): compare with C at
    // the initial transform over all N.
    EXPECT_LT(r.cost, aligner.cost(grid_, init));
    EXPECT_DOUBLE_EQ(r.cost, aligner.cost(grid_, r.grid_from_cloud));
    EXPECT_DOUBLE_EQ(r.regularized_cost, r.cost);
  }
}

TEST_F(StructuredScene, IsDeterministic) {
  const Eigen::Isometry3d init = truth_ * pose(0.5, 0.2, 0.0, 0.0, 0.0, 3.0 * kDeg);
  const AlignResult a = align(grid_, points_, init, std::nullopt, AlignerParams());
  const AlignResult b = align(grid_, points_, init, std::nullopt, AlignerParams());
  EXPECT_EQ(a.grid_from_cloud.matrix(), b.grid_from_cloud.matrix());
  EXPECT_EQ(a.iteration_costs, b.iteration_costs);
}

TEST_F(StructuredScene, NonFinitePointsAreIgnored) {
  AlignerParams p;
  p.max_alignment_points = 0;  // all points, so the subsets are identical
  PointVector with_nan = points_;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (std::size_t i = 0; i < with_nan.size(); i += 97)
    with_nan.insert(with_nan.begin() + i, {nan, 1.f, 2.f});
  with_nan.push_back({std::numeric_limits<float>::infinity(), 0.f, 0.f});
  const Eigen::Isometry3d init = truth_ * pose(0.3, 0.0, 0.0, 0.0, 0.0, 1.0 * kDeg);
  const AlignResult a = align(grid_, points_, init, std::nullopt, p);
  const AlignResult b = align(grid_, with_nan, init, std::nullopt, p);
  EXPECT_EQ(a.grid_from_cloud.matrix(), b.grid_from_cloud.matrix());
  EXPECT_EQ(a.num_points, b.num_points);
}

// Aligner::sampleOf with factor 1 is the alignment's own selection: aligning the sample is
// aligning the sweep, bit for bit. A factor k sample has up to k·max_alignment_points points,
// finite ones only.
TEST_F(StructuredScene, SampleOfIsWhatTheAlignmentSelects) {
  AlignerParams p;
  p.max_alignment_points = 4000;
  Aligner aligner(p);
  PointVector with_nan = points_;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (std::size_t i = 0; i < with_nan.size(); i += 5) with_nan[i] = {nan, 0.f, 0.f};
  PointVector one, two;
  aligner.sampleOf(with_nan, 1, &one);
  aligner.sampleOf(with_nan, 2, &two);
  // (A block whose pick and the points after it in the block are NaN gives none.)
  EXPECT_LE(one.size(), 4000u);
  EXPECT_GT(one.size(), 3900u);
  EXPECT_LE(two.size(), 8000u);
  EXPECT_GT(two.size(), 7800u);
  for (const Eigen::Vector3f& q : two) EXPECT_TRUE(q.allFinite());
  const Eigen::Isometry3d init = truth_ * pose(0.4, -0.2, 0.0, 0.0, 0.0, 2.0 * kDeg);
  const AlignResult a = aligner.align(grid_, with_nan, init);
  const AlignResult b = Aligner(p).align(grid_, one, init);
  EXPECT_EQ(a.grid_from_cloud.matrix(), b.grid_from_cloud.matrix());
  EXPECT_EQ(a.iteration_costs, b.iteration_costs);
  EXPECT_EQ(a.num_points, b.num_points);
  // Fewer points than the limit: all the finite ones, in order.
  PointVector few(with_nan.begin(), with_nan.begin() + 3000), all;
  aligner.sampleOf(few, 1, &all);
  EXPECT_EQ(all.size(), 3000u - 600u);
}

// sample_cube: at most one point per cube of the cloud frame, so a dense near surface does not
// outweigh the far ones; the sample of a sample is itself (the alignment selects what sampleOf
// gives); deterministic.
TEST(SampleCube, OnePointPerCubeAndNearPointsDoNotDominate) {
  PointVector points;
  std::uint32_t s = 7;
  const auto uniform = [&s]() {
    s = s * 1664525u + 1013904223u;
    return static_cast<float>(s >> 8) / static_cast<float>(1u << 24);
  };
  // 30000 points in the 1 m cube [2, 3]³ (a vehicle beside the sensor), then 6000 spread over
  // a 60 m × 60 m × 4 m far volume, interleaved as a sweep's columns would be.
  for (int i = 0; i < 36000; ++i) {
    if (i % 6 != 5)
      points.push_back({2.f + uniform(), 2.f + uniform(), 2.f + uniform()});
    else
      points.push_back({-30.f + 60.f * uniform(), -30.f + 60.f * uniform(), 4.f * uniform()});
  }
  const auto near = [](const PointVector& v) {
    std::size_t k = 0;
    for (const Eigen::Vector3f& q : v) k += (q.array() >= 2.f).all() && (q.array() <= 3.f).all();
    return k;
  };
  AlignerParams p;
  p.max_alignment_points = 2000;
  PointVector plain;
  Aligner(p).sampleOf(points, 1, &plain);
  ASSERT_EQ(plain.size(), 2000u);
  EXPECT_GT(near(plain), 1500u);  // the stride: the near cube's share, 5/6
  p.sample_cube = 0.5;
  Aligner aligner(p);
  PointVector cube, again, twice;
  aligner.sampleOf(points, 1, &cube);
  aligner.sampleOf(points, 1, &twice);
  EXPECT_EQ(cube, twice);
  EXPECT_LE(cube.size(), 2000u);
  EXPECT_GT(cube.size(), 1200u);  // ~1340: the far points of the 8000 the stride drew, 8 near
  EXPECT_LE(near(cube), 8u);      // [2, 3]³ spans 2 × 2 × 2 cubes of 0.5 m
  EXPECT_GE(near(cube), 1u);
  std::set<std::array<int, 3>> cubes;
  for (const Eigen::Vector3f& q : cube)
    EXPECT_TRUE(cubes
                    .insert({static_cast<int>(std::floor(q.x() / 0.5f)),
                             static_cast<int>(std::floor(q.y() / 0.5f)),
                             static_cast<int>(std::floor(q.z() / 0.5f))})
                    .second);
  aligner.sampleOf(cube, 1, &again);
  EXPECT_EQ(again, cube);
  // Non-finite points are never picked; an empty cloud gives an empty sample.
  PointVector bad(100, Eigen::Vector3f(std::numeric_limits<float>::quiet_NaN(), 0.f, 0.f)), none;
  bad.push_back({1.f, 1.f, 1.f});
  aligner.sampleOf(bad, 1, &none);
  ASSERT_EQ(none.size(), 1u);
  aligner.sampleOf(PointVector{}, 1, &none);
  EXPECT_TRUE(none.empty());
}

// The cube table grows past its first size (set for max_alignment_points cubes) without losing a
// cube: 40000 cubes on both sides of every axis' zero, each point first at the cube's centre, then
// a second in the same cube after all the centres (after the table has doubled). Every second is
// a duplicate, so the 40000 kept are the centres and the sample strides those.
TEST(SampleCube, TableGrowsWithoutLosingACube) {
  constexpr float kEdge = 0.5f;
  PointVector points;
  for (int pass = 0; pass < 2; ++pass)
    for (int i = -20; i < 20; ++i)
      for (int j = -20; j < 20; ++j)
        for (int k = -12; k < 13; ++k)
          points.push_back(Eigen::Vector3f(i + 0.5f, j + 0.5f, k + 0.5f) * kEdge +
                           Eigen::Vector3f::Constant(pass == 0 ? 0.f : 0.1f));
  ASSERT_EQ(points.size(), 80000u);
  AlignerParams p;
  p.max_alignment_points = 20000;  // 4× = every point is looked at
  p.sample_cube = kEdge;
  PointVector sample;
  Aligner(p).sampleOf(points, 1, &sample);
  ASSERT_EQ(sample.size(), 20000u);
  std::set<std::array<int, 3>> cubes;
  for (const Eigen::Vector3f& q : sample) {
    const Eigen::Vector3f c = q / kEdge - Eigen::Vector3f::Constant(0.5f);  // integral: a centre
    EXPECT_EQ(c, c.array().round().matrix()) << q.transpose();
    EXPECT_TRUE(cubes
                    .insert({static_cast<int>(std::floor(q.x() / kEdge)),
                             static_cast<int>(std::floor(q.y() / kEdge)),
                             static_cast<int>(std::floor(q.z() / kEdge))})
                    .second);
  }
}

TEST_F(StructuredScene, ResidualScatterIsThePullSummedBySurfel) {
  // Recomputed in double from the grid's surfels: g_v = Σ_{i in voxel v} J_i·d_i, J_i =
  // ((q_i − t) × n / L, n), d_i = n·q_i − offset; scatter = Σ_v g_v g_vᵀ / N², gradient = Σ_v g_v /
  // N.
  AlignerParams p;
  p.max_alignment_points = 0;  // all points: the recomputation sees the aligner's
  p.pitch_roll_weight = 0.0;
  const AlignResult r =
      align(grid_, points_, truth_ * pose(0.2, 0.1, 0.0, 0.0, 0.0, 1.0 * kDeg), std::nullopt, p);
  ASSERT_GT(r.num_associated, 10000u);
  const Eigen::Isometry3d& T = r.grid_from_cloud;
  std::map<std::tuple<int, int, int>, Eigen::Matrix<double, 6, 1>> pulls;
  std::size_t n = 0;
  for (const Eigen::Vector3f& pf : points_) {
    if (!pf.allFinite()) continue;
    ++n;
    const Eigen::Vector3d q = T * pf.cast<double>();
    const std::optional<Eigen::Vector4d> plane = grid_.surfelPlaneAt(q);
    if (!plane) continue;
    const Eigen::Vector3d normal = plane->head<3>();
    const double d = normal.dot(q) - (*plane)(3);
    Eigen::Matrix<double, 6, 1> J;
    J << (q - T.translation()).cross(normal) / kInformationLength, normal;
    const Eigen::Vector3i key = grid_.keyOf(q);
    auto it = pulls
                  .emplace(std::make_tuple(key.x(), key.y(), key.z()),
                           Eigen::Matrix<double, 6, 1>::Zero())
                  .first;
    it->second += J * d;
  }
  ASSERT_EQ(n, r.num_points);
  Matrix6d scatter = Matrix6d::Zero();
  Eigen::Matrix<double, 6, 1> gradient = Eigen::Matrix<double, 6, 1>::Zero();
  double pull_scale = 0.0;  // Σ_v ‖g_v‖ / N: the gradient is a near-cancelling sum of these
  for (const auto& kv : pulls) {
    scatter += kv.second * kv.second.transpose();
    gradient += kv.second;
    pull_scale += kv.second.norm();
  }
  pull_scale /= static_cast<double>(n);
  scatter /= static_cast<double>(n) * static_cast<double>(n);
  gradient /= static_cast<double>(n);
  // Float arithmetic in the aligner (and a point on a voxel boundary may fall either side).
  EXPECT_LT((r.residual_scatter - scatter).norm(), 1e-3 * scatter.norm());
  EXPECT_LT((r.gradient - gradient).norm(), 1e-4 * pull_scale);
  EXPECT_TRUE(r.residual_scatter.isApprox(r.residual_scatter.transpose()));
  EXPECT_GT(r.residual_scatter.trace(), 0.0);
}

TEST_F(StructuredScene, RegularizedCostMatchesEquation13) {
  AlignerParams p;
  p.pitch_roll_weight = 50.0;
  const Eigen::Vector3d up = truth_.linear().transpose() * Eigen::Vector3d::UnitZ();
  const AlignResult r = align(grid_, points_, truth_ * pose(0.2, 0, 0, 0, 0, 0.01), up, p);
  ASSERT_TRUE(r.regularized);
  const double zeta = (r.grid_from_cloud.linear() * up).z();
  EXPECT_DOUBLE_EQ(r.regularized_cost, r.cost - 50.0 * r.num_points * (zeta - 1.0));
  EXPECT_LT((r.grid_from_cloud.translation() - truth_.translation()).norm(), 0.01);
}

TEST(AlignerDegenerate, EmptyInputsGiveDefinedResults) {
  VoxelGrid grid;
  const Eigen::Isometry3d init = pose(1, 2, 3, 0.1, 0.2, 0.3);
  // Empty grid.
  PointVector pts = {{1.f, 2.f, 3.f}, {4.f, 5.f, 0.f}};
  AlignResult r = align(grid, pts, init, std::nullopt, AlignerParams());
  EXPECT_EQ(r.grid_from_cloud.matrix(), init.matrix());
  EXPECT_FALSE(r.converged);
  EXPECT_EQ(r.inlier_fraction, 0.0);
  EXPECT_DOUBLE_EQ(r.cost, 2.0 * grid.diagonalSquared());  // eq. 5: every point costs l²
  // Empty cloud.
  sim::Scene scene = sim::makeStructuredScene(2);
  const Eigen::Isometry3d truth = pose(0, 0, 1.8, 0, 0, 0);
  grid.insert(sim::sweepPoints(sim::simulateSweep(scene, truth, sim::LidarModel(), 3)), truth);
  r = align(grid, PointVector(), init, std::nullopt, AlignerParams());
  EXPECT_EQ(r.grid_from_cloud.matrix(), init.matrix());
  EXPECT_EQ(r.num_points, 0u);
  EXPECT_FALSE(r.converged);
  // All non-finite.
  const float nan = std::numeric_limits<float>::quiet_NaN();
  r = align(grid, PointVector(100, Eigen::Vector3f(nan, nan, nan)), init, std::nullopt,
            AlignerParams());
  EXPECT_EQ(r.grid_from_cloud.matrix(), init.matrix());
  EXPECT_EQ(r.num_points, 0u);
  // A cloud entirely outside the volume.
  r = align(grid, PointVector(100, Eigen::Vector3f(500.f, 0.f, 0.f)), truth, std::nullopt,
            AlignerParams());
  EXPECT_EQ(r.grid_from_cloud.matrix(), truth.matrix());
  EXPECT_EQ(r.inlier_fraction, 0.0);
  EXPECT_FALSE(r.converged);
  // A non-finite initial guess.
  Eigen::Isometry3d bad = init;
  bad.translation().x() = nan;
  r = align(grid, pts, bad, std::nullopt, AlignerParams());
  EXPECT_FALSE(r.converged);
  // A non-finite or zero gravity vector disables the regularizer instead of poisoning M.
  r = align(grid, pts, truth, Eigen::Vector3d(nan, 0, 1), AlignerParams());
  EXPECT_FALSE(r.regularized);
  r = align(grid, pts, truth, Eigen::Vector3d::Zero(), AlignerParams());
  EXPECT_FALSE(r.regularized);
}

// A street canyon: two long facades with normals ±y and no ground. A rotation about y maps both
// facades onto themselves, so the geometry leaves pitch unconstrained.
TEST(AlignerRegularizer, KeepsPitchLevelWhereGeometryDoesNot) {
  sim::Scene canyon;
  canyon.removeGround();
  canyon.addBox({{0.0, 10.0, 5.0}, {300.0, 2.0, 10.0}, 0.0});
  canyon.addBox({{0.0, -11.0, 5.0}, {300.0, 2.0, 10.0}, 0.0});
  const Eigen::Isometry3d truth = pose(0, 0, 1.8, 0, 0, 0);
  sim::LidarModel m;
  m.range_noise = 0.01;
  const PointVector pts = sim::sweepPoints(sim::simulateSweep(canyon, truth, m, 4));
  VoxelGrid grid;
  grid.insert(pts, truth);
  const Eigen::Vector3d up = truth.linear().transpose() * Eigen::Vector3d::UnitZ();
  const Eigen::Isometry3d init = truth * pose(0.2, 0.1, 0.1, 0.0, 3.0 * kDeg, 0.0);

  AlignerParams p;
  p.max_iterations = 100;
  p.pitch_roll_weight = 0.0;
  const AlignResult plain = align(grid, pts, init, up, p);
  p.pitch_roll_weight = 100.0;
  const AlignResult reg = align(grid, pts, init, up, p);
  EXPECT_FALSE(plain.regularized);
  EXPECT_TRUE(reg.regularized);
  EXPECT_GT(tiltDeg(plain.grid_from_cloud, up), 2.0);  // stays tilted by the perturbation
  EXPECT_LT(tiltDeg(reg.grid_from_cloud, up), 0.05);   // levelled by eq. 7-15
}

TEST_F(StructuredScene, TwoThreadsGiveTheOneThreadResult) {
  AlignerParams p;
  p.max_alignment_points = 0;  // all points: the threaded passes run
  const Eigen::Isometry3d init = truth_ * pose(0.4, -0.2, 0.05, 0.0, 0.0, 2.0 * kDeg);
  const AlignResult one = align(grid_, points_, init, std::nullopt, p);
  p.threads = 2;
  const AlignResult two = align(grid_, points_, init, std::nullopt, p);
  const AlignResult again = align(grid_, points_, init, std::nullopt, p);
  EXPECT_EQ(two.grid_from_cloud.matrix(), again.grid_from_cloud.matrix());  // deterministic
  // Only the summation order differs.
  EXPECT_LT((one.grid_from_cloud.translation() - two.grid_from_cloud.translation()).norm(), 1e-6);
  EXPECT_LT(rotationErrorDeg(one.grid_from_cloud, two.grid_from_cloud), 1e-6);
  EXPECT_EQ(one.num_associated, two.num_associated);
  EXPECT_NEAR(one.cost, two.cost, 1e-9 * one.cost);
}
