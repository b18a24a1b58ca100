#include "ll3d_aligner/core/motion_model.hpp"

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/SVD>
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
  accel_.setZero();
  P_.setZero();
  P_.topLeftCorner<6, 6>() = pose_cov;
  P_.block<6, 6>(6, 6) = twist_cov;
  // An unknown acceleration: what a vehicle does (braking hard, speeding up).
  P_.block<3, 3>(12, 12) = Eigen::Matrix3d::Identity() * 4.0;
}

void MotionModel::predict(double dt, const ProcessNoise& q) {
  if (!(dt > 0.0)) return;
  const Eigen::Vector3d w = twist_.head<3>(), v = twist_.tail<3>();
  const Eigen::Matrix3d R = pose_.linear();
  const Eigen::Matrix3d R_mid = R * expSO3(0.5 * dt * w);
  const Eigen::Matrix3d R_end = R * expSO3(dt * w);
  const Eigen::Vector3d body = v * dt + 0.5 * dt * dt * accel_;  // motion in the body frame
  const Eigen::Vector3d step = R_mid * body;                     // grid frame
  pose_.translation() += step;
  pose_.linear() = R_end;
  twist_.tail<3>() += accel_ * dt;
  // The acceleration fades as a Gauss–Markov process: a ← φ·a, φ = exp(−dt/τ), its variance
  // refilled to the stationary σ².
  const double phi = std::exp(-dt / std::max(1e-3, q.acceleration_time));
  accel_ *= phi;
  const double phi_w =
      q.angular_velocity_time > 0.0 ? std::exp(-dt / q.angular_velocity_time) : 1.0;
  twist_.head<3>() *= phi_w;
  // Linearized error propagation: δθ' = δθ + R_end δω dt; δp' = δp − [step]× δθ
  // − R_mid [body]× δω dt/2 + R_mid δv dt + R_mid δa dt²/2; δv' = δv + δa dt.
  MatrixS F = MatrixS::Identity();
  F.block<3, 3>(0, 6) = R_end * dt;
  F.block<3, 3>(3, 0) = -skew(step);
  F.block<3, 3>(3, 6) = -R_mid * skew(body) * (0.5 * dt);
  F.block<3, 3>(3, 9) = R_mid * dt;
  F.block<3, 3>(3, 12) = R_mid * (0.5 * dt * dt);
  F.block<3, 3>(9, 12) = Eigen::Matrix3d::Identity() * dt;
  F.block<3, 3>(12, 12) = Eigen::Matrix3d::Identity() * phi;
  F.block<3, 3>(6, 6) = Eigen::Matrix3d::Identity() * phi_w;
  // Noise, each a constant over the interval: an angular acceleration (ω changes by α dt, the
  // rotation by α dt²/2) and an acceleration beyond the state's (v by a dt, the position by
  // a dt²/2); and the Gauss–Markov refill of the state's acceleration, σ²(1 − φ²).
  Eigen::Matrix<double, kStates, 6> G = Eigen::Matrix<double, kStates, 6>::Zero();
  G.block<3, 3>(0, 0) = R_end * (0.5 * dt);
  G.block<3, 3>(6, 0).setIdentity();
  G.block<3, 3>(3, 3) = R_mid * (0.5 * dt);
  G.block<3, 3>(9, 3).setIdentity();
  Vector6d sd;
  sd << q.angular_acceleration, q.angular_acceleration, q.angular_acceleration, q.acceleration,
      q.lateral_acceleration, q.lateral_acceleration;
  const Vector6d var = (sd * dt).cwiseAbs2();
  P_ = F * P_ * F.transpose() + G * var.asDiagonal() * G.transpose();
  const Eigen::Vector3d sa(q.acceleration_sigma, q.lateral_acceleration_sigma,
                           q.lateral_acceleration_sigma);
  P_.block<3, 3>(12, 12).diagonal() += sa.cwiseAbs2() * (1.0 - phi * phi);
  if (phi_w < 1.0) {
    P_.block<3, 3>(6, 6).diagonal().array() +=
        q.angular_velocity_sigma * q.angular_velocity_sigma * (1.0 - phi_w * phi_w);
  }
  P_ = 0.5 * (P_ + P_.transpose());
}

double MotionModel::update(const Eigen::VectorXd& nu, const Eigen::MatrixXd& H,
                           const Eigen::MatrixXd& cov, bool apply) {
  const Eigen::MatrixXd S = H * P_ * H.transpose() + cov;
  const Eigen::LDLT<Eigen::MatrixXd> ldlt(S);
  if (ldlt.info() != Eigen::Success) return std::numeric_limits<double>::infinity();
  const double d2 = nu.dot(ldlt.solve(nu));
  if (!apply || !std::isfinite(d2)) return d2;
  // K = P Hᵀ S⁻¹; Joseph form keeps P symmetric positive semi-definite.
  const Eigen::MatrixXd K = ldlt.solve((P_ * H.transpose()).transpose()).transpose();
  inject(K * nu);
  const MatrixS IKH = MatrixS::Identity() - K * H;
  P_ = IKH * P_ * IKH.transpose() + K * cov * K.transpose();
  P_ = 0.5 * (P_ + P_.transpose());
  return d2;
}

void MotionModel::inject(const VectorS& dx) {
  pose_.linear() = expSO3(dx.head<3>()) * pose_.linear();
  pose_.translation() += dx.segment<3>(3);
  twist_ += dx.segment<6>(6);
  accel_ += dx.tail<3>();
}

Vector6d MotionModel::poseInnovation(const Eigen::Isometry3d& z) const {
  Vector6d nu;
  nu.head<3>() = logSO3(z.linear() * pose_.linear().transpose());
  nu.tail<3>() = z.translation() - pose_.translation();
  return nu;
}

