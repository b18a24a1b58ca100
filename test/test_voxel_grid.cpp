// The voxel grid G = (H, P): moments, surfels (Theorem 1), the bounded volume.
#include <gtest/gtest.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <map>
#include <random>

#include "ll3d_aligner/core/voxel_grid.hpp"

using namespace ll3d_aligner;

namespace {

// Noisy points of the plane through `c` with normal `n`, inside the voxel [lo, lo + s)³.
PointVector planarPointsInVoxel(std::mt19937& rng, const Eigen::Vector3d& lo, double s,
                                const Eigen::Vector3d& c, const Eigen::Vector3d& n, int count,
                                double noise) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::normal_distribution<double> e(0.0, noise);
  PointVector out;
  while (static_cast<int>(out.size()) < count) {
    Eigen::Vector3d p = lo + s * Eigen::Vector3d(u(rng), u(rng), u(rng));
    p -= n * n.dot(p - c);
    p += n * e(rng);
    if (((p - lo).array() >= 0.0).all() && ((p - lo).array() < s).all())
      out.push_back(p.cast<float>());
  }
  return out;
}

}  // namespace

TEST(VoxelGrid, ParamsValidation) {
  EXPECT_EQ(validate(GridParams()), "");
  GridParams p;
  p.voxel_size = -1.0;
  EXPECT_NE(validate(p).find("voxel_size"), std::string::npos);
  p = GridParams();
  p.voxel_size = std::numeric_limits<double>::quiet_NaN();
  EXPECT_NE(validate(p).find("voxel_size"), std::string::npos);
  p = GridParams();
  p.half_extent_xy = 0.1;
  EXPECT_NE(validate(p).find("half_extent_xy"), std::string::npos);
  p = GridParams();
  p.z_max = p.z_min;
  EXPECT_NE(validate(p).find("z_min"), std::string::npos);
  p = GridParams();
  p.min_points = 2;
  EXPECT_NE(validate(p).find("min_points"), std::string::npos);
  p = GridParams();
  p.max_planarity_ratio = 0.0;
  EXPECT_NE(validate(p).find("max_planarity_ratio"), std::string::npos);
  p = GridParams();
  p.voxel_size = 0.01;
  EXPECT_NE(validate(p).find("voxels"), std::string::npos);
}

TEST(VoxelGrid, MomentsEqualBatchMeanAndCovariance) {
  VoxelGrid grid;
  std::mt19937 rng(1);
  const Eigen::Vector3d lo(10.0, -3.5, 1.0);  // voxel key (20, -7, 2)
  const PointVector pts =
      planarPointsInVoxel(rng, lo, 0.5, lo + Eigen::Vector3d(0.25, 0.25, 0.25),
                          Eigen::Vector3d(0.2, 0.1, 1.0).normalized(), 50, 0.01);
  EXPECT_EQ(grid.insert(pts, Eigen::Isometry3d::Identity()), pts.size());
  const auto m = grid.moments(Eigen::Vector3i(20, -7, 2));
  ASSERT_TRUE(m.has_value());
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& p : pts) mean += p.cast<double>();
  mean /= pts.size();
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const auto& p : pts)
    cov += (p.cast<double>() - mean) * (p.cast<double>() - mean).transpose();
  cov /= pts.size();  // population covariance, as the least-squares plane uses
  EXPECT_DOUBLE_EQ(m->count, 50.0);
  EXPECT_LT((m->mean - mean).norm(), 1e-6);
  EXPECT_LT((m->covariance - cov).norm(), 1e-7);
  EXPECT_TRUE(m->has_surfel);
  EXPECT_EQ(grid.numVoxels(), 1u);
  EXPECT_EQ(grid.numSurfels(), 1u);
}

TEST(VoxelGrid, SurfelIsLeastSquaresPlane) {
  GridParams gp;
  gp.max_points_per_voxel = 1000;  // exact sample moments for all 200 points
  VoxelGrid grid(gp);
  std::mt19937 rng(2);
  const Eigen::Vector3d lo(0.0, 0.0, 0.0);
  const Eigen::Vector3d n_true = Eigen::Vector3d(1.0, -0.4, 0.3).normalized();
  const PointVector pts =
      planarPointsInVoxel(rng, lo, 0.5, Eigen::Vector3d(0.2, 0.3, 0.25), n_true, 200, 0.005);
  grid.insert(pts, Eigen::Isometry3d::Identity());
  const auto plane = grid.surfelPlaneAt(Eigen::Vector3d(0.25, 0.25, 0.25));
  ASSERT_TRUE(plane.has_value());
  // Independent least squares: mean and the smallest singular vector of the centred points.
  Eigen::MatrixXd A(pts.size(), 3);
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& p : pts) mean += p.cast<double>();
  mean /= pts.size();
  for (std::size_t i = 0; i < pts.size(); ++i)
    A.row(i) = (pts[i].cast<double>() - mean).transpose();
  Eigen::JacobiSVD<Eigen::MatrixXd> svd(A, Eigen::ComputeThinV);
  const Eigen::Vector3d n_ls = svd.matrixV().col(2);
  const Eigen::Vector3d n = plane->head<3>();
  EXPECT_GT(std::abs(n.dot(n_ls)), 1.0 - 1e-6);
  EXPECT_NEAR(n.dot(mean), plane->w(), 1e-6);  // through the mean
  EXPECT_NEAR(n.norm(), 1.0, 1e-6);
}

