// The closed-form ICP step of the formulation (Algorithm 1, eq. 26-40) and its pitch/roll
// regularized variant (eq. 7-15).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <cstddef>

namespace ll3d_aligner {

/// Sufficient statistics of one fixed association {(r_i, p_i) : i in I} (Algorithm 1, lines 5-7).
/// r_i is accumulated relative to `origin` (any point near the r_i): M (line 8) is invariant to
/// that shift and the sums stay well conditioned far from the grid's origin.
struct CorrespondenceSums {
  explicit CorrespondenceSums(const Eigen::Vector3d& origin = Eigen::Vector3d::Zero())
      : origin(origin) {}

  void add(const Eigen::Vector3d& r, const Eigen::Vector3d& p) {
    const Eigen::Vector3d rl = r - origin;
    sum_r += rl;
    sum_p += p;
    sum_rp.noalias() += rl * p.transpose();
    ++count;
  }
  void merge(const CorrespondenceSums& other);  // `other` must share the origin

  Eigen::Vector3d meanR() const { return origin + sum_r / static_cast<double>(count); }
  Eigen::Vector3d meanP() const { return sum_p / static_cast<double>(count); }
  /// M = M_rp - r̄ p̄ᵀ = 1/|I| Σ (r_i - r̄)(p_i - p̄)ᵀ (Algorithm 1 line 8, eq. 34).
  Eigen::Matrix3d M() const;

  Eigen::Vector3d origin;
  Eigen::Vector3d sum_r = Eigen::Vector3d::Zero();
  Eigen::Vector3d sum_p = Eigen::Vector3d::Zero();
  Eigen::Matrix3d sum_rp = Eigen::Matrix3d::Zero();
  std::size_t count = 0;  // |I|
};

/// The 4x4 symmetric Q of Algorithm 1 line 9, such that qᵀQq = tr(M R(q)ᵀ) for q = (w, v)
/// (eq. 37).
Eigen::Matrix4d buildQ(const Eigen::Matrix3d& M);

/// Unit quaternion maximizing qᵀQq: the eigenvector of Q's largest eigenvalue (Lemma 2, line 10).
Eigen::Quaterniond largestEigenQuaternion(const Eigen::Matrix4d& Q);

/// The pitch/roll regularizer of eq. 7-15: weight λ (independent of the number of points), the
/// gravity-up direction u = R_L^C ẑ in the cloud frame (eq. 9), and N, the number of points of
/// the cost (eq. 13).
struct PitchRollRegularizer {
  double weight = 0.0;
  Eigen::Vector3d up_in_cloud = Eigen::Vector3d::UnitZ();
  std::size_t num_points = 0;
};

/// One ICP step: the global minimizer T̂ of C*(T) (Theorem 2), or of the regularized C̄* when
/// `reg` is given with a positive weight (λ ← λN/(2|I|), M_3j += λ u_j; eq. 14-15).
/// With I = ∅ it returns T* unchanged (Algorithm 1 lines 1-4).
Eigen::Isometry3d solveStep(const CorrespondenceSums& sums, const Eigen::Isometry3d& T_star,
                            const PitchRollRegularizer* reg = nullptr);

/// ζ(q) = ẑᵀ R(q) u (eq. 11): cosine of the tilt of the cloud's gravity-up in the grid frame.
inline double gravityAlignment(const Eigen::Matrix3d& R_grid_from_cloud,
                               const Eigen::Vector3d& up_in_cloud) {
  return (R_grid_from_cloud * up_in_cloud).z();
}

/// The smallest rotation taking `up_in_cloud` onto ẑ: a level grid_from_cloud rotation for a
/// grid whose z is the gravity frame's z (used to start the grid level).
Eigen::Quaterniond levellingRotation(const Eigen::Vector3d& up_in_cloud);

}  // namespace ll3d_aligner
