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
  bool open;           // little structure along it
  bool field = false;  // open country (DriveParams::open_field)
};

struct RoutePoint {
  Eigen::Vector2d xy;
  double heading;
  int leg;
};

class Route {
 public:
  Route(bool open_stretch, double open_field) {
    legs_ = {{150.0, 0.0, 0.0, false},        {0.0, M_PI / 2, 25.0, false},
             {110.0, 0.0, 0.0, open_stretch}, {0.0, -M_PI / 2, 25.0, false},
             {220.0, 0.0, 0.0, false},        {0.0, -M_PI / 2, 30.0, false},
             {400.0, 0.0, 0.0, false}};
    if (open_field > 0.0) legs_[2] = {open_field, 0.0, 0.0, true, true};
  }
  double totalLength() const {
    double L = 0.0;
    for (const Leg& l : legs_) L += legLength(l);
    return L;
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

// Open country's rolling ground along a straight leg (DriveParams::open_field), in the leg's own
// coordinates u (along, from its start) and w (across): two waves along u and a cross-slope that
// varies along u, faded out beyond the leg's ends and far to the sides.
struct Rolling {
  bool on = false;
  Eigen::Vector2d start{0.0, 0.0}, t{1.0, 0.0};
  double length = 0.0;
  double a1 = 0.0, l1 = 40.0, p1 = 0.0, a2 = 0.0, l2 = 50.0, p2 = 0.0;  // waves [m], [m], [rad]
  double cross = 0.0, lc = 60.0, pc = 0.0;                              // cross-slope [-]
  double operator()(double x, double y) const {
    const Eigen::Vector2d r(x - start.x(), y - start.y());
    const double u = r.dot(t), w = t.x() * r.y() - t.y() * r.x();
    const double fade = 0.25 * (1.0 + std::tanh(u / 8.0)) * (1.0 - std::tanh((u - length) / 8.0)) *
                        0.5 * (1.0 - std::tanh((std::abs(w) - 60.0) / 10.0));
    if (fade < 1e-9) return 0.0;
    const double waves =
        a1 * std::sin(2.0 * M_PI * u / l1 + p1) + a2 * std::sin(2.0 * M_PI * u / l2 + p2);
    return fade * (waves + cross * std::sin(2.0 * M_PI * u / lc + pc) * w);
  }
};

// Ground: a hill along the first street (rise, crest, descent; max grade ≈ hill / 60 m), a
// cross-slope on the first street, and small undulations everywhere (and open country's rolling
// ground where there is some).
struct Ground {
  double hill, cross;
  Rolling rolling;
  double operator()(double x, double y) const {
    const double rise = hill * 0.5 * (1.0 + std::tanh((x - 60.0) / 30.0));
    const double fall = -0.6 * hill * 0.5 * (1.0 + std::tanh((x - 175.0) / 30.0));
    const double window = 0.5 * (1.0 - std::tanh((x - 150.0) / 10.0));  // first street only
    const double lateral = cross * y * window;
    const double bumps = 0.04 * std::sin(x / 7.0) * std::cos(y / 9.0);
    const double base = rise + fall + lateral + bumps;
    return rolling.on ? base + rolling(x, y) : base;
  }
};

// The sensor on the road at arc length s: it sits on the road, its z along the road normal
// (pitch and roll follow the road), its x along the route.
Eigen::Isometry3d poseOnRoad(const Route& route, const Ground& ground, double s, double height) {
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
  T.translation() = Eigen::Vector3d(x, y, ground(x, y)) + height * normal;
  return T;
}

// Speed from v0 towards v1 at a constant acceleration, then v1.
struct SpeedProfile {
  double v0 = 10.0, v1 = 10.0, a = 1.5;
  double arc(double t) const {  // distance driven t seconds after the start
    const double ramp = std::abs(v1 - v0) / a, sgn = v1 >= v0 ? 1.0 : -1.0;
    if (t <= ramp) return v0 * t + 0.5 * sgn * a * t * t;
    return v0 * ramp + 0.5 * sgn * a * ramp * ramp + v1 * (t - ramp);
  }
};

}  // namespace

namespace detail {

// A vehicle or pedestrian moving along the route.
struct MoverTrack {
  enum class Kind { kOncoming, kLead, kFollower, kPedestrian } kind = Kind::kOncoming;
  Eigen::Vector3d half{2.25, 0.9, 0.75};  // half sizes [m]
  double lateral = 0.0;                   // offset left of the centreline [m]
  // Oncoming and pedestrians: at arc s_ref at t_ref, moving at v along the route (< 0: against).
  double s_ref = 0.0, t_ref = 0.0, v = 0.0;
  // Lead and follower: the gap to the ego vehicle, mean + amp·sin(2π t/period + phase) during
  // [t_in, t_out], opening at 4 m/s outside it.
  double gap = 17.5, amp = 7.5, period = 37.0, phase = 0.0, t_in = 0.0, t_out = 0.0;
};

struct DriveModel {
  Route route{true, 0.0};
  Ground ground{5.0, 0.02, {}};
  double height = 1.8, start_stamp = 0.0, period = 0.1;
  SpeedProfile speed;
  bool constant_speed = true;
  std::vector<double> stamps, arcs;  // per sweep
  std::vector<MoverTrack> movers;