// surfel_refresh_fraction f: the plane is refitted once the points added since the last fit reach
// f of the voxel's weight, and then from all its moments; f = 0 refits at every insert.
TEST(VoxelGrid, SurfelRefreshFractionDelaysTheRefit) {
  const Eigen::Vector3d lo(0.0, 0.0, 0.0), c(0.25, 0.25, 0.25), at(0.25, 0.25, 0.25);
  const Eigen::Vector3d n1 = Eigen::Vector3d(0.1, 0.0, 1.0).normalized();
  const Eigen::Vector3d n2 = Eigen::Vector3d(0.0, 0.6, 1.0).normalized();
  std::mt19937 rng(5);
  const PointVector first = planarPointsInVoxel(rng, lo, 0.5, c, n1, 40, 0.002);
  const PointVector more = planarPointsInVoxel(rng, lo, 0.5, c, n2, 8, 0.002);
  const PointVector again = planarPointsInVoxel(rng, lo, 0.5, c, n2, 8, 0.002);
  for (const double f : {0.25, 0.0}) {
    GridParams gp;
    gp.max_points_per_voxel = 1000;
    gp.surfel_refresh_fraction = f;
    VoxelGrid grid(gp);
    grid.insert(first, Eigen::Isometry3d::Identity());
    const auto p0 = grid.surfelPlaneAt(at);
    ASSERT_TRUE(p0.has_value());
    EXPECT_GT(std::abs(p0->head<3>().dot(n1)), 0.999);
    // 8 new points of 48: below a quarter, the plane stays as it was (f = 0.25); refitted (f = 0).
    grid.insert(more, Eigen::Isometry3d::Identity());
    EXPECT_DOUBLE_EQ(grid.moments(grid.keyOf(at))->count, 48.0);
    const auto p1 = grid.surfelPlaneAt(at);
    ASSERT_TRUE(p1.has_value());
    if (f > 0.0) {
      EXPECT_EQ(p1->matrix(), p0->matrix()) << "refitted below the fraction";
    } else {
      EXPECT_NE(p1->matrix(), p0->matrix()) << "f = 0 did not refit";
    }
    // 16 new points of 56: past a quarter, refitted from all 56 points.
    grid.insert(again, Eigen::Isometry3d::Identity());
    const auto p2 = grid.surfelPlaneAt(at);
    ASSERT_TRUE(p2.has_value());
    EXPECT_NE(p2->matrix(), p0->matrix());
    VoxelGrid all(gp);
    PointVector every = first;
    every.insert(every.end(), more.begin(), more.end());
    every.insert(every.end(), again.begin(), again.end());
    all.insert(every, Eigen::Isometry3d::Identity());
    const auto pa = all.surfelPlaneAt(at);
    ASSERT_TRUE(pa.has_value());
    EXPECT_GT(std::abs(p2->head<3>().dot(pa->head<3>())), 1.0 - 1e-6) << f;
    EXPECT_NEAR(std::abs(p2->w()), std::abs(pa->w()), 1e-5) << f;
  }
}

TEST(VoxelGrid, Theorem1DistanceToSurfelBoundedByDiagonal) {
  GridParams gp;
  gp.confirm_sweeps = 0;  // every voxel of one insert holds its surfel at once
  VoxelGrid grid(gp);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::normal_distribution<double> g(0.0, 1.0);
  const double s = grid.voxelSize();
  int checked = 0;
  for (int v = 0; v < 100; ++v) {
    const Eigen::Vector3d lo = s * Eigen::Vector3d(v % 10, (v / 10) % 10, 3 + v % 3);
    const Eigen::Vector3d n = Eigen::Vector3d(g(rng), g(rng), g(rng)).normalized();
    const Eigen::Vector3d c = lo + s * Eigen::Vector3d(u(rng), u(rng), u(rng));
    grid.insert(planarPointsInVoxel(rng, lo, s, c, n, 30, 0.002), Eigen::Isometry3d::Identity());
    const auto plane = grid.surfelPlaneAt(lo + Eigen::Vector3d::Constant(0.5 * s));
    if (!plane) continue;
    for (int k = 0; k < 1000; ++k) {  // corners included
      const Eigen::Vector3d p =
          k < 8 ? Eigen::Vector3d(lo + s * Eigen::Vector3d(k & 1, (k >> 1) & 1, (k >> 2) & 1))
                : Eigen::Vector3d(lo + s * Eigen::Vector3d(u(rng), u(rng), u(rng)));
      const double d = plane->head<3>().dot(p) - plane->w();
      ASSERT_LE(d * d, grid.diagonalSquared());
      ++checked;
    }
  }
  EXPECT_GT(checked, 50000);
}

TEST(VoxelGrid, MinPointsAndPlanarityGateTheSurfel) {
  GridParams p;
  p.min_points = 5;
  VoxelGrid grid(p);
  std::mt19937 rng(4);
  PointVector pts =
      planarPointsInVoxel(rng, Eigen::Vector3d::Zero(), 0.5, Eigen::Vector3d::Constant(0.25),
                          Eigen::Vector3d::UnitZ(), 5, 0.001);
  grid.insert(PointVector(pts.begin(), pts.begin() + 4), Eigen::Isometry3d::Identity());
  EXPECT_EQ(grid.numSurfels(), 0u);  // 4 < min_points
  grid.insert(PointVector(pts.begin() + 4, pts.end()), Eigen::Isometry3d::Identity());
  EXPECT_EQ(grid.numSurfels(), 1u);  // refreshed because the voxel changed

  // A blob filling a voxel is not planar.
  std::uniform_real_distribution<double> u(0.0, 0.5);
  PointVector blob;
  for (int i = 0; i < 200; ++i) blob.emplace_back(2.0 + u(rng), u(rng), u(rng));
  grid.insert(blob, Eigen::Isometry3d::Identity());
  EXPECT_EQ(grid.numVoxels(), 2u);
  EXPECT_EQ(grid.numSurfels(), 1u);
  EXPECT_FALSE(grid.surfelPlaneAt(Eigen::Vector3d(2.25, 0.25, 0.25)).has_value());

  // Identical points: no plane.
  grid.insert(PointVector(10, Eigen::Vector3f(4.1f, 0.1f, 0.1f)), Eigen::Isometry3d::Identity());
  EXPECT_FALSE(grid.surfelPlaneAt(Eigen::Vector3d(4.25, 0.25, 0.25)).has_value());
}

