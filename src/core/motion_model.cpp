#include "ll3d_aligner/core/motion_model.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <limits>

namespace ll3d_aligner {
namespace {

Eigen::Matrix3d skew(const Eigen::Vector3d& v) {
  Eigen::Matrix3d S;
  S << 0.0, -v.z(), v.y(), v.z(), 0.0, -v.x(), -v.y(), v.x(), 0.0;
  return S;
}

double largestEigenvalue(const Eigen::Matrix3d& C) {
  return Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d>(C, Eigen::EigenvaluesOnly)
      .eigenvalues()
      .maxCoeff();
}

}  // namespace

Eigen::Vector3d logSO3(const Eigen::Matrix3d& R) {
  const Eigen::AngleAxisd aa(R);
  return aa.angle() * aa.axis();
}

Eigen::Matrix3d expSO3(const Eigen::Vector3d& w) {
  const double a = w.norm();
  if (a < 1e-12) return Eigen::Matrix3d::Identity() + skew(w);
  return Eigen::AngleAxisd(a, w / a).toRotationMatrix();
}

void MotionModel::reset(const Eigen::Isometry3d& pose, const Matrix6d& pose_cov,
                        const Vector6d& twist, const Matrix6d& twist_cov) {
  pose_ = pose;
  twist_ = twist;
  P_.setZero();
  P_.topLeftCorner<6, 6>() = pose_cov;
  P_.bottomRightCorner<6, 6>() = twist_cov;
}

void MotionModel::predict(double dt, const ProcessNoise& q) {
  if (!(dt > 0.0)) return;
  const Eigen::Vector3d w = twist_.head<3>(), v = twist_.tail<3>();
  const Eigen::Matrix3d R = pose_.linear();
  const Eigen::Matrix3d R_mid = R * expSO3(0.5 * dt * w);
  const Eigen::Matrix3d R_end = R * expSO3(dt * w);
  const Eigen::Vector3d step = R_mid * (v * dt);  // grid frame
  pose_.translation() += step;
  pose_.linear() = R_end;
  // Linearized error propagation: δθ' = δθ + R_end δω dt; δp' = δp − [step]× δθ
  // − R_mid [v dt]× δω dt/2 + R_mid δv dt; the twist errors are constant.
  Matrix12d F = Matrix12d::Identity();
  F.block<3, 3>(0, 6) = R_end * dt;
  F.block<3, 3>(3, 0) = -skew(step);
  F.block<3, 3>(3, 6) = -R_mid * skew(v * dt) * (0.5 * dt);
  F.block<3, 3>(3, 9) = R_mid * dt;
  // A constant acceleration over the interval, of σ q: the twist changes by a·dt, the pose by
  // a·dt²/2 (rotated as the step).
  Eigen::Matrix<double, 12, 6> G = Eigen::Matrix<double, 12, 6>::Zero();
  G.block<3, 3>(0, 0) = R_end * (0.5 * dt);
  G.block<3, 3>(3, 3) = R_mid * (0.5 * dt);
  G.block<3, 3>(6, 0).setIdentity();
  G.block<3, 3>(9, 3).setIdentity();
  Vector6d a;
  a << q.angular_acceleration, q.angular_acceleration, q.angular_acceleration, q.acceleration,
      q.lateral_acceleration, q.lateral_acceleration;
  const Vector6d var = (a * dt).cwiseAbs2();
  P_ = F * P_ * F.transpose() + G * var.asDiagonal() * G.transpose();
  P_ = 0.5 * (P_ + P_.transpose());
}

template <int M>
double MotionModel::update(const Eigen::Matrix<double, M, 1>& nu,
                           const Eigen::Matrix<double, M, 12>& H,
                           const Eigen::Matrix<double, M, M>& cov, bool apply) {
  using MatM = Eigen::Matrix<double, M, M>;
  const MatM S = H * P_ * H.transpose() + cov;
  const Eigen::LDLT<MatM> ldlt(S);
  if (ldlt.info() != Eigen::Success) return std::numeric_limits<double>::infinity();
  const double d2 = nu.dot(ldlt.solve(nu));
  if (!apply || !std::isfinite(d2)) return d2;
  // K = P Hᵀ S⁻¹; Joseph form keeps P symmetric positive semi-definite.
  const Eigen::Matrix<double, 12, M> PHt = P_ * H.transpose();
  const Eigen::Matrix<double, 12, M> K = ldlt.solve(PHt.transpose()).transpose();
  inject(K * nu);
  const Matrix12d IKH = Matrix12d::Identity() - K * H;
  P_ = IKH * P_ * IKH.transpose() + K * cov * K.transpose();
  P_ = 0.5 * (P_ + P_.transpose());
  return d2;
}

void MotionModel::inject(const Eigen::Matrix<double, 12, 1>& dx) {
  pose_.linear() = expSO3(dx.head<3>()) * pose_.linear();
  pose_.translation() += dx.segment<3>(3);
  twist_ += dx.tail<6>();
}

Vector6d MotionModel::poseInnovation(const Eigen::Isometry3d& z) const {
  Vector6d nu;
  nu.head<3>() = logSO3(z.linear() * pose_.linear().transpose());
  nu.tail<3>() = z.translation() - pose_.translation();
  return nu;
}

double MotionModel::updatePose(const Eigen::Isometry3d& z, const Matrix6d& cov, bool apply) {
  const Vector6d nu = poseInnovation(z);
  Eigen::Matrix<double, 6, 12> H = Eigen::Matrix<double, 6, 12>::Zero();
  H.leftCols<6>().setIdentity();
  return update<6>(nu, H, cov, apply);
}

double MotionModel::updateTwist(const Vector6d& z, const Matrix6d& cov, bool apply) {
  // Only the components with a finite variance are measured.
  int idx[6], m = 0;
  for (int i = 0; i < 6; ++i)
    if (std::isfinite(cov(i, i))) idx[m++] = i;
  if (m == 0) return 0.0;
  Eigen::MatrixXd Hd = Eigen::MatrixXd::Zero(m, 12), Cd(m, m);
  Eigen::VectorXd nu(m);
  for (int r = 0; r < m; ++r) {
    Hd(r, 6 + idx[r]) = 1.0;
    nu(r) = z(idx[r]) - twist_(idx[r]);
    for (int c = 0; c < m; ++c) Cd(r, c) = cov(idx[r], idx[c]);
  }
  // (Dynamic size: at most 6 rows.)
  const Eigen::MatrixXd S = Hd * P_ * Hd.transpose() + Cd;
  const Eigen::LDLT<Eigen::MatrixXd> ldlt(S);
  if (ldlt.info() != Eigen::Success) return std::numeric_limits<double>::infinity();
  const double d2 = nu.dot(ldlt.solve(nu));
  if (!apply || !std::isfinite(d2)) return d2;
  const Eigen::MatrixXd K = ldlt.solve((P_ * Hd.transpose()).transpose()).transpose();
  inject(K * nu);
  const Matrix12d IKH = Matrix12d::Identity() - K * Hd;
  P_ = IKH * P_ * IKH.transpose() + K * Cd * K.transpose();
  P_ = 0.5 * (P_ + P_.transpose());
  return d2;
}

void MotionModel::anchorPose() {
  P_.topRows<6>().setZero();
  P_.leftCols<6>().setZero();
}

void MotionModel::inflateTwist(const Matrix6d& twist_cov) {
  // Keep the cross-covariances only where the twist's variance does not grow.
  for (int i = 0; i < 6; ++i) {
    const double target = twist_cov(i, i);
    if (P_(6 + i, 6 + i) >= target) continue;
    const double s = P_(6 + i, 6 + i) > 0.0 ? std::sqrt(target / P_(6 + i, 6 + i)) : 0.0;
    if (s > 0.0) {
      P_.row(6 + i) *= s;
      P_.col(6 + i) *= s;
    } else {
      P_.row(6 + i).setZero();
      P_.col(6 + i).setZero();
      P_(6 + i, 6 + i) = target;
    }
  }
}

double MotionModel::positionSigma() const {
  return std::sqrt(std::max(0.0, largestEigenvalue(P_.block<3, 3>(3, 3))));
}
double MotionModel::rotationSigma() const {
  return std::sqrt(std::max(0.0, largestEigenvalue(P_.block<3, 3>(0, 0))));
}

Matrix6d alignmentCovariance(const Matrix6d& information, double sigma, double effective_points,
                             double bias, double length) {
  const Eigen::SelfAdjointEigenSolver<Matrix6d> es(information);
  Vector6d var;
  for (int i = 0; i < 6; ++i) {
    // A direction no point constrains gets a variance far beyond any motion (its gain is 0).
    const double l = std::max(es.eigenvalues()(i), 1e-9);
    var(i) = sigma * sigma / (effective_points * l) + bias * bias / (l * l);
  }
  const Matrix6d cov_xi = es.eigenvectors() * var.asDiagonal() * es.eigenvectors().transpose();
  // ξ = (ω·L, τ) → (ω, τ).
  Vector6d s;
  s << 1.0 / length, 1.0 / length, 1.0 / length, 1.0, 1.0, 1.0;
  Matrix6d cov = s.asDiagonal() * cov_xi * s.asDiagonal();
  return 0.5 * (cov + cov.transpose());
}

}  // namespace ll3d_aligner
