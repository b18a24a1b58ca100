// A procedural scene and a spinning-LiDAR model for tests, benchmarks and the sample drive.
// ROS-free; deterministic for a given seed.
#pragma once

#include <cstdint>
#include <functional>
#include <vector>

#include "ll3d_aligner/core/types.hpp"

namespace ll3d_aligner {
namespace sim {

/// An upright box rotated by `yaw` about z (a building, a car).
struct Box {
  Eigen::Vector3d centre;
  Eigen::Vector3d half_size;
  double yaw = 0.0;
};

/// A vertical cylinder (a pole, a tree trunk).
struct Cylinder {
  Eigen::Vector2d centre;
  double radius = 0.1;
  double z_min = 0.0;
  double z_max = 5.0;
};

class Scene {
 public:
  /// Ground z = height(x, y); `max_height` bounds it (rays above never hit it). Default: z = 0.
  void setGround(std::function<double(double, double)> height, double max_height);
  void setFlatGround(double z);
  void removeGround();
  void addBox(const Box& b) { boxes_.push_back(b); }
  void addCylinder(const Cylinder& c) { cylinders_.push_back(c); }
  const std::vector<Box>& boxes() const { return boxes_; }
  const std::vector<Cylinder>& cylinders() const { return cylinders_; }
  double groundHeight(double x, double y) const;
  bool hasGround() const { return ground_kind_ != GroundKind::kNone; }

  /// Ground slope bound |∇h| used by the sphere-traced ground raycast (default 0.15).
  void setGroundSlopeBound(double l) { slope_bound_ = l; }

  /// Builds a 2-D uniform grid over the primitives (cells of `cell` metres) so that raycasting
  /// visits only the cells a ray crosses. Call after the last add; optional.
  void buildIndex(double cell = 8.0);

  /// Distance along the unit ray to the first surface within (0, max_range], or a negative value.
  double raycast(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double max_range) const;
  /// Distance from `p` to the nearest surface (for simulator self-checks).
  double distanceToSurface(const Eigen::Vector3d& p) const;

 private:
  double raycastGround(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double max_range) const;
  double raycastPrimitivesBrute(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                                double best) const;
  double raycastPrimitivesIndexed(const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                                  double best) const;

  enum class GroundKind { kNone, kFlat, kHeightField };
  double slope_bound_ = 0.15;
  // 2-D index: cell (i, j) lists primitive ids (boxes first, then cylinders).
  bool indexed_ = false;
  double cell_ = 8.0, min_x_ = 0.0, min_y_ = 0.0;
  int cells_x_ = 0, cells_y_ = 0;
  std::vector<std::vector<std::uint32_t>> cells_;
  GroundKind ground_kind_ = GroundKind::kFlat;
  double flat_z_ = 0.0;
  std::function<double(double, double)> height_;
  double max_height_ = 0.0;
  std::vector<Box> boxes_;
  std::vector<Cylinder> cylinders_;
};

/// A spinning multi-beam LiDAR (defaults: HDL-64E-like, ~120k returns a sweep).
struct LidarModel {
  int beams = 64;
  double elevation_min_deg = -24.9;
  double elevation_max_deg = 2.0;
  double azimuth_step_deg = 0.17;
  double min_range = 1.0;     ///< [m]
  double max_range = 100.0;   ///< [m]
  double range_noise = 0.02;  ///< standard deviation of the range noise [m]
  double dropout = 0.0;       ///< probability that a return is lost
};

/// One return of a simulated sweep.
struct SimPoint {
  Eigen::Vector3f xyz;  ///< sensor frame
  float intensity;
  std::uint16_t ring;
  float time;  ///< seconds from the start of the sweep
};

/// Casts one sweep from `world_from_sensor` (the sweep is deskewed: one pose for all rays).
std::vector<SimPoint> simulateSweep(const Scene& scene, const Eigen::Isometry3d& world_from_sensor,
                                    const LidarModel& model, std::uint32_t seed);
/// Just the coordinates of simulateSweep.
PointVector sweepPoints(const std::vector<SimPoint>& sweep);

/// A structured test scene around the origin: flat ground, building facades in two directions,
/// poles and parked cars.
Scene makeStructuredScene(std::uint32_t seed);

}  // namespace sim
}  // namespace ll3d_aligner
