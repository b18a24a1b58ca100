#include "ll3d_aligner/sim/drive.hpp"

#include <cmath>
#include <random>

namespace ll3d_aligner {
namespace sim {
namespace {

// The route: straight legs joined by 90° arcs, starting at the origin heading +x.
struct Leg {
  double length;
  double turn;  // signed angle of an arc (0 = straight)
  double radius;
  bool open;  // little structure along it
};

struct RoutePoint {
  Eigen::Vector2d xy;
  double heading;
  int leg;
};

class Route {
 public:
  explicit Route(bool open_stretch) {
    legs_ = {{150.0, 0.0, 0.0, false},        {0.0, M_PI / 2, 25.0, false},
             {110.0, 0.0, 0.0, open_stretch}, {0.0, -M_PI / 2, 25.0, false},
             {220.0, 0.0, 0.0, false},        {0.0, -M_PI / 2, 30.0, false},
             {400.0, 0.0, 0.0, false}};
  }
  const std::vector<Leg>& legs() const { return legs_; }
  double legLength(const Leg& l) const {
    return l.turn == 0.0 ? l.length : std::abs(l.turn) * l.radius;
  }
  RoutePoint at(double s) const {
    Eigen::Vector2d p(0.0, 0.0);
    double h = 0.0;
    for (std::size_t k = 0; k < legs_.size(); ++k) {
      const Leg& l = legs_[k];
      const double L = legLength(l);
      const double u = std::min(s, L);
      if (l.turn == 0.0) {
        p += u * Eigen::Vector2d(std::cos(h), std::sin(h));
      } else {
        const double sgn = l.turn > 0 ? 1.0 : -1.0;
        const Eigen::Vector2d c = p + sgn * l.radius * Eigen::Vector2d(-std::sin(h), std::cos(h));
        const double a = sgn * u / l.radius;
        const Eigen::Vector2d r = p - c;
        p = c + Eigen::Vector2d(std::cos(a) * r.x() - std::sin(a) * r.y(),
                                std::sin(a) * r.x() + std::cos(a) * r.y());
        h += a;
      }
      if (s <= L || k + 1 == legs_.size()) return {p, h, static_cast<int>(k)};
      s -= L;
    }
    return {p, h, static_cast<int>(legs_.size()) - 1};
  }

