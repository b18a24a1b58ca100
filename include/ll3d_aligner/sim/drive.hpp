// The built-in sample drives: a procedural town with a hill, turns and an open stretch, a vehicle
// trajectory through it, and a GNSS/INS-like gravity reference; optionally what real streets and
// sensors add (moving traffic, vegetation, beam calibration error, open country, raw sweeps,
// starts at speed, dropped sweeps, a poor prior). ROS-free; deterministic per seed.
//
// Instants: a sweep's stamp is the start of its spin (the usual driver convention); the ground
// truth world_from_sensor[k] is the sensor pose at that instant. In a raw sweep
// (motion_distortion) column a fires at stamp + period·a/columns, and its points are in the sensor
// frame at that instant (the point's `time` field is that offset).
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "ll3d_aligner/sim/scene.hpp"

namespace ll3d_aligner {
namespace sim {

enum class VegetationLevel { kNone = 0, kLow = 1, kMedium = 2, kHigh = 3 };

struct DriveParams {
  int sweeps = 300;                  ///< number of metaspins
  double rate = 10.0;                ///< sweeps per second [Hz]
  double speed = 10.0;               ///< cruise speed [m/s]
  double sensor_height = 1.8;        ///< sensor above the road, along the road normal [m]
  double hill_height = 5.0;          ///< rise of the hill [m] (max grade ≈ hill_height / 60 m)
  double cross_slope = 0.02;         ///< lateral slope of the first street (roll) [-]
  bool open_stretch = true;          ///< a stretch with little structure (ground and a few poles)
  double start_stamp = 1000.0;       ///< stamp of the first sweep [s]
  double attitude_noise_deg = 0.02;  ///< σ of the gravity reference's roll/pitch noise [deg]
  double heading_noise_deg = 0.2;    ///< σ of its slowly wandering yaw error [deg]
  double position_noise = 0.3;       ///< scale of its smooth position error [m] (position is poor)
  std::uint32_t seed = 1;
  LidarModel lidar;

  // ---- what real streets and sensors add; each off by default (the drive above is unchanged) --
  /// Speed at the first sweep [m/s] (< 0: the cruise speed). The vehicle then changes speed at
  /// `acceleration` until it reaches `speed`: 0 starts from standstill, 20 is a nodelet
  /// restarted on a vehicle already driving fast.
  double start_speed = -1.0;
  double acceleration = 1.5;  ///< [m/s²] (> 0)
  /// Vehicles driving the streets: the first is one the ego vehicle follows at 10–25 m (a truck,
  /// for 40 % of the drive), the second one behind it (a car, the whole drive), the third another
  /// one ahead later (a car); the others oncoming, 5–15 m/s, cars and trucks (~30 %). Plus
  /// movers/2 pedestrians on the sidewalks (1.4 m/s, both directions).
  int movers = 0;
  /// Hedges, bushes and tree crowns along the streets: porous scatter, not planes.
  VegetationLevel vegetation = VegetationLevel::kNone;
  /// Per-beam elevation/azimuth offsets and range bias/scale (sim::drawBeamErrors).
  bool beam_calibration_error = false;
  /// > 0: the open stretch becomes this many metres of open country: rolling ground (grade
  /// changes of ±3 %, wavelengths 30–60 m, a cross-slope varying by ±2 %), no walls, sparse posts,
  /// poles and tussocks [m].
  double open_field = 0.0;
  /// Raw sweeps: each firing column at its own instant while the vehicle (and the traffic) moves.
  bool motion_distortion = false;
  /// > 0: every drop_every-th sweep is missing from the bag (an overloaded driver).
  int drop_every = 0;
  /// A few random gaps of 0.3–1.0 s without sweeps (about one every 8 s).
  bool gaps = false;
  /// The local_utm → sensor reference of a poor GNSS/INS: position Gauss–Markov noise (σ 0.5 m,
  /// τ 2 s), attitude white noise (σ 0.05°), a heading drifting by ~0.5° (τ 30 s), instead of
  /// the INS-like reference above.
  bool prior_noise = false;
};

/// The named drives (for tests, benchmarks, the demo): "default", "hard" (traffic, high
/// vegetation, beam calibration error, a 150 m open field; 400 sweeps), "hard-raw" (the same,
/// raw sweeps), "hard-short" (the first 200 sweeps of "hard"), "raw" (default, raw sweeps),
/// "standstill" (default from 0 m/s), "cold-start-10" (the default: 10 m/s from the first sweep)
/// and "cold-start-20" (started at 20 m/s, slowing to 10 m/s at 1.5 m/s²), "drops" (every 2nd sweep dropped and random gaps), "gnss" (default with the
/// poor GNSS-like prior), "traffic", "vegetation", "calibration", "field" (one effect each).
/// Returns false for an unknown name (`*p` untouched).
bool namedDrive(const std::string& name, DriveParams* p);
/// The names namedDrive knows, in the order above.
const std::vector<std::string>& driveNames();

namespace detail {
struct DriveModel;  // route, ground, speed profile and traffic (drive.cpp)
}

struct Drive {
  Scene scene;
  std::vector<double> stamps;                        ///< every sweep's, dropped ones included
  std::vector<Eigen::Isometry3d> world_from_sensor;  ///< truth at each stamp (world = local_utm)
  std::vector<Eigen::Isometry3d> reported;           ///< the noisy gravity/INS reference
  std::vector<bool> published;  ///< false: dropped (DriveParams::drop_every, gaps)
  double length = 0.0;          ///< driven distance [m]
  LidarModel lidar;             ///< the sensor, with its beam errors when drawn
  bool motion_distortion = false;
  std::uint32_t seed = 1;
  std::shared_ptr<const detail::DriveModel> model;

  /// world_from_sensor of sweep k, τ seconds after its stamp (τ = 0: world_from_sensor[k]).
  Eigen::Isometry3d poseAt(int k, double tau) const;
  /// The moving boxes (vehicles, pedestrians) at absolute time t [s].
  void moversAt(double t, std::vector<Box>* out) const;
  bool hasMovers() const;
};

/// Builds the scene and the trajectory (no sweeps are cast here: see simulateDriveSweep).
Drive makeDrive(const DriveParams& p);

/// Casts sweep k of the drive with every effect its parameters switched on, with the seed the
/// sample-drive tool uses (seed·100003 + k). With none switched on this is
/// simulateSweep(scene, world_from_sensor[k], lidar, seed·100003 + k), bit for bit.
std::vector<SimPoint> simulateDriveSweep(const Drive& d, int k);

}  // namespace sim
}  // namespace ll3d_aligner
