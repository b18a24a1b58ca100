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

// A uniform in [0, 1) from a 64-bit key (splitmix64): per-ray random numbers that do not depend
// on the order the rays are cast in.
double uniformOf(std::uint64_t key) {
  std::uint64_t z = key + 0x9E3779B97F4A7C15ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  z ^= z >> 31;
  return static_cast<double>(z >> 11) * (1.0 / 9007199254740992.0);
}

// Entry and exit distances of the ray through a vegetation volume, or false.
bool chord(const Vegetation& v, const Eigen::Vector3d& o, const Eigen::Vector3d& d, double* t0,
           double* t1) {
  const double c = std::cos(v.yaw), s = std::sin(v.yaw);
  const Eigen::Vector3d rel = o - v.centre;
  const Eigen::Vector3d lo(c * rel.x() + s * rel.y(), -s * rel.x() + c * rel.y(), rel.z());
  const Eigen::Vector3d ld(c * d.x() + s * d.y(), -s * d.x() + c * d.y(), d.z());
  if (v.ellipsoid) {
    const Eigen::Vector3d so = lo.cwiseQuotient(v.half_size), sd = ld.cwiseQuotient(v.half_size);
    const double a = sd.squaredNorm(), b = so.dot(sd), cc = so.squaredNorm() - 1.0;
    const double disc = b * b - a * cc;
    if (disc <= 0.0 || a <= 0.0) return false;
    const double r = std::sqrt(disc);
    *t0 = (-b - r) / a;
    *t1 = (-b + r) / a;
  } else {
    double a0 = -kInf, a1 = kInf;
    for (int i = 0; i < 3; ++i) {
      if (std::abs(ld(i)) < 1e-12) {
        if (std::abs(lo(i)) > v.half_size(i)) return false;
        continue;
      }
      double a = (-v.half_size(i) - lo(i)) / ld(i), bb = (v.half_size(i) - lo(i)) / ld(i);
      if (a > bb) std::swap(a, bb);
      a0 = std::max(a0, a);
      a1 = std::min(a1, bb);
      if (a0 > a1) return false;
    }
    *t0 = a0;
    *t1 = a1;
  }
  *t0 = std::max(*t0, 0.0);
  return *t1 > *t0;
}

// The porous return of vegetation `v` for the ray `key` (its id mixed in), or a negative value.
double raycastVegetation(const Vegetation& v, std::uint64_t key, const Eigen::Vector3d& o,
                         const Eigen::Vector3d& d) {
  double t0 = 0.0, t1 = 0.0;
  if (!chord(v, o, d, &t0, &t1)) return -1.0;
  if (uniformOf(key) < v.pass_through) return -1.0;
  const double depth = -v.mean_depth * std::log(1.0 - uniformOf(key ^ 0x5851F42D4C957F2Dull));
  return t0 + depth < t1 && t0 + depth > 1e-9 ? t0 + depth : -1.0;
}

std::uint64_t mixKey(std::uint64_t key, std::uint32_t id) {
  return key ^ (static_cast<std::uint64_t>(id) + 1) * 0xD6E8FEB86659FD93ull;
}

}  // namespace

std::vector<BeamError> drawBeamErrors(int beams, std::uint32_t seed) {
  std::mt19937 rng(seed ^ 0xBEA5u);
  std::normal_distribution<double> g(0.0, 1.0);
  std::vector<BeamError> out(static_cast<std::size_t>(std::max(0, beams)));
  for (BeamError& e : out) {
    e.elevation_deg = 0.08 * g(rng);
    e.azimuth_deg = 0.1 * g(rng);
    e.range_bias = 0.02 * g(rng);
    e.range_scale = 0.001 * g(rng);
  }
  return out;
}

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

