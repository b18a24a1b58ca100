#include "ll3d_aligner/core/closed_form.hpp"

#include <Eigen/Eigenvalues>
#include <cmath>

namespace ll3d_aligner {

void CorrespondenceSums::merge(const CorrespondenceSums& other) {
  sum_r += other.sum_r;
  sum_p += other.sum_p;
  sum_rp += other.sum_rp;
  count += other.count;
}

Eigen::Matrix3d CorrespondenceSums::M() const {
  // Origin-relative r: M is unchanged by shifting every r_i (eq. 34 is centred).
  const double n = static_cast<double>(count);
  const Eigen::Vector3d r_bar = sum_r / n;
  const Eigen::Vector3d p_bar = sum_p / n;
  return sum_rp / n - r_bar * p_bar.transpose();
}

Eigen::Matrix4d buildQ(const Eigen::Matrix3d& M) {
  // Algorithm 1 line 9; the coefficients of eq. 37 with q = (w, v1, v2, v3). M is 1-based in the
  // formulation: M_jk here is M(j-1, k-1).
  const double m11 = M(0, 0), m12 = M(0, 1), m13 = M(0, 2);
  const double m21 = M(1, 0), m22 = M(1, 1), m23 = M(1, 2);
  const double m31 = M(2, 0), m32 = M(2, 1), m33 = M(2, 2);
  Eigen::Matrix4d Q;
  Q << m11 + m22 + m33, m32 - m23, m13 - m31, m21 - m12,  //
      m32 - m23, m11 - m22 - m33, m12 + m21, m13 + m31,   //
      m13 - m31, m12 + m21, -m11 + m22 - m33, m23 + m32,  //
      m21 - m12, m13 + m31, m23 + m32, -m11 - m22 + m33;
  return Q;
}

Eigen::Quaterniond largestEigenQuaternion(const Eigen::Matrix4d& Q) {
  // Lemma 2: the unit maximizer of qᵀQq is the eigenvector of the largest eigenvalue.
  // SelfAdjointEigenSolver sorts eigenvalues increasingly.
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d> es(Q);
  const Eigen::Vector4d q = es.eigenvectors().col(3);
  Eigen::Quaterniond out(q(0), q(1), q(2), q(3));
  out.normalize();
  if (out.w() < 0.0) out.coeffs() *= -1.0;  // q and −q are the same rotation
  return out;
}

Eigen::Isometry3d solveStep(const CorrespondenceSums& sums, const Eigen::Isometry3d& T_star,
                            const PitchRollRegularizer* reg) {
  if (sums.count == 0) return T_star;  // Algorithm 1 lines 1-4: I = ∅.
  Eigen::Matrix3d M = sums.M();
  if (reg != nullptr && reg->weight > 0.0) {
    // eq. 14: λ ← λN/(2|I|); eq. 15: M_3j ← M_3j + λ u_j (the last row gains λ ẑ uᵀ, eq. 12).
    const double lambda = reg->weight * static_cast<double>(reg->num_points) /
                          (2.0 * static_cast<double>(sums.count));
    M.row(2) += lambda * reg->up_in_cloud.transpose();
  }
  const Eigen::Quaterniond q = largestEigenQuaternion(buildQ(M));
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = q.toRotationMatrix();                           // line 11, eq. 35
  T.translation() = sums.meanR() - T.linear() * sums.meanP();  // line 12, eq. 29-30
  return T;
}

Eigen::Quaterniond levellingRotation(const Eigen::Vector3d& up_in_cloud) {
  const Eigen::Vector3d u = up_in_cloud.normalized();
  if (u.z() < 0.0) {
    // Eigen's FromTwoVectors loses precision for nearly opposite vectors (its quaternion is then
    // off unit by up to 1e-4; found by fuzz_sweep): turn by π about an axis ⟂ u first, which maps
    // u to −u in the upper half, then level −u, which is well conditioned.
    const Eigen::Vector3d other =
        std::abs(u.x()) < 0.9 ? Eigen::Vector3d::UnitX() : Eigen::Vector3d::UnitY();
    const Eigen::Quaterniond flip(Eigen::AngleAxisd(M_PI, u.cross(other).normalized()));
    return (Eigen::Quaterniond::FromTwoVectors(-u, Eigen::Vector3d::UnitZ()) * flip).normalized();
  }
  return Eigen::Quaterniond::FromTwoVectors(u, Eigen::Vector3d::UnitZ()).normalized();
}

}  // namespace ll3d_aligner