  double egoArc(double t) const { return 5.0 + speed.arc(t - start_stamp); }
  void moversAt(double t, std::vector<Box>* out) const {
    out->clear();
    const double total = route.totalLength();
    for (const MoverTrack& m : movers) {
      double s = 0.0;
      bool reverse = false;
      switch (m.kind) {
        case MoverTrack::Kind::kOncoming:
        case MoverTrack::Kind::kPedestrian:
          s = m.s_ref + m.v * (t - m.t_ref);
          reverse = m.v < 0.0;
          break;
        case MoverTrack::Kind::kLead:
        case MoverTrack::Kind::kFollower: {
          const double open = 4.0 * (std::max(0.0, t - m.t_out) + std::max(0.0, m.t_in - t));
          const double gap =
              m.gap + m.amp * std::sin(2.0 * M_PI * (t - start_stamp) / m.period + m.phase) + open;
          // (The gap is between the ego vehicle and the mover's near end.)
          s = m.kind == MoverTrack::Kind::kLead ? egoArc(t) + gap + m.half.x()
                                                : egoArc(t) - gap - m.half.x();
          break;
        }
      }
      if (s < 0.0 || s > total) continue;
      const RoutePoint rp = route.at(s);
      const Eigen::Vector2d n(-std::sin(rp.heading), std::cos(rp.heading));
      const Eigen::Vector2d c = rp.xy + m.lateral * n;
      out->push_back({{c.x(), c.y(), ground(c.x(), c.y()) + m.half.z()},
                      m.half,
                      rp.heading + (reverse ? M_PI : 0.0)});
    }
  }
};

}  // namespace detail

namespace {

// Hedges, bushes and trees along one side of a town street (`place(along, across)` is the leg's
// frame, `side` ±1).
template <class Place>
void addStreetVegetation(Scene* scene, const Ground& ground, const Place& place, double length,
                         double heading, double side, int level, std::mt19937* rng) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const double hedge_fraction[4] = {0.0, 0.15, 0.4, 0.85};
  const double tree_spacing[4] = {0.0, 40.0, 18.0, 8.0};
  const double bushes_per_metre[4] = {0.0, 0.04, 0.1, 0.25};
  for (double a = 2.0 * u(*rng); a < length - 2.0;) {  // hedges
    const double len = 4.0 + 8.0 * u(*rng);
    if (u(*rng) < hedge_fraction[level]) {
      const double depth = 0.8 + 0.4 * u(*rng), h = 1.0 + 0.8 * u(*rng);
      const Eigen::Vector2d c = place(a + 0.5 * len, side * (8.1 + 0.5 * u(*rng)));
      scene->addVegetation({{c.x(), c.y(), ground(c.x(), c.y()) + 0.5 * h - 0.1},
                            {0.5 * len, 0.5 * depth, 0.5 * h + 0.1},
                            heading,
                            false,
                            0.22,
                            0.1});
    }
    a += len + 1.0 + 3.0 * u(*rng);
  }
  for (double a = tree_spacing[level] * u(*rng); a < length; a += tree_spacing[level]) {  // trees
    const Eigen::Vector2d c = place(a + 2.0 * (u(*rng) - 0.5), side * (7.4 + 0.6 * u(*rng)));
    const double gz = ground(c.x(), c.y()), crown = 2.0 + 1.0 * u(*rng);
    scene->addCylinder({c, 0.18, gz - 0.5, gz + 3.5});
    scene->addVegetation({{c.x(), c.y(), gz + 3.2 + 0.8 * crown},
                          {crown, crown, 0.8 * crown},
                          0.0,
                          true,
                          0.35,
                          0.3});
  }
  const int bushes = static_cast<int>(bushes_per_metre[level] * length);
  for (int i = 0; i < bushes; ++i) {
    const Eigen::Vector2d c = place(length * u(*rng), side * (5.8 + 2.4 * u(*rng)));
    const double r = 0.5 + 0.6 * u(*rng);
    scene->addVegetation({{c.x(), c.y(), ground(c.x(), c.y()) + 0.6 * r},
                          {r, r, 0.8 * r},
                          6.28 * u(*rng),
                          true,
                          0.2,
                          0.15});
  }
}

// Open country along a straight leg: sparse fence posts and poles, tussocks everywhere.
template <class Place>
void addFieldContent(Scene* scene, const Ground& ground, const Place& place, double length,
                     std::mt19937* rng) {
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (double side : {-1.0, 1.0}) {
    for (double a = 25.0 * u(*rng); a < length; a += 25.0) {  // fence posts
      const Eigen::Vector2d c = place(a, side * (5.5 + 0.5 * u(*rng)));
      const double gz = ground(c.x(), c.y());
      scene->addCylinder({c, 0.06, gz - 0.5, gz + 1.2});
    }
  }
  for (double a = 30.0 + 20.0 * u(*rng); a < length; a += 60.0) {  // poles, alternating sides
    const double side = std::fmod(a, 120.0) < 60.0 ? 1.0 : -1.0;
    const Eigen::Vector2d c = place(a, side * 7.0);
    const double gz = ground(c.x(), c.y());
    scene->addCylinder({c, 0.15, gz - 1.0, gz + 7.0});
  }
  const int tussocks = static_cast<int>(0.006 * length * 72.0);  // ~0.6 per 100 m² of |w| 4..40 m
  for (int i = 0; i < tussocks; ++i) {
    const double side = u(*rng) < 0.5 ? -1.0 : 1.0;
    const Eigen::Vector2d c = place(length * u(*rng), side * (4.0 + 36.0 * u(*rng)));
    const double r = 0.25 + 0.25 * u(*rng), h = 0.2 + 0.15 * u(*rng);
    scene->addVegetation(
        {{c.x(), c.y(), ground(c.x(), c.y()) + 0.6 * h}, {r, r, h}, 0.0, true, 0.15, 0.1});
  }
}

}  // namespace