TEST(VoxelGrid, CountCapKeepsVoxelsAdapting) {
  GridParams p;
  p.max_points_per_voxel = 20;
  VoxelGrid grid(p);
  std::mt19937 rng(5);
  // A horizontal plane at z = 0.1, then the world changes: the plane is at z = 0.4.
  grid.insert(planarPointsInVoxel(rng, Eigen::Vector3d::Zero(), 0.5, Eigen::Vector3d(0, 0, 0.1),
                                  Eigen::Vector3d::UnitZ(), 1000, 0.0),
              Eigen::Isometry3d::Identity());
  auto m = grid.moments(Eigen::Vector3i::Zero());
  EXPECT_FLOAT_EQ(m->count, 20.0);
  EXPECT_NEAR(m->mean.z(), 0.1, 1e-6);
  grid.insert(planarPointsInVoxel(rng, Eigen::Vector3d::Zero(), 0.5, Eigen::Vector3d(0, 0, 0.4),
                                  Eigen::Vector3d::UnitZ(), 200, 0.0),
              Eigen::Isometry3d::Identity());
  m = grid.moments(Eigen::Vector3i::Zero());
  // After 200 points at weight 1/20 the old plane keeps (19/20)^200 ≈ 3.5e-5 of its weight.
  EXPECT_NEAR(m->mean.z(), 0.4, 1e-4);
  const auto plane = grid.surfelPlaneAt(Eigen::Vector3d(0.25, 0.25, 0.25));
  ASSERT_TRUE(plane.has_value());
  EXPECT_NEAR(std::abs(plane->w()), 0.4, 1e-3);
}

// The points of one insert enter a voxel with equal weights, whatever their order: a voxel that
// one sweep saturates holds the whole of what the sweep saw in it, not the strip its last points
// (in the sensor's column order) cover.
TEST(VoxelGrid, OneInsertsPointsWeighEquallyWhateverTheirOrder) {
  GridParams p;
  p.max_points_per_voxel = 50;
  std::mt19937 rng(3);
  // A wall (normal x) across voxel 0, 400 points sorted along y as a spinning sensor sees them.
  PointVector wall =
      planarPointsInVoxel(rng, Eigen::Vector3d::Zero(), 0.5, Eigen::Vector3d(0.25, 0.25, 0.25),
                          Eigen::Vector3d::UnitX(), 400, 0.002);
  std::sort(wall.begin(), wall.end(),
            [](const Eigen::Vector3f& a, const Eigen::Vector3f& b) { return a.y() < b.y(); });
  PointVector reversed(wall.rbegin(), wall.rend());
  // Their sample moments.
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const Eigen::Vector3f& q : wall) mean += q.cast<double>();
  mean /= static_cast<double>(wall.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const Eigen::Vector3f& q : wall) {
    const Eigen::Vector3d d = q.cast<double>() - mean;
    cov += d * d.transpose();
  }
  cov /= static_cast<double>(wall.size());
  for (const PointVector* pts : {&wall, &reversed}) {
    VoxelGrid grid(p);
    grid.insert(*pts, Eigen::Isometry3d::Identity());
    const auto m = grid.moments(Eigen::Vector3i::Zero());
    ASSERT_TRUE(m.has_value());
    EXPECT_FLOAT_EQ(m->count, 50.0);  // capped; the moments are all 400 points'
    EXPECT_LT((m->mean - mean).norm(), 1e-6);
    EXPECT_LT((m->covariance - cov).norm(), 1e-6);
    // The wall's extent along y: uniform over the voxel (0.5²/12 ≈ 0.021 m²), not a strip.
    EXPECT_GT(m->covariance(1, 1), 0.015);
    EXPECT_TRUE(grid.surfelPlaneAt(Eigen::Vector3d(0.25, 0.25, 0.25)).has_value());
  }
  // A second insert weighs against the first as one point at a time would: 100 points past the
  // cap leave the old ones (1 − 1/50)^100 of the weight.
  VoxelGrid grid(p);
  grid.insert(wall, Eigen::Isometry3d::Identity());
  const PointVector shifted(100, Eigen::Vector3f(0.4f, 0.25f, 0.25f));
  grid.insert(shifted, Eigen::Isometry3d::Identity());
  const double keep = std::pow(1.0 - 1.0 / 50.0, 100.0);
  EXPECT_NEAR(grid.moments(Eigen::Vector3i::Zero())->mean.x(), keep * mean.x() + (1.0 - keep) * 0.4,
              1e-5);  // (the float moments; a weight of 400:100 would give 0.28)
}

TEST(VoxelGrid, SkipsNonFiniteAndOutsidePoints) {
  GridParams p;
  p.half_extent_xy = 10.0;
  p.z_min = -2.0;
  p.z_max = 5.0;
  VoxelGrid grid(p);
  const float nan = std::numeric_limits<float>::quiet_NaN(),
              inf = std::numeric_limits<float>::infinity();
  PointVector pts = {{nan, 0, 0},  {0, inf, 0},   {0, 0, -inf},  {11.f, 0, 0},   {0, -10.5f, 0},
                     {0, 0, 5.5f}, {0, 0, -2.5f}, {1e30f, 0, 0}, {1.f, 1.f, 1.f}};
  EXPECT_EQ(grid.insert(pts, Eigen::Isometry3d::Identity()), 1u);
  EXPECT_EQ(grid.numVoxels(), 1u);
  Eigen::Isometry3d bad = Eigen::Isometry3d::Identity();
  bad.translation().x() = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(grid.insert(pts, bad), 0u);
}

