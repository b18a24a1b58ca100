// The built-in sample drive: a procedural town with a hill, turns and an open stretch, a vehicle
// trajectory through it, and a GNSS/INS-like gravity reference. ROS-free; deterministic per seed.
#pragma once

#include <cstdint>
#include <vector>

#include "ll3d_aligner/sim/scene.hpp"

namespace ll3d_aligner {
namespace sim {

struct DriveParams {
  int sweeps = 300;                  ///< number of metaspins
  double rate = 10.0;                ///< sweeps per second [Hz]
  double speed = 10.0;               ///< vehicle speed [m/s]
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
};

struct Drive {
  Scene scene;
  std::vector<double> stamps;
  std::vector<Eigen::Isometry3d> world_from_sensor;  ///< truth (world = local_utm, z up)
  std::vector<Eigen::Isometry3d> reported;           ///< the noisy gravity/INS reference
  double length = 0.0;                               ///< driven distance [m]
};

/// Builds the scene and the trajectory (no sweeps are cast here: see simulateSweep).
Drive makeDrive(const DriveParams& p);

}  // namespace sim
}  // namespace ll3d_aligner
