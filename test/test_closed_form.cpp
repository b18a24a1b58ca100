// Exact checks of Algorithm 1, eq. 37, Theorem 2 and the regularized step (eq. 7-15).
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "ll3d_aligner/core/closed_form.hpp"

using namespace ll3d_aligner;

namespace {

struct Pair {
  Eigen::Vector3d r, p;
};

Eigen::Quaterniond randomUnitQuaternion(std::mt19937& rng) {
  std::normal_distribution<double> n(0.0, 1.0);
  Eigen::Quaterniond q(n(rng), n(rng), n(rng), n(rng));
  q.normalize();
  return q;
}

Eigen::Quaterniond randomRotationUpTo(std::mt19937& rng, double max_angle) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::normal_distribution<double> n(0.0, 1.0);
  const Eigen::Vector3d axis = Eigen::Vector3d(n(rng), n(rng), n(rng)).normalized();
  return Eigen::Quaterniond(Eigen::AngleAxisd(max_angle * u(rng), axis));
}

CorrespondenceSums sumsOf(const std::vector<Pair>& pairs) {
  CorrespondenceSums s;
  for (const Pair& c : pairs) s.add(c.r, c.p);
  return s;
}

// C*(T) of eq. 6 without the constant Σ_{i∉I} l² term.
double fixedCost(const std::vector<Pair>& pairs, const Eigen::Isometry3d& T) {
  double c = 0.0;
  for (const Pair& x : pairs) c += (T * x.p - x.r).squaredNorm();
  return c;
}

// The regularized fixed-association cost C̄* of eq. 13 (association term + λN(1 − ζ)).
double regularizedCost(const std::vector<Pair>& pairs, const Eigen::Isometry3d& T, double lambda,
                       std::size_t N, const Eigen::Vector3d& u) {
  return fixedCost(pairs, T) - lambda * static_cast<double>(N) * ((T.linear() * u).z() - 1.0);
}

double angleBetween(const Eigen::Matrix3d& a, const Eigen::Matrix3d& b) {
  return Eigen::AngleAxisd(a * b.transpose()).angle();
}

std::vector<Pair> noisyPairs(std::mt19937& rng, const Eigen::Isometry3d& T, int n, double noise) {
  std::uniform_real_distribution<double> u(-10.0, 10.0);
  std::normal_distribution<double> e(0.0, noise);
  std::vector<Pair> out;
  for (int i = 0; i < n; ++i) {
    Pair c;
    c.p = Eigen::Vector3d(u(rng), u(rng), 0.3 * u(rng));
    c.r = T * c.p + Eigen::Vector3d(e(rng), e(rng), e(rng));
    out.push_back(c);
  }
  return out;
}

}  // namespace

TEST(ClosedForm, RecoversExactTransformFromNoiseFreeCorrespondences) {
  std::mt19937 rng(42);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  double worst_r = 0.0, worst_t = 0.0;
  for (int trial = 0; trial < 500; ++trial) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    // Up to 180°, including exactly 180° about a random axis every 50th trial.
    T.linear() = (trial % 50 == 0 ? Eigen::Quaterniond(Eigen::AngleAxisd(
                                        M_PI, Eigen::Vector3d(u(rng), u(rng), u(rng)).normalized()))
                                  : randomRotationUpTo(rng, M_PI))
                     .toRotationMatrix();
    T.translation() =
        Eigen::Vector3d(u(rng), u(rng), u(rng)).normalized() * 50.0 * std::abs(u(rng));
    const std::vector<Pair> pairs = noisyPairs(rng, T, 50, 0.0);
    const Eigen::Isometry3d Th = solveStep(sumsOf(pairs), Eigen::Isometry3d::Identity());
    worst_r = std::max(worst_r, (Th.linear() - T.linear()).norm() / T.linear().norm());
    worst_t = std::max(worst_t, (Th.translation() - T.translation()).norm() /
                                    std::max(1.0, T.translation().norm()));
  }
  EXPECT_LE(worst_r, 1e-9);
  EXPECT_LE(worst_t, 1e-9);
}

TEST(ClosedForm, EmptyAssociationReturnsInitialTransform) {
  Eigen::Isometry3d T0 = Eigen::Isometry3d::Identity();
  T0.translate(Eigen::Vector3d(1, 2, 3));
  T0.rotate(Eigen::AngleAxisd(0.3, Eigen::Vector3d::UnitZ()));
  const Eigen::Isometry3d T = solveStep(CorrespondenceSums(), T0);
  EXPECT_EQ(T.matrix(), T0.matrix());
}