double Scene::raycastGround(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                            double max_range) const {
  if (ground_kind_ == GroundKind::kFlat) {
    if (d.z() < -1e-12) {
      const double t = (flat_z_ - o.z()) / d.z();
      if (t > 0.0) return t;
    }
    return -1.0;
  }
  if (ground_kind_ != GroundKind::kHeightField) return -1.0;
  if (d.z() >= 0.0 && o.z() > max_height_) return -1.0;
  // Sphere tracing: f(t) = z(t) − h(x(t), y(t)) changes by at most |d_z| + L·|d_xy| per metre,
  // so a step of f / (|d_z| + L·|d_xy|) never crosses the ground.
  const double rate = std::abs(d.z()) + slope_bound_ * std::hypot(d.x(), d.y());
  double t = 0.0;
  for (int k = 0; k < 400 && t <= max_range; ++k) {
    const Eigen::Vector3d p = o + t * d;
    const double f = p.z() - height_(p.x(), p.y());
    if (f < 1e-4) return f < -1e-2 && k == 0 ? -1.0 : t;  // origin under ground: no hit
    if (d.z() >= 0.0 && p.z() > max_height_) return -1.0;
    t += std::max(f / rate, 1e-4);
  }
  return -1.0;
}

double Scene::raycastPrimitive(std::uint32_t id, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                               const std::uint64_t* ray_key) const {
  if (id < boxes_.size()) return raycastBox(boxes_[id], o, d);
  id -= static_cast<std::uint32_t>(boxes_.size());
  if (id < cylinders_.size()) return raycastCylinder(cylinders_[id], o, d);
  if (ray_key == nullptr) return -1.0;
  const std::uint32_t all = static_cast<std::uint32_t>(boxes_.size() + cylinders_.size()) + id;
  return raycastVegetation(vegetation_[id - static_cast<std::uint32_t>(cylinders_.size())],
                           mixKey(*ray_key, all), o, d);
}

double Scene::raycastPrimitivesBrute(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                                     double best, const std::uint64_t* ray_key,
                                     std::uint32_t* id) const {
  const std::size_t n = boxes_.size() + cylinders_.size() + (ray_key ? vegetation_.size() : 0);
  for (std::uint32_t k = 0; k < n; ++k) {
    const double t = raycastPrimitive(k, o, d, ray_key);
    if (t > 0.0 && t < best) {
      best = t;
      *id = k;
    }
  }
  return best;
}

void Scene::buildIndex(double cell) {
  cell_ = cell;
  double x0 = kInf, y0 = kInf, x1 = -kInf, y1 = -kInf;
  auto extend = [&](double cx, double cy, double r) {
    x0 = std::min(x0, cx - r);
    y0 = std::min(y0, cy - r);
    x1 = std::max(x1, cx + r);
    y1 = std::max(y1, cy + r);
  };
  for (const Box& b : boxes_) extend(b.centre.x(), b.centre.y(), b.half_size.head<2>().norm());
  for (const Cylinder& c : cylinders_) extend(c.centre.x(), c.centre.y(), c.radius);
  for (const Vegetation& v : vegetation_)
    extend(v.centre.x(), v.centre.y(), v.half_size.head<2>().norm());
  if (!(x0 < x1)) {
    indexed_ = false;
    return;
  }
  min_x_ = x0;
  min_y_ = y0;
  cells_x_ = static_cast<int>((x1 - x0) / cell_) + 1;
  cells_y_ = static_cast<int>((y1 - y0) / cell_) + 1;
  cells_.assign(static_cast<std::size_t>(cells_x_) * cells_y_, {});
  auto add = [&](std::uint32_t id, double cx, double cy, double r) {
    const int i0 = static_cast<int>((cx - r - min_x_) / cell_),
              i1 = static_cast<int>((cx + r - min_x_) / cell_);
    const int j0 = static_cast<int>((cy - r - min_y_) / cell_),
              j1 = static_cast<int>((cy + r - min_y_) / cell_);
    for (int i = std::max(0, i0); i <= std::min(cells_x_ - 1, i1); ++i)
      for (int j = std::max(0, j0); j <= std::min(cells_y_ - 1, j1); ++j)
        cells_[static_cast<std::size_t>(i) * cells_y_ + j].push_back(id);
  };
  for (std::size_t k = 0; k < boxes_.size(); ++k)
    add(static_cast<std::uint32_t>(k), boxes_[k].centre.x(), boxes_[k].centre.y(),
        boxes_[k].half_size.head<2>().norm());
  for (std::size_t k = 0; k < cylinders_.size(); ++k)
    add(static_cast<std::uint32_t>(boxes_.size() + k), cylinders_[k].centre.x(),
        cylinders_[k].centre.y(), cylinders_[k].radius);
  for (std::size_t k = 0; k < vegetation_.size(); ++k)
    add(static_cast<std::uint32_t>(boxes_.size() + cylinders_.size() + k),
        vegetation_[k].centre.x(), vegetation_[k].centre.y(),
        vegetation_[k].half_size.head<2>().norm());
  indexed_ = true;
}