Eigen::Isometry3d Drive::poseAt(int k, double tau) const {
  const detail::DriveModel& m = *model;
  const std::size_t i = static_cast<std::size_t>(k);
  if (tau == 0.0) return world_from_sensor[i];
  const double s = m.constant_speed
                       ? m.arcs[i] + m.speed.v1 * tau
                       : m.arcs[i] + (m.egoArc(m.stamps[i] + tau) - m.egoArc(m.stamps[i]));
  return poseOnRoad(m.route, m.ground, s, m.height);
}

void Drive::moversAt(double t, std::vector<Box>* out) const { model->moversAt(t, out); }
bool Drive::hasMovers() const { return !model->movers.empty(); }

Drive makeDrive(const DriveParams& p) {
  Drive d;
  auto model = std::make_shared<detail::DriveModel>();
  const Route route(p.open_stretch, p.open_field);
  Ground ground{p.hill_height, p.cross_slope, {}};
  // Open country: rolling ground along the field leg (its own random numbers: the rest of the
  // drive is drawn as without it).
  std::mt19937 rng_effects(p.seed * 7919u + 17u);
  std::uniform_real_distribution<double> ue(0.0, 1.0);
  if (p.open_field > 0.0) {
    const double s2 = route.legLength(route.legs()[0]) + route.legLength(route.legs()[1]);
    const RoutePoint rp = route.at(s2);
    Rolling& r = ground.rolling;
    r.on = true;
    r.start = rp.xy;
    r.t = Eigen::Vector2d(std::cos(rp.heading), std::sin(rp.heading));
    r.length = p.open_field;
    // Each wave ±1.5 % of grade: amplitude = grade · λ / 2π.
    r.l1 = 30.0 + 30.0 * ue(rng_effects);
    r.l2 = 30.0 + 30.0 * ue(rng_effects);
    r.a1 = 0.015 * r.l1 / (2.0 * M_PI);
    r.a2 = 0.015 * r.l2 / (2.0 * M_PI);
    r.p1 = 6.28 * ue(rng_effects);
    r.p2 = 6.28 * ue(rng_effects);
    r.cross = 0.02;
    r.lc = 40.0 + 40.0 * ue(rng_effects);
    r.pc = 6.28 * ue(rng_effects);
  }
  d.scene.setGround(ground, p.hill_height + 10.0);
  d.scene.setGroundSlopeBound(0.15);
  std::mt19937 rng(p.seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::mt19937 rng_veg(p.seed * 7919u + 29u);
  const int veg_level = static_cast<int>(p.vegetation);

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
    if (leg.field) {
      addFieldContent(&d.scene, ground, place, L, &rng_veg);
      s0 += L;
      continue;
    }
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
        if (veg_level > 0) {
          addStreetVegetation(&d.scene, ground, place, L, start.heading, side, veg_level, &rng_veg);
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

  // Trajectory along the route.
  model->route = route;
  model->ground = ground;
  model->height = p.sensor_height;
  model->start_stamp = p.start_stamp;
  model->period = 1.0 / p.rate;
  model->speed = {p.start_speed >= 0.0 ? p.start_speed : p.speed, p.speed, p.acceleration};
  model->constant_speed = model->speed.v0 == model->speed.v1;
  std::normal_distribution<double> g(0.0, 1.0);
  const double ds = p.speed / p.rate;
  Eigen::Vector3d pos_noise = Eigen::Vector3d::Zero();
  double heading_error = 0.0;
  std::mt19937 rng_prior(p.seed * 7919u + 41u);
  for (int k = 0; k < p.sweeps; ++k) {
    const double stamp = p.start_stamp + k / p.rate;
    // (At a constant speed the arc length is the sessions-1-3 formula, to the bit.)
    const double s =
        model->constant_speed ? 5.0 + ds * k : 5.0 + model->speed.arc(stamp - p.start_stamp);
    const Eigen::Isometry3d T = poseOnRoad(route, ground, s, p.sensor_height);
    const Eigen::Matrix3d& R = T.linear();
    d.world_from_sensor.push_back(T);
    d.stamps.push_back(stamp);
    model->stamps.push_back(stamp);
    model->arcs.push_back(s);
    const double deg = M_PI / 180.0;
    Eigen::Isometry3d Tn = T;
    if (!p.prior_noise) {
      // The INS-like reference: good attitude (white noise), a heading error that wanders slowly
      // (a first-order process of σ heading_noise_deg), a poor but smooth position error.
      heading_error = 0.99 * heading_error + 0.14 * p.heading_noise_deg * deg * g(rng);
      const Eigen::Matrix3d noise =
          (Eigen::AngleAxisd(heading_error, Eigen::Vector3d::UnitZ()) *
           Eigen::AngleAxisd(p.attitude_noise_deg * deg * g(rng), Eigen::Vector3d::UnitY()) *
           Eigen::AngleAxisd(p.attitude_noise_deg * deg * g(rng), Eigen::Vector3d::UnitX()))
              .toRotationMatrix();
      pos_noise =
          0.95 * pos_noise + 0.05 * p.position_noise * Eigen::Vector3d(g(rng), g(rng), g(rng));
      Tn.linear() = noise * R;
      Tn.translation() += pos_noise;
    } else {
      // A poor GNSS/INS: Gauss–Markov position (σ 0.5 m, τ 2 s), white attitude noise (σ 0.05°),
      // a heading drifting as a Gauss–Markov process (σ 0.5°, τ 30 s).
      const double dt = 1.0 / p.rate;
      const double fp = std::exp(-dt / 2.0), fh = std::exp(-dt / 30.0);
      if (k == 0) {
        pos_noise = 0.5 * Eigen::Vector3d(g(rng_prior), g(rng_prior), g(rng_prior));
        heading_error = 0.5 * deg * g(rng_prior);
      } else {
        pos_noise = fp * pos_noise + 0.5 * std::sqrt(1.0 - fp * fp) *
                                         Eigen::Vector3d(g(rng_prior), g(rng_prior), g(rng_prior));
        heading_error = fh * heading_error + 0.5 * deg * std::sqrt(1.0 - fh * fh) * g(rng_prior);
      }
      const Eigen::Matrix3d noise =
          (Eigen::AngleAxisd(heading_error, Eigen::Vector3d::UnitZ()) *
           Eigen::AngleAxisd(0.05 * deg * g(rng_prior), Eigen::Vector3d::UnitY()) *
           Eigen::AngleAxisd(0.05 * deg * g(rng_prior), Eigen::Vector3d::UnitX()))
              .toRotationMatrix();
      Tn.linear() = noise * R;
      Tn.translation() += pos_noise;
    }
    d.reported.push_back(Tn);
  }
  d.length = model->constant_speed ? ds * (p.sweeps - 1) : model->arcs.back() - model->arcs.front();

  // Sweeps missing from the bag.
  d.published.assign(static_cast<std::size_t>(p.sweeps), true);
  if (p.drop_every > 0) {
    for (int k = 1; k < p.sweeps; ++k)
      if (k % p.drop_every == p.drop_every - 1) d.published[static_cast<std::size_t>(k)] = false;
  }
  if (p.gaps) {
    std::mt19937 rng_gaps(p.seed * 7919u + 53u);
    std::uniform_real_distribution<double> ug(0.0, 1.0);
    const double end = p.start_stamp + p.sweeps / p.rate;
    for (double t = p.start_stamp + 3.0 + 6.0 * ug(rng_gaps); t < end;) {
      const double len = 0.3 + 0.7 * ug(rng_gaps);
      for (int k = 1; k < p.sweeps; ++k) {
        const double st = d.stamps[static_cast<std::size_t>(k)];
        if (st > t && st <= t + len) d.published[static_cast<std::size_t>(k)] = false;
      }
      t += len + 4.0 + 8.0 * ug(rng_gaps);
    }
  }

  // Traffic (its own random numbers).
  if (p.movers > 0) {
    using detail::MoverTrack;
    std::mt19937 rng_tr(p.seed * 7919u + 67u);
    std::uniform_real_distribution<double> ut(0.0, 1.0);
    const double duration = p.sweeps / p.rate;
    const Eigen::Vector3d car(2.25, 0.9, 0.75), truck(5.0, 1.25, 1.75), person(0.25, 0.25, 0.9);
    for (int i = 0; i < p.movers; ++i) {
      MoverTrack m;
      if (i == 0 || i == 2) {  // followed at 10-25 m: a truck for 40 % of the drive, a car later
        m.kind = MoverTrack::Kind::kLead;
        m.half = i == 0 ? truck : car;
        m.t_in = p.start_stamp + (i == 0 ? 0.1 : 0.6) * duration;
        m.t_out = m.t_in + std::max(10.0, (i == 0 ? 0.4 : 0.3) * duration);
      } else if (i == 1) {  // behind, the whole drive
        m.kind = MoverTrack::Kind::kFollower;
        m.half = car;
        m.gap = 15.0;
        m.amp = 4.0;
        m.t_in = p.start_stamp - 1.0;
        m.t_out = p.start_stamp + duration + 1.0;
      } else {  // oncoming, meeting the ego vehicle at a random instant
        m.kind = MoverTrack::Kind::kOncoming;
        m.half = ut(rng_tr) < 0.3 ? truck : car;
        m.lateral = 3.2;
        m.v = -(5.0 + 10.0 * ut(rng_tr));
        m.t_ref = p.start_stamp + duration * ut(rng_tr);
        m.s_ref = model->egoArc(m.t_ref);
      }
      m.period = 30.0 + 20.0 * ut(rng_tr);
      m.phase = 6.28 * ut(rng_tr);
      model->movers.push_back(m);
    }
    for (int i = 0; i < p.movers / 2; ++i) {
      MoverTrack m;
      m.kind = MoverTrack::Kind::kPedestrian;
      m.half = person;
      m.lateral = (ut(rng_tr) < 0.5 ? -1.0 : 1.0) * (7.6 + 0.6 * ut(rng_tr));
      m.v = ut(rng_tr) < 0.5 ? -1.4 : 1.4;
      m.t_ref = p.start_stamp + duration * ut(rng_tr);
      m.s_ref = model->egoArc(m.t_ref) + 40.0 * (ut(rng_tr) - 0.5);
      model->movers.push_back(m);
    }
  }

  d.lidar = p.lidar;
  d.lidar.period = 1.0 / p.rate;
  if (p.beam_calibration_error) d.lidar.beam_errors = drawBeamErrors(p.lidar.beams, p.seed);
  d.motion_distortion = p.motion_distortion;
  d.seed = p.seed;
  d.model = model;
  return d;
}

std::vector<SimPoint> simulateDriveSweep(const Drive& d, int k) {
  const std::uint32_t seed = d.seed * 100003u + static_cast<std::uint32_t>(k);
  const std::size_t i = static_cast<std::size_t>(k);
  if (!d.motion_distortion && !d.hasMovers()) {
    return simulateSweep(d.scene, d.world_from_sensor[i], d.lidar, seed);
  }
  SweepMotion motion;
  motion.per_column = d.motion_distortion;
  motion.pose_at = [&d, k](double tau) { return d.poseAt(k, tau); };
  if (d.hasMovers()) {
    const double stamp = d.stamps[i];
    motion.movers_at = [&d, stamp](double tau, std::vector<Box>* out) {
      d.moversAt(stamp + tau, out);
    };
  }
  return simulateSweep(d.scene, motion, d.lidar, seed);
}

bool namedDrive(const std::string& name, DriveParams* p) {
  DriveParams q = *p;
  auto hard = [&q]() {
    q.sweeps = 400;
    q.movers = 14;
    q.vegetation = VegetationLevel::kHigh;
    q.beam_calibration_error = true;
    q.open_field = 150.0;
  };
  if (name == "default") {
  } else if (name == "hard") {
    hard();
  } else if (name == "hard-raw") {
    hard();
    q.motion_distortion = true;
  } else if (name == "hard-short") {
    hard();
    q.sweeps = 200;
  } else if (name == "raw") {
    q.motion_distortion = true;
  } else if (name == "standstill") {
    q.start_speed = 0.0;
  } else if (name == "cold-start-10") {
    q.start_speed = q.speed = 10.0;
  } else if (name == "cold-start-20") {
    // Started at 20 m/s, slowing to the town's 10 m/s before the first corner (20 m/s round a
    // 25 m corner would be 1.6 g).
    q.start_speed = 20.0;
    q.speed = 10.0;
  } else if (name == "drops") {
    q.drop_every = 2;
    q.gaps = true;
  } else if (name == "gnss") {
    q.prior_noise = true;
  } else if (name == "traffic") {
    q.movers = 14;
  } else if (name == "vegetation") {
    q.vegetation = VegetationLevel::kHigh;
  } else if (name == "calibration") {
    q.beam_calibration_error = true;
  } else if (name == "field") {
    q.sweeps = 400;
    q.open_field = 150.0;
  } else {
    return false;
  }
  *p = q;
  return true;
}

const std::vector<std::string>& driveNames() {
  static const std::vector<std::string> names = {
      "default",    "hard",          "hard-raw",      "hard-short", "raw",
      "standstill", "cold-start-10", "cold-start-20", "drops",      "gnss",
      "traffic",    "vegetation",    "calibration",   "field"};
  return names;
}

}  // namespace sim
}  // namespace ll3d_aligner