// insert() (SSE2 on x86-64) and its portable scalar form do the same arithmetic operation by
// operation: the grids they build are bit-identical, also past the count cap, with non-finite
// and outside points, under a rotated pose and after recentering.
// The trigonometry-free smallest eigenpair against Eigen's iterative solver on random
// covariances of every shape: planes (thin in one direction), strips, lines, blobs, repeated
// eigenvalues, a rank-one and a zero matrix.
TEST(VoxelGrid, SmallestEigenpairMatchesEigen) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::uniform_real_distribution<double> e(-6.0, 0.0);
  int planar = 0;
  for (int k = 0; k < 20000; ++k) {
    // C = V diag(λ) Vᵀ with a random rotation V and spectra 10^[-6, 0] × scale.
    const Eigen::Matrix3d V =
        Eigen::Quaterniond(
            Eigen::Vector4d(u(rng) - 0.5, u(rng) - 0.5, u(rng) - 0.5, u(rng) - 0.5).normalized())
            .toRotationMatrix();
    Eigen::Vector3d lam(std::pow(10.0, e(rng)), std::pow(10.0, e(rng)), std::pow(10.0, e(rng)));
    if (k % 10 == 1) lam(1) = lam(0);  // repeated
    if (k % 10 == 2) lam(2) = lam(1);
    if (k % 10 == 3) lam(0) = lam(1) = 0.0;  // rank one
    if (k % 10 == 4) lam(0) = 0.0;           // exactly planar
    lam *= std::pow(10.0, 4.0 * u(rng) - 3.0);
    const Eigen::Matrix3d Cd = V * lam.asDiagonal() * V.transpose();
    const float cov[6] = {float(Cd(0, 0)), float(Cd(0, 1)), float(Cd(0, 2)),
                          float(Cd(1, 1)), float(Cd(1, 2)), float(Cd(2, 2))};
    Eigen::Matrix3d C;  // the float matrix both solvers see
    C << cov[0], cov[1], cov[2], cov[1], cov[3], cov[4], cov[2], cov[4], cov[5];
    const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(C);  // iterative (QR)
    double l0 = 0, l1 = 0;
    Eigen::Vector3d n;
    ASSERT_TRUE(smallestEigenpair(cov, &l0, &l1, &n)) << k;
    const double big = es.eigenvalues()(2);
    // Where the planarity test passes (λ0 < 0.1·λ1) λ0 is a simple root, found to ~1e-9 of the
    // largest eigenvalue. Clustered eigenvalues are (nearly) multiple roots of the characteristic
    // polynomial, found to ~√ε (double) or ∛ε (triple) of it, as by any closed form.
    const bool eigen_planar = es.eigenvalues()(0) < 0.1 * es.eigenvalues()(1);
    // (λ1 may be a double root with λ2: a plane that fills its voxel evenly, the common case.)
    EXPECT_NEAR(l0, es.eigenvalues()(0), (eigen_planar ? 1e-8 : 1e-5) * big) << k;
    EXPECT_NEAR(l1, es.eigenvalues()(1), (eigen_planar ? 1e-7 : 1e-5) * big) << k;
    // The same planarity decision, up to the boundary.
    if (std::abs(es.eigenvalues()(0) - 0.1 * es.eigenvalues()(1)) > 1e-6 * big) {
      EXPECT_EQ(l0 < 0.1 * l1, eigen_planar) << k;
    }
    EXPECT_NEAR(n.norm(), 1.0, 1e-12) << k;
    // The normal is defined when λ0 is well separated (the planarity test needs λ0 < 0.1·λ1).
    if (es.eigenvalues()(0) < 0.1 * es.eigenvalues()(1)) {
      ++planar;
      const double gap = (es.eigenvalues()(1) - es.eigenvalues()(0)) / big;
      EXPECT_GT(std::abs(n.dot(es.eigenvectors().col(0))), 1.0 - 1e-9 / (gap * gap)) << k;
      // It is a null vector: ‖(C − λ0 I) n‖ ≈ 0.
      EXPECT_LT((C * n - l0 * n).norm(), 1e-8 * big) << k;
    }
  }
  EXPECT_GT(planar, 5000);
  const float zero[6] = {0, 0, 0, 0, 0, 0};
  double l0, l1;
  Eigen::Vector3d n;
  EXPECT_FALSE(smallestEigenpair(zero, &l0, &l1, &n));
  const float bad[6] = {1, 0, 0, std::numeric_limits<float>::quiet_NaN(), 0, 1};
  EXPECT_FALSE(smallestEigenpair(bad, &l0, &l1, &n));
}

TEST(VoxelGrid, SimdInsertBitIdenticalToPortable) {
  GridParams p;
  p.half_extent_xy = 20.0;
  p.z_min = -5.0;
  p.z_max = 10.0;
  p.max_points_per_voxel = 30;
  VoxelGrid a(p), b(p);
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(-25.f, 25.f), z(-6.f, 11.f), j(-0.2f, 0.2f);
  const float nan = std::numeric_limits<float>::quiet_NaN(),
              inf = std::numeric_limits<float>::infinity();
  for (int sweep = 0; sweep < 6; ++sweep) {
    PointVector pts;
    for (int k = 0; k < 20000; ++k) {
      // Runs of nearby points (as along a LiDAR ring), jumps, and hostile values.
      if (k % 7 == 0 || pts.empty()) {
        pts.emplace_back(u(rng), u(rng), z(rng));
      } else {
        pts.push_back(pts.back() + Eigen::Vector3f(j(rng), j(rng), j(rng)));
      }
      if (k % 997 == 0) pts.back().x() = nan;
      if (k % 1009 == 0) pts.back().y() = -inf;
      if (k % 1013 == 0) pts.back().z() = 3e38f;
    }
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = Eigen::AngleAxisd(0.3 * sweep, Eigen::Vector3d(0.1, 0.2, 1.0).normalized())
                     .toRotationMatrix();
    T.translation() = Eigen::Vector3d(1.3 * sweep, -0.7 * sweep, 0.05 * sweep);
    a.recenter(T.translation());
    b.recenter(T.translation());
    EXPECT_EQ(a.insert(pts, T), b.insertPortable(pts, T));
  }
  const auto va = a.storedVoxels(), vb = b.storedVoxels();
  ASSERT_EQ(va.size(), vb.size());
  ASSERT_GT(va.size(), 1000u);
  for (std::size_t k = 0; k < va.size(); ++k) {
    ASSERT_EQ(va[k].key, vb[k].key);
    ASSERT_EQ(va[k].count, vb[k].count);
    for (int c = 0; c < 3; ++c) ASSERT_EQ(va[k].mean[c], vb[k].mean[c]) << k;
    for (int c = 0; c < 6; ++c) ASSERT_EQ(va[k].cov[c], vb[k].cov[c]) << k;
  }
  EXPECT_EQ(a.numSurfels(), b.numSurfels());
}