double Scene::raycastPrimitivesIndexed(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                                       double best, const std::uint64_t* ray_key,
                                       std::uint32_t* hit) const {
  // 2-D DDA over the cells the ray's ground projection crosses, nearest first.
  const double dxy = std::hypot(d.x(), d.y());
  double x = (o.x() - min_x_) / cell_, y = (o.y() - min_y_) / cell_;
  int i = static_cast<int>(std::floor(x)), j = static_cast<int>(std::floor(y));
  const int si = d.x() > 0 ? 1 : -1, sj = d.y() > 0 ? 1 : -1;
  // t (along the 3-D ray) to cross one cell in x / y, and to the first boundary.
  const double tdx = std::abs(d.x()) > 1e-12 ? cell_ / std::abs(d.x()) : kInf;
  const double tdy = std::abs(d.y()) > 1e-12 ? cell_ / std::abs(d.y()) : kInf;
  double tx = std::abs(d.x()) > 1e-12 ? ((si > 0 ? (i + 1 - x) : (x - i)) * tdx) : kInf;
  double ty = std::abs(d.y()) > 1e-12 ? ((sj > 0 ? (j + 1 - y) : (y - j)) * tdy) : kInf;
  for (int steps = 0; steps < 4096; ++steps) {
    if (i >= 0 && j >= 0 && i < cells_x_ && j < cells_y_) {
      for (std::uint32_t id : cells_[static_cast<std::size_t>(i) * cells_y_ + j]) {
        const double t = raycastPrimitive(id, o, d, ray_key);
        if (t > 0.0 && t < best) {
          best = t;
          *hit = id;
        }
      }
    } else if ((i < 0 && si < 0) || (j < 0 && sj < 0) || (i >= cells_x_ && si > 0) ||
               (j >= cells_y_ && sj > 0)) {
      break;  // leaving the indexed area
    }
    const double t_cell_end = std::min(tx, ty);
    // Done when the nearest hit lies before this cell's exit (or the ray is vertical).
    if (best <= t_cell_end || dxy <= 1e-12) break;
    if (tx < ty) {
      tx += tdx;
      i += si;
    } else {
      ty += tdy;
      j += sj;
    }
  }
  return best;
}

double Scene::raycast(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double max_range) const {
  Label label;
  return raycast(o, d, max_range, 0, nullptr, &label, false);
}

double Scene::raycast(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double max_range,
                      std::uint64_t ray_key, const std::vector<Box>* movers, Label* label) const {
  return raycast(o, d, max_range, ray_key, movers, label, true);
}