TEST(ClosedForm, QuadraticFormOfQEqualsTraceOfMRt) {
  // eq. 37: qᵀQq = tr(M R(q)ᵀ) for every unit q and every M.
  std::mt19937 rng(7);
  std::normal_distribution<double> n(0.0, 3.0);
  for (int trial = 0; trial < 2000; ++trial) {
    Eigen::Matrix3d M;
    for (int i = 0; i < 9; ++i) M(i / 3, i % 3) = n(rng);
    const Eigen::Quaterniond q = randomUnitQuaternion(rng);
    const Eigen::Vector4d qv(q.w(), q.x(), q.y(), q.z());
    const double lhs = qv.dot(buildQ(M) * qv);
    const double rhs = (M * q.toRotationMatrix().transpose()).trace();
    ASSERT_NEAR(lhs, rhs, 1e-12 * (1.0 + M.norm())) << "trial " << trial;
  }
}

TEST(ClosedForm, QIsSymmetric) {
  std::mt19937 rng(3);
  std::normal_distribution<double> n(0.0, 1.0);
  Eigen::Matrix3d M;
  for (int i = 0; i < 9; ++i) M(i / 3, i % 3) = n(rng);
  const Eigen::Matrix4d Q = buildQ(M);
  EXPECT_EQ((Q - Q.transpose()).norm(), 0.0);
}

TEST(ClosedForm, Theorem2StepIsGlobalMinimumOfFixedAssociationCost) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  std::normal_distribution<double> small(0.0, 1.0);
  int compared = 0;
  for (int set = 0; set < 10; ++set) {
    Eigen::Isometry3d Ttrue = Eigen::Isometry3d::Identity();
    Ttrue.linear() = randomUnitQuaternion(rng).toRotationMatrix();
    Ttrue.translation() = 20.0 * Eigen::Vector3d(u(rng), u(rng), u(rng));
    // Correspondences that no rigid transform explains exactly (noise of 1 m; outliers).
    std::vector<Pair> pairs = noisyPairs(rng, Ttrue, 40 + 10 * set, 1.0);
    for (int k = 0; k < 5; ++k)
      pairs[k].r += Eigen::Vector3d(30 * u(rng), 30 * u(rng), 30 * u(rng));
    const Eigen::Isometry3d Th = solveStep(sumsOf(pairs), Eigen::Isometry3d::Identity());
    const double c_hat = fixedCost(pairs, Th);
    for (int k = 0; k < 200; ++k) {
      Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
      if (k % 2 == 0) {  // near T̂: perturbations from 1e-6 to 1e-1
        const double scale = std::pow(10.0, -6.0 + 5.0 * (k % 10) / 9.0);
        const Eigen::Vector3d w(small(rng), small(rng), small(rng));
        T.linear() =
            Eigen::AngleAxisd(scale * w.norm(), w.normalized()).toRotationMatrix() * Th.linear();
        T.translation() =
            Th.translation() + scale * Eigen::Vector3d(small(rng), small(rng), small(rng));
      } else {  // far: anywhere
        T.linear() = randomUnitQuaternion(rng).toRotationMatrix();
        T.translation() = 100.0 * Eigen::Vector3d(u(rng), u(rng), u(rng));
      }
      ASSERT_LE(c_hat, fixedCost(pairs, T) * (1.0 + 1e-12)) << "set " << set << " k " << k;
      ++compared;
    }
  }
  EXPECT_GE(compared, 1000);
}

namespace {

// Independent minimizer of the regularized fixed-association cost over SO(3): dense random
// sampling of rotations, then a shrinking pattern search on the rotation vector. The translation
// is solved as the least-squares optimum t = r̄ − R p̄ for each candidate R (eq. 29 needs no
// rotation solver).
Eigen::Isometry3d bruteForceRegularized(const std::vector<Pair>& pairs, double lambda,
                                        std::size_t N, const Eigen::Vector3d& u,
                                        std::mt19937& rng) {
  Eigen::Vector3d rb = Eigen::Vector3d::Zero(), pb = Eigen::Vector3d::Zero();
  for (const Pair& c : pairs) {
    rb += c.r;
    pb += c.p;
  }
  rb /= pairs.size();
  pb /= pairs.size();
  auto withR = [&](const Eigen::Matrix3d& R) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = R;
    T.translation() = rb - R * pb;
    return T;
  };
  auto F = [&](const Eigen::Matrix3d& R) { return regularizedCost(pairs, withR(R), lambda, N, u); };
  Eigen::Matrix3d best = Eigen::Matrix3d::Identity();
  double fbest = F(best);
  for (int k = 0; k < 20000; ++k) {
    const Eigen::Matrix3d R = randomUnitQuaternion(rng).toRotationMatrix();
    const double f = F(R);
    if (f < fbest) {
      fbest = f;
      best = R;
    }
  }
  for (double step = 0.1; step > 1e-11;) {
    bool improved = false;
    for (int axis = 0; axis < 3; ++axis) {
      for (double sgn : {-1.0, 1.0}) {
        const Eigen::Matrix3d R =
            Eigen::AngleAxisd(sgn * step, Eigen::Vector3d::Unit(axis)).toRotationMatrix() * best;
        const double f = F(R);
        if (f < fbest) {
          fbest = f;
          best = R;
          improved = true;
        }
      }
    }
    if (!improved) step *= 0.5;
  }
  return withR(best);
}

}  // namespace