// The part of a box (the one-sweep grids of the tracker): where it covers, the voxels and the
// surfels bit for bit those of the whole box's grid; outside it, none; its slot table smaller.
TEST(VoxelGrid, PartOfTheBoxHoldsTheWholeBoxsVoxelsBitForBit) {
  GridParams p;
  p.half_extent_xy = 20.0;
  p.z_min = -5.0;
  p.z_max = 10.0;
  const Eigen::Vector3i kmin(-7, -3, -2), kmax(5, 9, 4);
  VoxelGrid whole(p), part(p, kmin, kmax);
  // Keys clamped to the box: the part of a box never reaches past it.
  const VoxelGrid wider(p, Eigen::Vector3i(-1000, -1000, -1000), Eigen::Vector3i(1000, 1000, 1000));
  EXPECT_EQ(wider.memoryBytes(), whole.memoryBytes());
  EXPECT_LT(part.memoryBytes() * 50, whole.memoryBytes());
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(-25.f, 25.f), z(-6.f, 11.f), j(-0.2f, 0.2f);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  auto inPart = [&](const Eigen::Vector3i& k) {
    return (k.array() >= kmin.array()).all() && (k.array() <= kmax.array()).all();
  };
  for (int sweep = 0; sweep < 3; ++sweep) {
    PointVector pts;
    for (int k = 0; k < 30000; ++k) {
      if (k % 7 == 0 || pts.empty()) {
        // Half of the new runs start in or near the part.
        pts.emplace_back(k % 2 ? u(rng) : 0.5f * u(rng) - 0.5f,
                         k % 2 ? u(rng) : 0.2f * u(rng) + 1.5f, z(rng));
      } else {
        pts.push_back(pts.back() + Eigen::Vector3f(j(rng), j(rng), j(rng)));
      }
      if (k % 997 == 0) pts.back().x() = nan;
    }
    // Points exactly on the part's faces (a float key rounding either way).
    for (float x : {-3.5f, -3.5f + 1e-6f, -3.5f - 1e-6f, 3.f, 3.f - 1e-6f})
      pts.emplace_back(x, 0.1f, 0.1f);
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = Eigen::AngleAxisd(0.05 * sweep, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    T.translation() = Eigen::Vector3d(0.3 * sweep, -0.2 * sweep, 0.0);
    whole.insert(pts, T);
    part.insert(pts, T);
  }
  std::map<std::array<int, 3>, VoxelGrid::StoredVoxel> of_whole;
  std::size_t covered = 0;
  for (const auto& v : whole.storedVoxels()) {
    of_whole[{v.key.x(), v.key.y(), v.key.z()}] = v;
    covered += inPart(v.key) ? 1 : 0;
  }
  const auto in_part = part.storedVoxels();
  ASSERT_GT(covered, 200u);
  ASSERT_EQ(in_part.size(), covered);
  for (const auto& v : in_part) {
    ASSERT_TRUE(inPart(v.key)) << v.key.transpose();
    const auto w = of_whole.find({v.key.x(), v.key.y(), v.key.z()});
    ASSERT_NE(w, of_whole.end());
    EXPECT_EQ(v.count, w->second.count);
    for (int c = 0; c < 3; ++c) EXPECT_EQ(v.mean[c], w->second.mean[c]);
    for (int c = 0; c < 6; ++c) EXPECT_EQ(v.cov[c], w->second.cov[c]);
    if (std::isnan(v.surfel.normal.x())) {
      EXPECT_TRUE(std::isnan(w->second.surfel.normal.x()));
    } else {
      EXPECT_EQ(v.surfel.normal, w->second.surfel.normal);
      EXPECT_EQ(v.surfel.offset, w->second.surfel.offset);
    }
  }
  // The aligner's lookup (local coordinates, the same origin): the same surfel where the part
  // covers, none elsewhere.
  EXPECT_EQ(part.localOrigin(), whole.localOrigin());
  std::size_t found = 0;
  std::vector<Eigen::Vector3f> queries;
  for (const auto& v : whole.storedVoxels()) {  // at each voxel's mean, and near it
    const Eigen::Vector3f at =
        ((v.key.cast<double>() + Eigen::Vector3d::Constant(0.5)) * p.voxel_size -
         whole.localOrigin())
            .cast<float>() +
        v.mean;
    queries.push_back(at);
    queries.push_back(at + Eigen::Vector3f(j(rng), j(rng), j(rng)));
  }
  for (int k = 0; k < 20000; ++k) queries.emplace_back(u(rng) + 20.f, u(rng) + 20.f, z(rng) + 5.f);
  for (const Eigen::Vector3f& q : queries) {
    const Surfel* a = whole.surfelAtLocal(q);
    const Surfel* b = part.surfelAtLocal(q);
    const Eigen::Vector3i key = whole.keyOf(q.cast<double>() + whole.localOrigin());
    if (!inPart(key) || a == nullptr) {
      EXPECT_EQ(b, nullptr);
      continue;
    }
    ASSERT_NE(b, nullptr);
    EXPECT_EQ(a->normal, b->normal);
    EXPECT_EQ(a->offset, b->offset);
    ++found;
  }
  EXPECT_GT(found, 30u);  // 47 with this seed
  // Moved, the part is a box of its own size about the new centre.
  part.recenter(Eigen::Vector3d(30.0, 0.0, 0.0));
  EXPECT_EQ(part.numVoxels(), 0u);
  part.insert({{30.1f, 0.1f, 0.1f}, {40.f, 0.1f, 0.1f}}, Eigen::Isometry3d::Identity());
  EXPECT_EQ(part.numVoxels(), 1u);
  EXPECT_TRUE(part.moments(part.keyOf({30.1, 0.1, 0.1})).has_value());
}

TEST(VoxelGrid, BoxFollowsCentreAndDropsLeavingVoxels) {
  GridParams p;
  p.half_extent_xy = 10.0;
  VoxelGrid grid(p);
  grid.insert({{5.1f, 0.1f, 0.1f}, {-9.9f, 0.1f, 0.1f}, {0.1f, 9.9f, 0.1f}},
              Eigen::Isometry3d::Identity());
  EXPECT_EQ(grid.numVoxels(), 3u);
  grid.recenter(Eigen::Vector3d(3.0, 0.0, 0.0));  // x from −7 to 13: the voxel at −9.9 leaves
  EXPECT_EQ(grid.numVoxels(), 2u);
  EXPECT_FALSE(grid.moments(grid.keyOf({-9.9, 0.1, 0.1})).has_value());
  EXPECT_TRUE(grid.moments(grid.keyOf({5.1, 0.1, 0.1})).has_value());
  grid.recenter(Eigen::Vector3d(3.0, -4.0, 0.0));  // y from −14 to 6: the voxel at y 9.9 leaves
  EXPECT_EQ(grid.numVoxels(), 1u);
  grid.recenter(Eigen::Vector3d(-3.0, 4.0, 0.0));  // back: the remaining voxel stays
  EXPECT_EQ(grid.numVoxels(), 1u);
  EXPECT_TRUE(grid.moments(grid.keyOf({5.1, 0.1, 0.1})).has_value());
  grid.recenter(Eigen::Vector3d(1000.0, 0.0, 0.0));  // teleport: everything leaves
  EXPECT_EQ(grid.numVoxels(), 0u);
}

TEST(VoxelGrid, SurfelsStayExactFarFromOriginAndAcrossRecentering) {
  GridParams p;
  p.half_extent_xy = 20.0;
  VoxelGrid grid(p);
  std::mt19937 rng(6);
  const Eigen::Vector3d far(12345.0, -6789.0, 0.0);
  grid.recenter(far);
  const Eigen::Vector3d lo = far + Eigen::Vector3d(0.0, 0.0, 1.0);
  const Eigen::Vector3d n = Eigen::Vector3d(0.3, 0.1, 1.0).normalized();
  const Eigen::Vector3d c = lo + Eigen::Vector3d::Constant(0.25);
  // Insert in the grid frame through a transform whose translation carries the far offset.
  PointVector local = planarPointsInVoxel(rng, Eigen::Vector3d(0, 0, 1), 0.5,
                                          Eigen::Vector3d(0.25, 0.25, 1.25), n, 100, 0.0);
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() = far;
  grid.insert(local, T);
  auto plane = grid.surfelPlaneAt(c);
  ASSERT_TRUE(plane.has_value());
  EXPECT_NEAR(plane->head<3>().dot(c) - plane->w(), 0.0, 1e-4);
  grid.recenter(far + Eigen::Vector3d(7.3, -4.1, 0.0));  // origin moves; plane must not
  plane = grid.surfelPlaneAt(c);
  ASSERT_TRUE(plane.has_value());
  EXPECT_NEAR(plane->head<3>().dot(c) - plane->w(), 0.0, 1e-4);
}

TEST(VoxelGrid, MemoryIsBoundedByTheBoxNotTheDistance) {
  GridParams p;
  p.half_extent_xy = 30.0;
  VoxelGrid grid(p);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-30.0, 30.0);
  PointVector ground;
  for (int i = 0; i < 4000; ++i) ground.emplace_back(u(rng), u(rng), 0.05f * std::sin(i));
  std::size_t bytes_500 = 0;
  for (int step = 0; step <= 2500; ++step) {  // 2 m steps: 5 km
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(1.9 * step, 0.6 * step, 0.0);
    grid.recenter(T.translation());
    grid.insert(ground, T);
    if (step == 250) bytes_500 = grid.memoryBytes();
  }
  EXPECT_LE(grid.memoryBytes(), bytes_500 * 11 / 10);
  EXPECT_LE(grid.numVoxels(), static_cast<std::size_t>(120 * 120 * 2));
}

