#include "ll3d_aligner/sim/scene.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>

namespace ll3d_aligner {
namespace sim {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

double raycastBox(const Box& b, const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
  const double c = std::cos(b.yaw), s = std::sin(b.yaw);
  const Eigen::Vector3d rel = o - b.centre;
  // Into the box frame (rotate by −yaw).
  const Eigen::Vector3d lo(c * rel.x() + s * rel.y(), -s * rel.x() + c * rel.y(), rel.z());
  const Eigen::Vector3d ld(c * d.x() + s * d.y(), -s * d.x() + c * d.y(), d.z());
  double t0 = -kInf, t1 = kInf;
  for (int i = 0; i < 3; ++i) {
    if (std::abs(ld(i)) < 1e-12) {
      if (std::abs(lo(i)) > b.half_size(i)) return -1.0;
      continue;
    }
    double a = (-b.half_size(i) - lo(i)) / ld(i), bb = (b.half_size(i) - lo(i)) / ld(i);
    if (a > bb) std::swap(a, bb);
    t0 = std::max(t0, a);
    t1 = std::min(t1, bb);
    if (t0 > t1) return -1.0;
  }
  return t0 > 1e-9 ? t0 : -1.0;  // origins inside a box see nothing of it
}

double raycastCylinder(const Cylinder& c, const Eigen::Vector3d& o, const Eigen::Vector3d& d) {
  const double ox = o.x() - c.centre.x(), oy = o.y() - c.centre.y();
  const double a = d.x() * d.x() + d.y() * d.y();
  double best = kInf;
  if (a > 1e-12) {
    const double b = ox * d.x() + oy * d.y();
    const double cc = ox * ox + oy * oy - c.radius * c.radius;
    const double disc = b * b - a * cc;
    if (disc >= 0.0) {
      const double t = (-b - std::sqrt(disc)) / a;
      const double z = o.z() + t * d.z();
      if (t > 1e-9 && z >= c.z_min && z <= c.z_max) best = t;
    }
  }
  if (std::abs(d.z()) > 1e-12) {  // top cap
    const double t = (c.z_max - o.z()) / d.z();
    const double x = ox + t * d.x(), y = oy + t * d.y();
    if (t > 1e-9 && x * x + y * y <= c.radius * c.radius) best = std::min(best, t);
  }
  return best < kInf ? best : -1.0;
}

}  // namespace

void Scene::setGround(std::function<double(double, double)> height, double max_height) {
  ground_kind_ = GroundKind::kHeightField;
  height_ = std::move(height);
  max_height_ = max_height;
}
void Scene::setFlatGround(double z) {
  ground_kind_ = GroundKind::kFlat;
  flat_z_ = z;
}
void Scene::removeGround() { ground_kind_ = GroundKind::kNone; }

double Scene::groundHeight(double x, double y) const {
  switch (ground_kind_) {
    case GroundKind::kFlat:
      return flat_z_;
    case GroundKind::kHeightField:
      return height_(x, y);
    default:
      return -kInf;
  }
}

double Scene::raycast(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double max_range) const {
  double best = kInf;
  if (ground_kind_ == GroundKind::kFlat) {
    if (d.z() < -1e-12) {
      const double t = (flat_z_ - o.z()) / d.z();
      if (t > 0.0) best = t;
    }
  } else if (ground_kind_ == GroundKind::kHeightField) {
    // March until the ray goes below the ground, then bisect.
    if (!(d.z() >= 0.0 && o.z() > max_height_)) {
      const double step = 0.25;
      double t_prev = 0.0;
      double f_prev = o.z() - height_(o.x(), o.y());
      for (double t = step; t <= max_range + step; t += step * (1.0 + t / 20.0)) {
        const Eigen::Vector3d p = o + t * d;
        if (d.z() >= 0.0 && p.z() > max_height_) break;
        const double f = p.z() - height_(p.x(), p.y());
        if (f_prev > 0.0 && f <= 0.0) {
          double lo = t_prev, hi = t;
          for (int k = 0; k < 30; ++k) {
            const double mid = 0.5 * (lo + hi);
            const Eigen::Vector3d q = o + mid * d;
            (q.z() - height_(q.x(), q.y()) > 0.0 ? lo : hi) = mid;
          }
          best = 0.5 * (lo + hi);
          break;
        }
        t_prev = t;
        f_prev = f;
      }
    }
  }
  for (const Box& b : boxes_) {
    const double t = raycastBox(b, o, d);
    if (t > 0.0 && t < best) best = t;
  }
  for (const Cylinder& c : cylinders_) {
    const double t = raycastCylinder(c, o, d);
    if (t > 0.0 && t < best) best = t;
  }
  return best <= max_range ? best : -1.0;
}

double Scene::distanceToSurface(const Eigen::Vector3d& p) const {
  double best = kInf;
  if (ground_kind_ != GroundKind::kNone) best = std::abs(p.z() - groundHeight(p.x(), p.y()));
  for (const Box& b : boxes_) {
    const double c = std::cos(b.yaw), s = std::sin(b.yaw);
    const Eigen::Vector3d rel = p - b.centre;
    const Eigen::Vector3d l(c * rel.x() + s * rel.y(), -s * rel.x() + c * rel.y(), rel.z());
    const Eigen::Vector3d q = l.cwiseAbs() - b.half_size;
    const double outside = q.cwiseMax(0.0).norm();
    const double inside = std::min(q.maxCoeff(), 0.0);
    best = std::min(best, std::abs(outside + inside));
  }
  for (const Cylinder& cy : cylinders_) {
    const double r = std::hypot(p.x() - cy.centre.x(), p.y() - cy.centre.y());
    const double dr = r - cy.radius;
    const double dz = std::max(cy.z_min - p.z(), p.z() - cy.z_max);
    double dist;
    if (dz <= 0.0) {
      dist = dr > 0.0 ? dr : std::max(dr, dz);
    } else {
      dist = std::hypot(std::max(dr, 0.0), dz);
    }
    best = std::min(best, std::abs(dist));
  }
  return best;
}

std::vector<SimPoint> simulateSweep(const Scene& scene, const Eigen::Isometry3d& world_from_sensor,
                                    const LidarModel& m, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, m.range_noise);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  const int n_az = static_cast<int>(std::lround(360.0 / m.azimuth_step_deg));
  std::vector<SimPoint> out;
  out.reserve(static_cast<std::size_t>(n_az) * static_cast<std::size_t>(m.beams));
  const Eigen::Matrix3d R = world_from_sensor.linear();
  const Eigen::Vector3d o = world_from_sensor.translation();
  std::vector<double> ce(static_cast<std::size_t>(m.beams)), se(ce.size());
  for (int b = 0; b < m.beams; ++b) {
    const double e = (m.elevation_min_deg +
                      (m.elevation_max_deg - m.elevation_min_deg) * b / std::max(1, m.beams - 1)) *
                     M_PI / 180.0;
    ce[static_cast<std::size_t>(b)] = std::cos(e);
    se[static_cast<std::size_t>(b)] = std::sin(e);
  }
  for (int a = 0; a < n_az; ++a) {
    const double az = a * 2.0 * M_PI / n_az;
    const double ca = std::cos(az), sa = std::sin(az);
    for (int b = 0; b < m.beams; ++b) {
      const Eigen::Vector3d ds(ce[static_cast<std::size_t>(b)] * ca,
                               ce[static_cast<std::size_t>(b)] * sa,
                               se[static_cast<std::size_t>(b)]);
      const double t = scene.raycast(o, R * ds, m.max_range);
      // Draw noise and dropout for every ray so that the stream stays aligned with the rays.
      const double n = m.range_noise > 0.0 ? noise(rng) : 0.0;
      const double drop = uni(rng);
      if (t < m.min_range || drop < m.dropout) continue;
      const double range = t + n;
      SimPoint sp;
      sp.xyz = (range * ds).cast<float>();
      sp.intensity = static_cast<float>(std::min(255.0, 2000.0 / (1.0 + t)));
      sp.ring = static_cast<std::uint16_t>(b);
      sp.time = static_cast<float>(0.1 * a / n_az);
      out.push_back(sp);
    }
  }
  return out;
}