double MotionModel::updatePose(const Eigen::Isometry3d& z, const Matrix6d& cov, bool apply) {
  Eigen::MatrixXd H = Eigen::MatrixXd::Zero(6, kStates);
  H.leftCols<6>().setIdentity();
  return update(poseInnovation(z), H, cov, apply);
}

double MotionModel::updateTwist(const Vector6d& z, const Matrix6d& cov, bool apply) {
  // Only the components with a finite variance are measured.
  int idx[6], m = 0;
  for (int i = 0; i < 6; ++i)
    if (std::isfinite(cov(i, i))) idx[m++] = i;
  if (m == 0) return 0.0;
  Eigen::MatrixXd H = Eigen::MatrixXd::Zero(m, kStates), C(m, m);
  Eigen::VectorXd nu(m);
  for (int r = 0; r < m; ++r) {
    H(r, 6 + idx[r]) = 1.0;
    nu(r) = z(idx[r]) - twist_(idx[r]);
    for (int c = 0; c < m; ++c) C(r, c) = cov(idx[r], idx[c]);
  }
  return update(nu, H, C, apply);
}

void MotionModel::takePoseAndAngularVelocity(const MotionModel& other) {
  constexpr int kTaken = 9;  // rotation, position, ω: the first nine states
  pose_ = other.pose_;
  twist_.head<3>() = other.twist_.head<3>();
  P_.topLeftCorner<kTaken, kTaken>() = other.P_.topLeftCorner<kTaken, kTaken>();
  P_.topRightCorner<kTaken, kStates - kTaken>().setZero();
  P_.bottomLeftCorner<kStates - kTaken, kTaken>().setZero();
}

void MotionModel::anchorPose() {
  P_.topRows<6>().setZero();
  P_.leftCols<6>().setZero();
}

void MotionModel::transformFrame(const Eigen::Isometry3d& T) {
  pose_ = T * pose_;
  pose_.makeAffine();
  MatrixS J = MatrixS::Identity();
  J.topLeftCorner<3, 3>() = T.linear();
  J.block<3, 3>(3, 3) = T.linear();
  P_ = J * P_ * J.transpose();
}

void MotionModel::inflateTwist(const Matrix6d& twist_cov) {
  // A component widened is forgotten: uncorrelated with the rest (a correlation kept while its
  // variance grows would let a later measurement of another component move it far).
  for (int i = 0; i < 6; ++i) {
    const int k = 6 + i;
    const double target = twist_cov(i, i);
    if (P_(k, k) >= target) continue;
    P_.row(k).setZero();
    P_.col(k).setZero();
    P_(k, k) = target;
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
  // Positive semi-definite: its SVD is its eigen-decomposition.
  const Eigen::JacobiSVD<Matrix6d> svd(information, Eigen::ComputeFullU);
  Vector6d var;
  for (int i = 0; i < 6; ++i) {
    // A direction no point constrains gets a variance far beyond any motion (its gain is 0).
    const double l = std::max(svd.singularValues()(i), 1e-9);
    var(i) = sigma * sigma / (effective_points * l) + bias * bias / (l * l);
  }
  const Matrix6d& U = svd.matrixU();
  const Matrix6d cov_xi = U * var.asDiagonal() * U.transpose();
  // ξ = (ω·L, τ) → (ω, τ).
  Vector6d s;
  s << 1.0 / length, 1.0 / length, 1.0 / length, 1.0, 1.0, 1.0;
  Matrix6d cov = s.asDiagonal() * cov_xi * s.asDiagonal();
  return 0.5 * (cov + cov.transpose());
}

Matrix6d measuredAlignmentCovariance(const Matrix6d& information, const Matrix6d& scatter,
                                     double scale, double bias, double gravity_weight,
                                     double gravity_sigma, double length) {
  const double g = gravity_weight / (2.0 * length * length);
  Matrix6d H = 0.5 * (information + information.transpose());
  H(0, 0) += g;
  H(1, 1) += g;
  const Eigen::SelfAdjointEigenSolver<Matrix6d> es(H);
  Vector6d inv;
  for (int i = 0; i < 6; ++i) inv(i) = 1.0 / std::max(es.eigenvalues()(i), 1e-9);
  const Matrix6d A = es.eigenvectors() * inv.asDiagonal() * es.eigenvectors().transpose();
  Matrix6d meat = scale * scatter;
  meat.diagonal().array() += bias * bias;
  const double gs = g * gravity_sigma * length;
  meat(0, 0) += gs * gs;
  meat(1, 1) += gs * gs;
  const Matrix6d cov_xi = A * meat * A;
  // ξ = (ω·L, τ) → (ω, τ).
  Vector6d s;
  s << 1.0 / length, 1.0 / length, 1.0 / length, 1.0, 1.0, 1.0;
  const Matrix6d cov = s.asDiagonal() * cov_xi * s.asDiagonal();
  return 0.5 * (cov + cov.transpose());
}

std::vector<Vector6d> weakDirections(const Matrix6d& information, double ratio) {
  // For a positive semi-definite matrix the SVD is the eigen-decomposition (singular values in
  // decreasing order).
  const Eigen::JacobiSVD<Matrix6d> svd(information, Eigen::ComputeFullU);
  const Vector6d l = svd.singularValues();
  std::vector<Vector6d> out;
  for (int i = 0; i < 6; ++i) {
    if (l(i) < ratio * l(0)) out.push_back(svd.matrixU().col(i));
  }
  return out;
}

}  // namespace ll3d_aligner