TEST(VoxelGrid, CoarsenedMomentsAreTheExactUnion) {
  GridParams p;
  p.max_points_per_voxel = 100000;  // no forgetting: moments are plain sample moments
  VoxelGrid grid(p);
  std::mt19937 rng(8);
  std::uniform_real_distribution<double> u(0.0, 2.0);
  PointVector pts;  // a tilted plane through the coarse voxel [2, 4) x [0, 2) x [0, 2)
  for (int i = 0; i < 3000; ++i) {
    const double x = 2.0 + u(rng), y = u(rng);
    pts.emplace_back(x, y, 1.0 + 0.2 * (x - 3.0) - 0.1 * (y - 1.0));
  }
  grid.insert(pts, Eigen::Isometry3d::Identity());
  const VoxelGrid coarse = grid.coarsened(4);
  EXPECT_DOUBLE_EQ(coarse.voxelSize(), 2.0);
  const auto m = coarse.moments(Eigen::Vector3i(1, 0, 0));
  ASSERT_TRUE(m.has_value());
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& q : pts) mean += q.cast<double>();
  mean /= pts.size();
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const auto& q : pts)
    cov += (q.cast<double>() - mean) * (q.cast<double>() - mean).transpose();
  cov /= pts.size();
  EXPECT_NEAR(m->count, 3000.0, 1e-9);
  EXPECT_LT((m->mean - mean).norm(), 1e-5);
  EXPECT_LT((m->covariance - cov).norm(), 1e-5);
  EXPECT_TRUE(m->has_surfel);
  const auto plane = coarse.surfelPlaneAt(mean);
  ASSERT_TRUE(plane.has_value());
  EXPECT_GT(std::abs(plane->head<3>().dot(Eigen::Vector3d(-0.2, 0.1, 1.0).normalized())),
            1.0 - 1e-6);
}