 private:
  std::vector<Leg> legs_;
};

// Ground: a hill along the first street (rise, crest, descent; max grade ≈ hill / 60 m), a
// cross-slope on the first street, and small undulations everywhere.
struct Ground {
  double hill, cross;
  double operator()(double x, double y) const {
    const double rise = hill * 0.5 * (1.0 + std::tanh((x - 60.0) / 30.0));
    const double fall = -0.6 * hill * 0.5 * (1.0 + std::tanh((x - 175.0) / 30.0));
    const double window = 0.5 * (1.0 - std::tanh((x - 150.0) / 10.0));  // first street only
    const double lateral = cross * y * window;
    const double bumps = 0.04 * std::sin(x / 7.0) * std::cos(y / 9.0);
    return rise + fall + lateral + bumps;
  }
};

}  // namespace

Drive makeDrive(const DriveParams& p) {
  Drive d;
  const Ground ground{p.hill_height, p.cross_slope};
  d.scene.setGround(ground, p.hill_height + 10.0);
  d.scene.setGroundSlopeBound(0.15);
  const Route route(p.open_stretch);
  std::mt19937 rng(p.seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);

  // Structure along the route, placed leg by leg in the leg's own frame.
  double s0 = 0.0;
  for (const Leg& leg : route.legs()) {
    const double L = route.legLength(leg);
    if (leg.turn != 0.0) {  // corners: poles only
      for (double s = 4.0; s < L; s += 8.0) {
        const RoutePoint rp = route.at(s0 + s);
        const Eigen::Vector2d n(-std::sin(rp.heading), std::cos(rp.heading));
        const double side = leg.turn > 0 ? -1.0 : 1.0;  // outside of the turn
        const Eigen::Vector2d c = rp.xy + side * 7.0 * n;
        d.scene.addCylinder({c, 0.15, ground(c.x(), c.y()) - 1.0, ground(c.x(), c.y()) + 6.0});
      }
      s0 += L;
      continue;
    }
    const RoutePoint start = route.at(s0);
    const Eigen::Vector2d t(std::cos(start.heading), std::sin(start.heading));
    const Eigen::Vector2d n(-t.y(), t.x());
    auto place = [&](double along, double across) {
      return Eigen::Vector2d(start.xy + along * t + across * n);
    };
    for (double side : {-1.0, 1.0}) {
      if (!leg.open) {
        // Facades: blocks 8-25 m long with 2-8 m gaps, 9-14 m from the centreline.
        for (double a = 2.0 + 6.0 * u(rng); a < L - 4.0;) {
          const double len = 8.0 + 17.0 * u(rng), depth = 6.0 + 6.0 * u(rng);
          const double height = 5.0 + 15.0 * u(rng);
          const double off = 9.0 + 5.0 * u(rng);
          const Eigen::Vector2d c = place(a + 0.5 * len, side * (off + 0.5 * depth));
          const double gz = ground(c.x(), c.y());
          d.scene.addBox({{c.x(), c.y(), gz - 3.0 + 0.5 * (height + 3.0)},
                          {0.5 * len, 0.5 * depth, 0.5 * (height + 3.0)},
                          start.heading + 0.03 * (u(rng) - 0.5)});
          a += len + 2.0 + 6.0 * u(rng);
        }
        // Parked cars.
        for (double a = 5.0 + 10.0 * u(rng); a < L - 5.0; a += 8.0 + 20.0 * u(rng)) {
          const Eigen::Vector2d c = place(a, side * (4.2 + 0.4 * u(rng)));
          const double gz = ground(c.x(), c.y());
          d.scene.addBox(
              {{c.x(), c.y(), gz + 0.75}, {2.2, 0.9, 0.8}, start.heading + 0.1 * (u(rng) - 0.5)});
        }
        // Clutter: bins, bushes, benches.
        for (double a = 3.0 * u(rng); a < L; a += 4.0 + 8.0 * u(rng)) {
          const Eigen::Vector2d c = place(a, side * (6.0 + 2.5 * u(rng)));
          const double sz = 0.3 + 0.5 * u(rng);
          d.scene.addBox({{c.x(), c.y(), ground(c.x(), c.y()) + sz}, {sz, sz, sz}, 6.28 * u(rng)});
        }
      }
      // Poles (sparse on the open stretch).
      const double spacing = leg.open ? 40.0 : 12.0;
      for (double a = spacing * u(rng); a < L; a += spacing) {
        const Eigen::Vector2d c = place(a, side * 6.8);
        d.scene.addCylinder({c, 0.15, ground(c.x(), c.y()) - 1.0, ground(c.x(), c.y()) + 7.0});
      }
    }
    s0 += L;
  }
  d.scene.buildIndex(8.0);

  // Trajectory: constant speed along the route; the vehicle sits on the road, its z along the
  // road normal (pitch and roll follow the road).
  std::normal_distribution<double> g(0.0, 1.0);
  const double ds = p.speed / p.rate;
  Eigen::Vector3d pos_noise = Eigen::Vector3d::Zero();
  double heading_error = 0.0;
  for (int k = 0; k < p.sweeps; ++k) {
    const double s = 5.0 + ds * k;
    const RoutePoint rp = route.at(s);
    const double x = rp.xy.x(), y = rp.xy.y(), e = 0.05;
    const Eigen::Vector3d normal =
        Eigen::Vector3d(-(ground(x + e, y) - ground(x - e, y)) / (2 * e),
                        -(ground(x, y + e) - ground(x, y - e)) / (2 * e), 1.0)
            .normalized();
    const Eigen::Vector3d fwd0(std::cos(rp.heading), std::sin(rp.heading), 0.0);
    const Eigen::Vector3d fwd = (fwd0 - fwd0.dot(normal) * normal).normalized();
    Eigen::Matrix3d R;
    R.col(0) = fwd;
    R.col(1) = normal.cross(fwd);
    R.col(2) = normal;
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = R;
    T.translation() = Eigen::Vector3d(x, y, ground(x, y)) + p.sensor_height * normal;
    d.world_from_sensor.push_back(T);
    d.stamps.push_back(p.start_stamp + k / p.rate);
    // The INS-like reference: good attitude (white noise), a heading error that wanders slowly
    // (a first-order process of σ heading_noise_deg), a poor but smooth position error.
    const double deg = M_PI / 180.0;
    heading_error = 0.99 * heading_error + 0.14 * p.heading_noise_deg * deg * g(rng);
    const Eigen::Matrix3d noise =
        (Eigen::AngleAxisd(heading_error, Eigen::Vector3d::UnitZ()) *
         Eigen::AngleAxisd(p.attitude_noise_deg * deg * g(rng), Eigen::Vector3d::UnitY()) *
         Eigen::AngleAxisd(p.attitude_noise_deg * deg * g(rng), Eigen::Vector3d::UnitX()))
            .toRotationMatrix();
    pos_noise =
        0.95 * pos_noise + 0.05 * p.position_noise * Eigen::Vector3d(g(rng), g(rng), g(rng));
    Eigen::Isometry3d Tn = T;
    Tn.linear() = noise * R;
    Tn.translation() += pos_noise;
    d.reported.push_back(Tn);
  }
  d.length = ds * (p.sweeps - 1);
  return d;
}

}  // namespace sim
}  // namespace ll3d_aligner