double Scene::raycast(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double max_range,
                      std::uint64_t ray_key, const std::vector<Box>* movers, Label* label,
                      bool with_vegetation) const {
  const double g = raycastGround(o, d, max_range);
  double best = g > 0.0 ? g : kInf;
  *label = Label::kGround;
  best = std::min(best, max_range + 1e-9);
  constexpr std::uint32_t kNone = 0xFFFFFFFFu;
  std::uint32_t id = kNone;
  const std::uint64_t* key = with_vegetation && !vegetation_.empty() ? &ray_key : nullptr;
  best = indexed_ ? raycastPrimitivesIndexed(o, d, best, key, &id)
                  : raycastPrimitivesBrute(o, d, best, key, &id);
  if (id != kNone) {
    *label = id < boxes_.size() + cylinders_.size() ? Label::kStatic : Label::kVegetation;
  }
  if (movers != nullptr) {
    for (const Box& b : *movers) {
      const double t = raycastBox(b, o, d);
      if (t > 0.0 && t < best) {
        best = t;
        *label = Label::kMover;
      }
    }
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
  SweepMotion motion;
  motion.pose_at = [&world_from_sensor](double) { return world_from_sensor; };
  return simulateSweep(scene, motion, m, seed);
}

std::vector<SimPoint> simulateSweep(const Scene& scene, const SweepMotion& motion,
                                    const LidarModel& m, std::uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, m.range_noise);
  std::uniform_real_distribution<double> uni(0.0, 1.0);
  const int n_az = static_cast<int>(std::lround(360.0 / m.azimuth_step_deg));
  std::vector<SimPoint> out;
  out.reserve(static_cast<std::size_t>(n_az) * static_cast<std::size_t>(m.beams));
  const bool calibrated = m.beam_errors.size() < static_cast<std::size_t>(m.beams);
  const double deg = M_PI / 180.0;
  std::vector<double> ce(static_cast<std::size_t>(m.beams)), se(ce.size());
  std::vector<double> ce_true(ce.size()), se_true(ce.size());
  for (int b = 0; b < m.beams; ++b) {
    const double e = (m.elevation_min_deg +
                      (m.elevation_max_deg - m.elevation_min_deg) * b / std::max(1, m.beams - 1)) *
                     M_PI / 180.0;
    const std::size_t i = static_cast<std::size_t>(b);
    ce[i] = std::cos(e);
    se[i] = std::sin(e);
    const double et = calibrated ? e : e + m.beam_errors[i].elevation_deg * deg;
    ce_true[i] = std::cos(et);
    se_true[i] = std::sin(et);
  }
  Eigen::Isometry3d pose = motion.pose_at(0.0);
  std::vector<Box> movers, near;
  const std::uint64_t key_base = static_cast<std::uint64_t>(seed) << 32;
  for (int a = 0; a < n_az; ++a) {
    const double tau = m.period * a / n_az;
    if (a == 0 || motion.per_column) {
      if (a > 0) pose = motion.pose_at(tau);
      if (motion.movers_at) {
        motion.movers_at(tau, &movers);
        // Only the movers within reach of this column's rays.
        near.clear();
        for (const Box& b : movers) {
          if ((b.centre - pose.translation()).norm() < m.max_range + b.half_size.norm()) {
            near.push_back(b);
          }
        }
      }
    }
    const Eigen::Matrix3d R = pose.linear();
    const Eigen::Vector3d o = pose.translation();
    const double az = a * 2.0 * M_PI / n_az;
    const double ca = std::cos(az), sa = std::sin(az);
    for (int b = 0; b < m.beams; ++b) {
      const std::size_t i = static_cast<std::size_t>(b);
      const Eigen::Vector3d ds(ce[i] * ca, ce[i] * sa, se[i]);
      // The ray goes out along the true direction; the point is reported along the nominal one.
      Eigen::Vector3d dt = ds;
      if (!calibrated) {
        const double azt = az + m.beam_errors[i].azimuth_deg * deg;
        dt = Eigen::Vector3d(ce_true[i] * std::cos(azt), ce_true[i] * std::sin(azt), se_true[i]);
      }
      Label label = Label::kStatic;
      const double t = scene.raycast(o, R * dt, m.max_range,
                                     key_base + static_cast<std::uint64_t>(a) * 4096u + i,
                                     motion.movers_at ? &near : nullptr, &label);
      // Draw noise and dropout for every ray so that the stream stays aligned with the rays.
      const double n = m.range_noise > 0.0 ? noise(rng) : 0.0;
      const double drop = uni(rng);
      if (t < m.min_range || drop < m.dropout) continue;
      const double range =
          calibrated ? t + n
                     : t * (1.0 + m.beam_errors[i].range_scale) + m.beam_errors[i].range_bias + n;
      SimPoint sp;
      sp.xyz = (range * ds).cast<float>();
      sp.intensity = static_cast<float>(std::min(255.0, 2000.0 / (1.0 + t)));
      sp.ring = static_cast<std::uint16_t>(b);
      sp.time = static_cast<float>(tau);
      sp.label = label;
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