// A voxel joins the map once a second insert sees it (GridParams::confirm_sweeps): the first
// insert into an empty grid is the map; a later insert's new voxels are tentative (no surfel) until
// another insert confirms them, and are dropped when none does in time (a passing vehicle).
TEST(VoxelGrid, NewVoxelsWaitForASecondSweep) {
  GridParams gp;
  gp.confirm_sweeps = 3;
  VoxelGrid grid(gp);
  std::mt19937 rng(5);
  const double s = grid.voxelSize();
  const Eigen::Vector3d n = Eigen::Vector3d::UnitZ();
  auto plane = [&](const Eigen::Vector3d& lo) {
    return planarPointsInVoxel(rng, lo, s, lo + Eigen::Vector3d::Constant(0.5 * s), n, 20, 0.001);
  };
  const Eigen::Vector3d a(0.0, 0.0, 1.0), b(2.0, 0.0, 1.0), c(4.0, 0.0, 1.0);
  grid.insert(plane(a), Eigen::Isometry3d::Identity());
  EXPECT_TRUE(grid.surfelPlaneAt(a + Eigen::Vector3d::Constant(0.5 * s)));  // the first map
  grid.insert(plane(b), Eigen::Isometry3d::Identity());
  EXPECT_FALSE(grid.surfelPlaneAt(b + Eigen::Vector3d::Constant(0.5 * s)));  // seen once
  EXPECT_EQ(grid.numTentative(), 1u);
  grid.insert(plane(b), Eigen::Isometry3d::Identity());  // seen again: part of the map
  EXPECT_TRUE(grid.surfelPlaneAt(b + Eigen::Vector3d::Constant(0.5 * s)));
  EXPECT_EQ(grid.numTentative(), 0u);
  // Seen once, then never again within 3 inserts: dropped, the rest untouched.
  grid.insert(plane(c), Eigen::Isometry3d::Identity());
  EXPECT_TRUE(grid.moments(grid.keyOf(c + Eigen::Vector3d::Constant(0.5 * s))));
  for (int k = 0; k < 3; ++k) grid.insert(plane(a), Eigen::Isometry3d::Identity());
  EXPECT_FALSE(grid.moments(grid.keyOf(c + Eigen::Vector3d::Constant(0.5 * s))));
  EXPECT_EQ(grid.numTentative(), 0u);
  EXPECT_EQ(grid.numVoxels(), 2u);
  EXPECT_EQ(grid.numSurfels(), 2u);
}

// RangeImage (core/range_image.hpp): the nearest return per direction; a point is seen through
// only when every return around its direction is more than the margin beyond it.
TEST(RangeImage, SeesThroughFreeSpaceOnlyInFrontOfWhatItHit) {
  PointVector wall;  // x = 10, 6 m wide, 3 m high, a point every 5 cm
  for (double y = -3.0; y <= 3.0; y += 0.05)
    for (double z = -1.0; z <= 2.0; z += 0.05) wall.emplace_back(10.f, float(y), float(z));
  wall.emplace_back(std::nanf(""), 0.f, 0.f);  // skipped
  wall.emplace_back(0.f, 0.f, 0.f);
  RangeImage image;
  image.build(wall);
  EXPECT_TRUE(image.seenThrough(Eigen::Vector3d(5.0, 0.3, 0.2), 1.0));    // free space
  EXPECT_FALSE(image.seenThrough(Eigen::Vector3d(9.5, 0.3, 0.2), 1.0));   // within the margin
  EXPECT_FALSE(image.seenThrough(Eigen::Vector3d(10.0, 0.3, 0.2), 1.0));  // the wall itself
  EXPECT_FALSE(image.seenThrough(Eigen::Vector3d(14.0, 0.3, 0.2), 1.0));  // hidden behind it
  EXPECT_FALSE(image.seenThrough(Eigen::Vector3d(-5.0, 0.3, 0.2), 1.0));  // no return there
  EXPECT_FALSE(image.seenThrough(Eigen::Vector3d(5.0, 3.0, 0.2), 1.0));  // past its edge: no return
  EXPECT_FALSE(image.seenThrough(Eigen::Vector3d(0.0, 0.0, 0.0), 1.0));
  EXPECT_FALSE(image.seenThrough(Eigen::Vector3d(std::nan(""), 0.0, 0.0), 1.0));
  // A point a denormal away from the origin (the fuzzer's: h/m overflowed, 0·inf was NaN).
  EXPECT_FALSE(image.seenThrough(Eigen::Vector3d(1e-42, 0.0, 0.0), 1.0));
  RangeImage tiny;
  tiny.build({Eigen::Vector3f(1e-42f, 0.f, 0.f), Eigen::Vector3f(0.f, 1e-40f, 0.f)});
  EXPECT_FALSE(tiny.seenThrough(Eigen::Vector3d(0.0, 1e-40, 0.0), 1.0));
}

// RangeImage::build (four points at a time under SSE2) and buildPortable (one at a time) make the
// same image, bit for bit: random directions and ranges, and every edge of binOf (the faces'
// diagonals, ±0, a denormal, non-finite coordinates, a sum that overflows, counts not a multiple
// of 4).
TEST(RangeImage, FourAtATimeIsBitIdenticalToOneAtATime) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> dir(-1.f, 1.f), range(0.f, 120.f);
  PointVector pts;
  for (int i = 0; i < 200000; ++i) {
    Eigen::Vector3f d(dir(rng), dir(rng), dir(rng));
    if (i % 7 == 0) d.z() *= 0.05f;  // near the horizon, as a sweep is
    pts.push_back(d * range(rng));
  }
  const float inf = std::numeric_limits<float>::infinity(), nan = std::nanf("");
  const float big = std::numeric_limits<float>::max();
  for (const Eigen::Vector3f& e :
       {Eigen::Vector3f(1, 1, 1), Eigen::Vector3f(-1, 1, -1), Eigen::Vector3f(2, -2, 0.5f),
        Eigen::Vector3f(0.5f, 3, -3), Eigen::Vector3f(-0.f, 0.f, 5), Eigen::Vector3f(0, 0, -0.f),
        Eigen::Vector3f(0.f, -0.f, 0.f), Eigen::Vector3f(1e-42f, 0, 0),
        Eigen::Vector3f(1e-6f, 0, 0), Eigen::Vector3f(nan, 1, 1), Eigen::Vector3f(1, inf, 1),
        Eigen::Vector3f(1, 1, -inf), Eigen::Vector3f(big, big, 1), Eigen::Vector3f(big, -big, 1),
        Eigen::Vector3f(4, 1e-30f, -4), Eigen::Vector3f(-7, 7, 7)}) {
    pts.push_back(e);
  }
  for (std::size_t n :
       {pts.size(), pts.size() - 1, pts.size() - 2, pts.size() - 3, std::size_t{3}}) {
    const PointVector sub(pts.begin(), pts.begin() + static_cast<std::ptrdiff_t>(n));
    RangeImage a, b;
    a.build(sub);
    b.buildPortable(sub);
    ASSERT_EQ(a.squaredRanges().size(), b.squaredRanges().size());
    EXPECT_EQ(std::memcmp(a.squaredRanges().data(), b.squaredRanges().data(),
                          a.squaredRanges().size() * sizeof(float)),
              0)
        << n << " points";
  }
  // The edge cases alone, at every position modulo 4.
  for (std::size_t shift = 0; shift < 4; ++shift) {
    PointVector sub(pts.begin(), pts.begin() + static_cast<std::ptrdiff_t>(shift));
    sub.insert(sub.end(), pts.end() - 16, pts.end());
    RangeImage a, b;
    a.build(sub);
    b.buildPortable(sub);
    EXPECT_EQ(std::memcmp(a.squaredRanges().data(), b.squaredRanges().data(),
                          a.squaredRanges().size() * sizeof(float)),
              0)
        << "shift " << shift;
  }
}

