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

/// Porous vegetation (a tree crown, a bush, a tussock: an ellipsoid; a hedge: an upright box
/// rotated by `yaw`). A ray that enters it returns from a random depth along the ray, exponential
/// with mean `mean_depth` (so the returns form a scatter ~2·mean_depth deep, not a surface), or
/// passes through: with probability `pass_through`, or when the drawn depth exceeds the chord.
struct Vegetation {
  Eigen::Vector3d centre;
  Eigen::Vector3d half_size;  ///< semi-axes (ellipsoid) or half edges (box) [m]
  double yaw = 0.0;
  bool ellipsoid = true;
  double mean_depth = 0.25;   ///< [m]
  double pass_through = 0.2;  ///< [-]
};

/// What a return hit (the truth label of a simulated point).
enum class Label : std::uint8_t { kStatic = 0, kGround = 1, kMover = 2, kVegetation = 3 };

class Scene {
 public:
  /// Ground z = height(x, y); `max_height` bounds it (rays above never hit it). Default: z = 0.
  void setGround(std::function<double(double, double)> height, double max_height);
  void setFlatGround(double z);
  void removeGround();
  void addBox(const Box& b) { boxes_.push_back(b); }
  void addCylinder(const Cylinder& c) { cylinders_.push_back(c); }
  void addVegetation(const Vegetation& v) { vegetation_.push_back(v); }
  const std::vector<Box>& boxes() const { return boxes_; }
  const std::vector<Cylinder>& cylinders() const { return cylinders_; }
  const std::vector<Vegetation>& vegetation() const { return vegetation_; }
  double groundHeight(double x, double y) const;
  bool hasGround() const { return ground_kind_ != GroundKind::kNone; }

  /// Ground slope bound |∇h| used by the sphere-traced ground raycast (default 0.15).
  void setGroundSlopeBound(double l) { slope_bound_ = l; }

  /// Builds a 2-D uniform grid over the primitives (cells of `cell` metres) so that raycasting
  /// visits only the cells a ray crosses. Call after the last add; optional.
  void buildIndex(double cell = 8.0);

  /// Distance along the unit ray to the first surface within (0, max_range], or a negative value.
  /// Vegetation is crossed as if absent (use the overload below for its returns).
  double raycast(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double max_range) const;

  /// The same, and also: vegetation returns (drawn from `ray_key`, deterministic), the `movers`
  /// (boxes not in the scene, e.g. traffic at the ray's instant), and what was hit in `*label`.
  double raycast(const Eigen::Vector3d& origin, const Eigen::Vector3d& dir, double max_range,
                 std::uint64_t ray_key, const std::vector<Box>* movers, Label* label) const;
  /// Distance from `p` to the nearest surface (for simulator self-checks).
  double distanceToSurface(const Eigen::Vector3d& p) const;

 private:
  double raycastGround(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double max_range) const;
  double raycast(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double max_range,
                 std::uint64_t ray_key, const std::vector<Box>* movers, Label* label,
                 bool with_vegetation) const;
  // The nearest primitive hit before `best` (vegetation only when `ray_key` is set: returns drawn
  // from it); *id is the primitive hit (boxes, then cylinders, then vegetation) or unchanged.
  double raycastPrimitivesBrute(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double best,
                                const std::uint64_t* ray_key, std::uint32_t* id) const;
  double raycastPrimitivesIndexed(const Eigen::Vector3d& o, const Eigen::Vector3d& d, double best,
                                  const std::uint64_t* ray_key, std::uint32_t* id) const;
  double raycastPrimitive(std::uint32_t id, const Eigen::Vector3d& o, const Eigen::Vector3d& d,
                          const std::uint64_t* ray_key) const;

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
  std::vector<Vegetation> vegetation_;
};

/// A beam's fixed calibration error: the ray goes out `elevation_deg` / `azimuth_deg` off its
/// nominal direction, and its range is reported as range·(1 + range_scale) + range_bias, along
/// the nominal direction (what an uncalibrated driver reports).
struct BeamError {
  double elevation_deg = 0.0, azimuth_deg = 0.0, range_bias = 0.0, range_scale = 0.0;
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
  double period = 0.1;        ///< duration of one spin [s]: column a fires at period·a/columns
  std::vector<BeamError> beam_errors;  ///< per beam; empty = a perfectly calibrated sensor
};

/// `beams` beam errors drawn from `seed`: elevation σ 0.08°, azimuth σ 0.1°, range bias σ 2 cm,
/// range scale σ 0.1 % (typical of a factory-calibrated 64-beam unit).
std::vector<BeamError> drawBeamErrors(int beams, std::uint32_t seed);

/// One return of a simulated sweep.
struct SimPoint {
  Eigen::Vector3f xyz;  ///< sensor frame (at the instant its column fired, for a raw sweep)
  float intensity;
  std::uint16_t ring;
  float time;  ///< seconds from the start of the sweep (the column's firing instant)
  Label label = Label::kStatic;
};

/// What moves during one sweep: the sensor (a raw sweep) and the traffic.
struct SweepMotion {
  /// world_from_sensor τ seconds after the start of the sweep.
  std::function<Eigen::Isometry3d(double)> pose_at;
  /// The moving boxes τ seconds after the start (empty function: none).
  std::function<void(double, std::vector<Box>*)> movers_at;
  /// Evaluate both at each column's instant (a raw, motion-distorted sweep); otherwise once at
  /// τ = 0 (a deskewed sweep: every point as seen from the pose at the start).
  bool per_column = false;
};

/// Casts one sweep from `world_from_sensor` (the sweep is deskewed: one pose for all rays).
std::vector<SimPoint> simulateSweep(const Scene& scene, const Eigen::Isometry3d& world_from_sensor,
                                    const LidarModel& model, std::uint32_t seed);
/// Casts one sweep with moving sensor and traffic (`motion`), vegetation and beam errors.
std::vector<SimPoint> simulateSweep(const Scene& scene, const SweepMotion& motion,
                                    const LidarModel& model, std::uint32_t seed);
/// Just the coordinates of simulateSweep.
PointVector sweepPoints(const std::vector<SimPoint>& sweep);

/// A structured test scene around the origin: flat ground, building facades in two directions,
/// poles and parked cars.
Scene makeStructuredScene(std::uint32_t seed);

}  // namespace sim
}  // namespace ll3d_aligner