PointVector sweepPoints(const std::vector<SimPoint>& sweep) {
  PointVector out;
  out.reserve(sweep.size());
  for (const SimPoint& p : sweep) out.push_back(p.xyz);
  return out;
}

Scene makeStructuredScene(std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  Scene s;
  s.setFlatGround(0.0);
  // Facades along a street (x direction) and a cross street (y direction), with gaps.
  for (int i = -4; i <= 4; ++i) {
    const double x = i * 14.0;
    s.addBox({{x, 13.0 + 3.0 * u(rng), 6.0}, {5.0 + 1.5 * u(rng), 2.5, 6.0 + 4.0 * u(rng)}, 0.0});
    s.addBox(
        {{x + 4.0, -14.0 - 3.0 * u(rng), 5.0}, {5.0 + 1.5 * u(rng), 2.5, 5.0 + 3.0 * u(rng)}, 0.0});
  }
  s.addBox({{45.0, 0.0, 8.0}, {2.0, 8.0, 8.0}, 0.0});
  s.addBox({{-42.0, 3.0, 6.0}, {2.0, 6.0, 6.0}, 0.3});
  // Poles along the sidewalks.
  for (int i = -6; i <= 6; ++i) {
    s.addCylinder({{i * 7.0 + 2.0 * u(rng), 8.0}, 0.15, 0.0, 6.0});
    s.addCylinder({{i * 7.0 + 2.0 * u(rng), -8.5}, 0.15, 0.0, 6.0});
  }
  // Parked cars, slightly rotated.
  for (int i = -3; i <= 3; ++i) {
    s.addBox({{i * 11.0 + 3.0, 6.0, 0.75}, {2.2, 0.9, 0.75}, 0.05 * (u(rng) - 0.5)});
    s.addBox({{i * 11.0 - 2.0, -6.5, 0.75}, {2.2, 0.9, 0.75}, 0.05 * (u(rng) - 0.5)});
  }
  return s;
}

}  // namespace sim
}  // namespace ll3d_aligner