// GridParams::free_space_hold_sweeps: a surface that appears where the sweeps before saw through
// (something moved in between the sensor and a wall) joins the map only after the hold, while a
// surface that was hidden (behind the wall) or never seen joins at its second insert as before.
TEST(VoxelGrid, WhatMovesIntoFreeSpaceIsHeldOutOfTheMap) {
  auto planeX = [](double x, double y0, double y1, double z0, double z1) {
    PointVector p;
    for (double y = y0; y <= y1; y += 0.05)
      for (double z = z0; z <= z1; z += 0.05) p.emplace_back(float(x), float(y), float(z));
    return p;
  };
  const PointVector wall = planeX(10.1, -3.0, 3.0, -1.0, 2.0);
  const PointVector mover = planeX(5.1, 0.05, 0.45, 0.05, 0.45);    // in front of the wall
  const PointVector hidden = planeX(12.1, 0.05, 0.45, 0.05, 0.45);  // behind it
  const PointVector aside = planeX(-6.1, 0.05, 0.45, 0.05, 0.45);   // where nothing was seen
  auto with = [&](PointVector a, const PointVector& b) {
    a.insert(a.end(), b.begin(), b.end());
    return a;
  };
  const Eigen::Vector3d at_mover(5.1, 0.25, 0.25), at_hidden(12.1, 0.25, 0.25),
      at_aside(-6.1, 0.25, 0.25);
  for (const int hold : {0, 5}) {
    SCOPED_TRACE("hold " + std::to_string(hold));
    GridParams gp;
    gp.free_space_hold_sweeps = hold;
    VoxelGrid grid(gp);
    const Eigen::Isometry3d I = Eigen::Isometry3d::Identity();
    for (int k = 0; k < 3; ++k) grid.insert(wall, I);
    EXPECT_FALSE(grid.anyHeld());
    const PointVector scene = with(with(with(wall, mover), hidden), aside);
    grid.insert(scene, I);  // first seen
    grid.insert(scene, I);  // seen again: confirmed, but for what moved in
    auto local = [&](const Eigen::Vector3d& p) {
      return Eigen::Vector3f((p - grid.localOrigin()).cast<float>());
    };
    EXPECT_TRUE(grid.surfelPlaneAt(at_hidden));
    EXPECT_TRUE(grid.surfelPlaneAt(at_aside));
    EXPECT_FALSE(grid.movedInAtLocal(local(at_hidden)));
    if (hold == 0) {
      EXPECT_TRUE(grid.surfelPlaneAt(at_mover));
      EXPECT_FALSE(grid.anyHeld());
      continue;
    }
    EXPECT_FALSE(grid.surfelPlaneAt(at_mover));
    EXPECT_TRUE(grid.anyHeld());
    EXPECT_TRUE(grid.movedInAtLocal(local(at_mover)));
    EXPECT_FALSE(grid.movedInAtLocal(local(at_aside)));
    // Its column too (the ground it stands on), not the next one but where that is outside the
    // map and was seen through (no voxel there: in front of the wall); behind the wall, or on it,
    // nothing moved in.
    EXPECT_TRUE(grid.movedInAtLocal(local(at_mover - Eigen::Vector3d(0.0, 0.0, 1.0))));
    EXPECT_TRUE(grid.movedInAtLocal(local(Eigen::Vector3d(7.3, -1.2, 0.7))));
    EXPECT_FALSE(grid.movedInAtLocal(local(Eigen::Vector3d(13.3, -1.2, 0.7))));
    EXPECT_FALSE(grid.movedInAtLocal(local(Eigen::Vector3d(10.1, -1.2, 0.7))));
    EXPECT_FALSE(grid.movedInAtLocal(local(Eigen::Vector3d(-7.3, -1.2, 0.7))));
    // Still there after the hold (inserted meanwhile: it stays tentative, not dropped): it joins.
    for (int k = 0; k < hold - 2; ++k) {
      grid.insert(scene, I);
      EXPECT_FALSE(grid.surfelPlaneAt(at_mover)) << k;
    }
    grid.insert(scene, I);
    EXPECT_TRUE(grid.surfelPlaneAt(at_mover));
    EXPECT_FALSE(grid.movedInAtLocal(local(at_mover)));
    EXPECT_FALSE(grid.anyHeld());
    // A held voxel nothing lands in any more is dropped as any tentative one.
    VoxelGrid again(gp);
    for (int k = 0; k < 3; ++k) again.insert(wall, I);
    again.insert(with(wall, mover), I);
    EXPECT_TRUE(again.moments(again.keyOf(at_mover)));
    for (int k = 0; k < gp.confirm_sweeps; ++k) again.insert(wall, I);
    EXPECT_FALSE(again.moments(again.keyOf(at_mover)));
    EXPECT_TRUE(again.surfelPlaneAt(Eigen::Vector3d(10.1, 0.25, 0.25)));
  }
}