TEST(ClosedForm, RegularizedStepEqualsIndependentMinimizer) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> uu(-1.0, 1.0);
  for (int trial = 0; trial < 6; ++trial) {
    Eigen::Isometry3d Ttrue = Eigen::Isometry3d::Identity();
    Ttrue.linear() = randomRotationUpTo(rng, 0.5).toRotationMatrix();
    Ttrue.translation() = 5.0 * Eigen::Vector3d(uu(rng), uu(rng), uu(rng));
    const std::vector<Pair> pairs = noisyPairs(rng, Ttrue, 60, 0.3);
    // Gravity-up in the cloud frame, tilted from the cloud's z by up to ~20°.
    const Eigen::Vector3d u =
        (Eigen::Vector3d::UnitZ() + 0.35 * Eigen::Vector3d(uu(rng), uu(rng), 0.0)).normalized();
    const std::size_t N = 90;                           // 30 unassociated points
    const double lambda = std::pow(10.0, trial - 2.0);  // 0.01 ... 1000
    PitchRollRegularizer reg{lambda, u, N};
    const Eigen::Isometry3d Th = solveStep(sumsOf(pairs), Eigen::Isometry3d::Identity(), &reg);
    const Eigen::Isometry3d Tb = bruteForceRegularized(pairs, lambda, N, u, rng);
    const double fh = regularizedCost(pairs, Th, lambda, N, u);
    const double fb = regularizedCost(pairs, Tb, lambda, N, u);
    EXPECT_LE(fh, fb * (1.0 + 1e-12)) << "lambda " << lambda;
    EXPECT_LT(angleBetween(Th.linear(), Tb.linear()), 1e-6) << "lambda " << lambda;
    EXPECT_LT((Th.translation() - Tb.translation()).norm(), 1e-5) << "lambda " << lambda;
  }
}

TEST(ClosedForm, RegularizedStepWithZeroWeightEqualsPlainStep) {
  std::mt19937 rng(9);
  const std::vector<Pair> pairs = noisyPairs(rng, Eigen::Isometry3d::Identity(), 30, 0.5);
  PitchRollRegularizer reg{0.0, Eigen::Vector3d(0.1, 0.2, 0.97).normalized(), 100};
  const Eigen::Isometry3d a = solveStep(sumsOf(pairs), Eigen::Isometry3d::Identity(), &reg);
  const Eigen::Isometry3d b = solveStep(sumsOf(pairs), Eigen::Isometry3d::Identity());
  EXPECT_EQ(a.matrix(), b.matrix());
}

TEST(ClosedForm, LargeWeightAlignsGravityWithGridZ) {
  std::mt19937 rng(13);
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = Eigen::AngleAxisd(0.2, Eigen::Vector3d(1, 1, 0).normalized()).toRotationMatrix();
  const std::vector<Pair> pairs = noisyPairs(rng, T, 100, 0.1);
  const Eigen::Vector3d u = Eigen::Vector3d(0.05, -0.08, 1.0).normalized();
  double previous_tilt = M_PI;
  for (double lambda : {1.0, 1e2, 1e4, 1e6, 1e8}) {
    PitchRollRegularizer reg{lambda, u, 100};
    const Eigen::Isometry3d Th = solveStep(sumsOf(pairs), Eigen::Isometry3d::Identity(), &reg);
    const double tilt = std::acos(std::min(1.0, (Th.linear() * u).z()));
    EXPECT_LE(tilt, previous_tilt + 1e-12) << "lambda " << lambda;
    previous_tilt = tilt;
  }
  EXPECT_LT(previous_tilt, 1e-5);  // R·u → ẑ
}

TEST(ClosedForm, LevellingRotationTakesUpToZ) {
  const Eigen::Vector3d u = Eigen::Vector3d(0.1, -0.3, 0.9).normalized();
  EXPECT_LT((levellingRotation(u) * u - Eigen::Vector3d::UnitZ()).norm(), 1e-12);
}
