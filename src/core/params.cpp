#include "ll3d_aligner/core/params.hpp"

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <iomanip>
#include <limits>
#include <sstream>

#include <sys/stat.h>

namespace ll3d_aligner {
namespace {

using Type = ParamSpec::Type;
constexpr double kNone = std::numeric_limits<double>::quiet_NaN();
constexpr double kPi = 3.14159265358979323846;

// One row: NAME of GROUP's FIELD (the member of Params' GROUP_STRUCT), its type, unit, range
// (lo, hi; open ends), allowed strings and documentation.
#define LL3D_PARAM(group_struct, group, field, type, unit, lo, lo_open, hi, hi_open, choices, doc) \
  ParamSpec {                                                                                      \
#field, group, Type::type, unit, lo, hi, lo_open, hi_open, choices, doc,                       \
        [](Params & p) -> void* { return &p.group_struct.field; }                                  \
  }

std::vector<ParamSpec> makeTable() {
  // Closed ranges unless said; kNone = unbounded.
  return {
      // ---- the voxel grid (GridParams) ----
      LL3D_PARAM(grid, "grid", voxel_size, kDouble, "m", 0.0, true, 100.0, false, "",
                 "s, voxel edge; l = sqrt(3)*s is the voxel diagonal (eq. 2)"),
      LL3D_PARAM(grid, "grid", half_extent_xy, kDouble, "m", 0.0, true, 100000.0, false, "",
                 "x/y half-width of the box that follows the vehicle (>= voxel_size)"),
      LL3D_PARAM(grid, "grid", z_min, kDouble, "m", -1e6, false, 1e6, false, "",
                 "lower z bound of the volume, grid frame"),
      LL3D_PARAM(grid, "grid", z_max, kDouble, "m", -1e6, false, 1e6, false, "",
                 "upper z bound of the volume, grid frame (z_max - z_min >= voxel_size)"),
      LL3D_PARAM(grid, "grid", min_points, kInt, "count", 3, false, 100000, false, "",
                 "points a voxel needs before it may hold a surfel"),
      LL3D_PARAM(grid, "grid", max_planarity_ratio, kDouble, "-", 0.0, true, 1.0, false, "",
                 "surfel valid when lambda0 < ratio * lambda1"),
      LL3D_PARAM(grid, "grid", max_points_per_voxel, kInt, "count", 3, false, 100000, false, "",
                 "cap on a voxel's point weight, then a moving average (>= min_points)"),
      LL3D_PARAM(grid, "grid", confirm_sweeps, kInt, "sweeps", 0, false, 1000, false, "",
                 "a voxel joins the map once a second sweep sees it within this many sweeps, "
                 "else it is dropped (no trail of phantom surfaces behind moving vehicles); "
                 "0 = at once"),
      LL3D_PARAM(grid, "grid", free_space_hold_sweeps, kInt, "sweeps", 0, false, 100000, false, "",
                 "a voxel the sweeps before its first saw through (free space then: something "
                 "moved in, e.g. a vehicle passing beside) joins the map only after this many "
                 "sweeps without that evidence; rays from the cloud frame's origin; 0 = off"),
      LL3D_PARAM(grid, "grid", surfel_refresh_fraction, kDouble, "-", 0.0, false, 1.0, false, "",
                 "refit a voxel's plane once the points since its last fit reach this fraction "
                 "of its weight; 0 = at every insert"),
      // ---- ICP (AlignerParams) ----
      LL3D_PARAM(aligner, "icp", max_iterations, kInt, "count", 1, false, 10000, false, "",
                 "closed-form steps per alignment, both stages"),
      LL3D_PARAM(aligner, "icp", translation_tolerance, kDouble, "m", 0.0, true, 1.0, false, "",
                 "stop when a step moves T by less than this ..."),
      LL3D_PARAM(aligner, "icp", rotation_tolerance, kDouble, "rad", 0.0, true, 1.0, false, "",
                 "... and rotates it by less than this"),
      LL3D_PARAM(aligner, "icp", pitch_roll_weight, kDouble, "m^2 per point", 0.0, false, 1e6,
                 false, "", "lambda of eq. 13; 0 = no regularizer"),
      LL3D_PARAM(aligner, "icp", max_alignment_points, kInt, "count", 0, false, 100000000, false,
                 "", "points used for alignment (all are inserted); 0 = all"),
      LL3D_PARAM(aligner, "icp", sample_cube, kDouble, "m", 0.0, false, 100.0, false, "",
                 "alignment sample: one point per cube of this edge (cloud frame), so near "
                 "surfaces do not outweigh far ones; 0 = off"),
      LL3D_PARAM(aligner, "icp", coarse_alignment_points, kInt, "count", 0, false, 100000000, false,
                 "", "ICP starts on this many of them, then continues on all; 0 = off"),
      LL3D_PARAM(aligner, "icp", coarse_tolerance_factor, kDouble, "-", 1.0, false, 1e6, false, "",
                 "the coarse stage ends when steps < this x the tolerances"),
      LL3D_PARAM(aligner, "icp", gate_distance, kDouble, "m", 0.0, false, 100.0, false, "",
                 "second-stage point-to-surfel gate; 0 = no second stage"),
      LL3D_PARAM(aligner, "icp", accelerate, kBool, "bool", kNone, false, kNone, false, "",
                 "Besl & McKay accelerated ICP"),
      LL3D_PARAM(aligner, "icp", polish, kBool, "bool", kNone, false, kNone, false, "",
                 "restart an alignment that hit max_iterations from its Gauss-Newton step"),
      LL3D_PARAM(aligner, "icp", polish_min_information, kDouble, "-", 0.0, false, 1.0, false, "",
                 "... on the directions whose information eigenvalue (H/N) is at least this"),
      LL3D_PARAM(aligner, "icp", subsample_seed, kInt, "-", 0, false, 4294967295.0, false, "",
                 "seed of the deterministic alignment subset"),
      LL3D_PARAM(aligner, "icp", threads, kInt, "count", 1, false, 16, false, "",
                 "threads for the association passes"),
      // ---- the motion model and the per-sweep pipeline (TrackerParams) ----
      LL3D_PARAM(tracker, "tracker", acceleration_noise, kDouble, "m/s^2", 0.001, false, 100.0,
                 false, "",
                 "motion model: sigma of the acceleration along the cloud's x axis between two "
                 "sweeps beyond the modelled one"),
      LL3D_PARAM(tracker, "tracker", lateral_acceleration_noise, kDouble, "m/s^2", 0.001, false,
                 100.0, false, "", "... along y and z"),
      LL3D_PARAM(tracker, "tracker", angular_acceleration_noise, kDouble, "rad/s^2", 0.0001, false,
                 100.0, false, "", "... of the angular velocity"),
      LL3D_PARAM(tracker, "tracker", acceleration_sigma, kDouble, "m/s^2", 0.0, false, 100.0, false,
                 "",
                 "a modelled acceleration (braking, speeding up): stationary sigma along x (0.2 "
                 "of it along y, z); 0 = constant velocity"),
      LL3D_PARAM(tracker, "tracker", acceleration_time, kDouble, "s", 0.01, false, 1000.0, false,
                 "", "... and how long it persists (Gauss-Markov correlation time)"),
      LL3D_PARAM(tracker, "tracker", angular_velocity_time, kDouble, "s", 0.0, false, 1000.0, false,
                 "",
                 "the angular velocity reverts to 0 with this correlation time (a vehicle drives "
                 "straight unless it is turning); 0 = constant"),
      LL3D_PARAM(tracker, "tracker", lateral_velocity_sigma, kDouble, "m/s", 0.0, false, 100.0,
                 false, "",
                 "vehicle kinematics: the velocity along the cloud's y and z is 0 within this "
                 "(x forward, REP-103); 0 = off"),
      LL3D_PARAM(tracker, "tracker", max_speed, kDouble, "m/s", 0.0, false, 100.0, false, "",
                 "fastest speed tried when the motion is unknown (a start, a reset)"),
      LL3D_PARAM(tracker, "tracker", alignment_effective_points, kDouble, "count", 1.0, false, 1e7,
                 false, "", "the alignment as a measurement: effectively independent points"),
      LL3D_PARAM(tracker, "tracker", alignment_bias, kDouble, "m", 0.0, false, 1.0, false, "",
                 "... its bias along a direction of unit curvature (H/N eigenvalue)"),
      LL3D_PARAM(tracker, "tracker", alignment_min_sigma, kDouble, "m", 0.0001, false, 1.0, false,
                 "", "... floor of its residual sigma"),
      LL3D_PARAM(tracker, "tracker", covariance_scale, kDouble, "", 1.0, false, 1e4, false, "",
                 "published covariance: the alignment's residual (sandwich) covariance times this"),
      LL3D_PARAM(tracker, "tracker", covariance_bias, kDouble, "m", 0.0, false, 1.0, false, "",
                 "... and its floor along a direction of unit curvature (H/N eigenvalue)"),
      LL3D_PARAM(
          tracker, "tracker", gravity_sigma, kDouble, "rad", 0.0, false, 1.0, false, "",
          "... the gravity direction's noise about each tilt axis (raised to what it is seen to "
          "be; 0.02 deg: a good GNSS/INS)"),
      LL3D_PARAM(tracker, "tracker", odom_velocity_sigma, kDouble, "m/s", 0.0001, false, 100.0,
                 false, "",
                 "odometry hint: sigma of its velocity (raised to what it is seen to be)"),
      LL3D_PARAM(tracker, "tracker", odom_angular_velocity_sigma, kDouble, "rad/s", 0.00001, false,
                 10.0, false, "", "... of its angular velocity"),
      LL3D_PARAM(tracker, "tracker", fine_search_sigma, kDouble, "m", 0.0, false, 100.0, false, "",
                 "above this predicted position sigma the sweep is aligned coarse-to-fine"),
      LL3D_PARAM(tracker, "tracker", coarse_levels, kInt, "levels", 0, false, 4, false, "",
                 "coarse-to-fine levels at most (grids coarsened by 2..2^L); 0 = off"),
      LL3D_PARAM(tracker, "tracker", turn_search_rate, kDouble, "rad/s", 0.0, false, 10.0, false,
                 "",
                 "an alignment that did not converge, its residual risen, is tried again from the "
                 "prediction turned by +/- this x dt (a turn begun); 0 = off"),
      LL3D_PARAM(tracker, "tracker", innovation_gate, kDouble, "chi^2, 6 dof", 1.0, false, 1e6,
                 false, "",
                 "reject an alignment whose squared Mahalanobis distance from the prediction "
                 "exceeds this (30: p = 4e-5)"),
      LL3D_PARAM(tracker, "tracker", maneuver_factor, kDouble, "-", 1.0, false, 100.0, false, "",
                 "an alignment sure the prediction is wrong is judged again with the process "
                 "noise x this (a turn begun, hard braking); 1 = off"),
      LL3D_PARAM(tracker, "tracker", min_inlier_fraction, kDouble, "-", 0.0, false, 1.0, false, "",
                 "quality gate: |I|/N below this is not inserted"),
      LL3D_PARAM(tracker, "tracker", min_relative_inlier_fraction, kDouble, "-", 0.0, false, 1.0,
                 false, "", "quality gate: |I|/N below this fraction of the recent sweeps'"),
      LL3D_PARAM(tracker, "tracker", max_residual_rms, kDouble, "m", 0.0, true, 100.0, false, "",
                 "quality gate: RMS point-to-surfel distance of the associated points"),
      LL3D_PARAM(tracker, "tracker", max_gravity_angle, kDouble, "rad", 0.0, false, kPi, false, "",
                 "refuse a gravity direction further than this from the grid's up"),
      LL3D_PARAM(tracker, "tracker", max_consecutive_failures, kInt, "count", 1, false, 100000,
                 false, "",
                 "rejected sweeps in a row before the grid is rebuilt at the dead-reckoned pose"),
      LL3D_PARAM(tracker, "tracker", max_stamp_gap, kDouble, "s", 0.0, false, 3600.0, false, "",
                 "a longer forward stamp gap is believed once the next sweep follows it; 0 = "
                 "always"),
      LL3D_PARAM(tracker, "tracker", restart_sweeps, kInt, "count", 1, false, 1000, false, "",
                 "this many sweeps in a row stamped before the last one restart the grid"),
      LL3D_PARAM(tracker, "tracker", redeskew, kBool, "bool", kNone, false, kNone, false, "",
                 "a raw sweep deskewed with the predicted motion is deskewed again with the "
                 "aligned one and aligned once more"),
      LL3D_PARAM(tracker, "tracker", measured_pose, kBool, "bool", kNone, false, kNone, false, "",
                 "on an ordinary sweep the pose and angular velocity come from the update with "
                 "the alignment's measured covariance, the velocity from the filter's wide one"),
      LL3D_PARAM(tracker, "tracker", start_hypotheses, kInt, "count", 1, false, 8, false, "",
                 "when the motion is unknown, this many of the search's distinct poses are "
                 "followed, each with its own map, and the best fitting kept; 1 = the search's"),
      LL3D_PARAM(tracker, "tracker", start_hypothesis_sweeps, kInt, "count", 1, false, 20, false,
                 "", "sweeps over which the start hypotheses are compared"),
      // ---- the node and the tools (NodeSettings) ----
      LL3D_PARAM(node, "node", grid_frame, kString, "frame id", kNone, false, kNone, false, "",
                 "frame of the grid; the tf parent this node publishes"),
      LL3D_PARAM(node, "node", gravity_frame, kString, "frame id", kNone, false, kNone, false, "",
                 "frame whose z is opposite to gravity; \"\" = no regularizer"),
      LL3D_PARAM(node, "node", publish_tf, kBool, "bool", kNone, false, kNone, false, "",
                 "broadcast grid -> cloud frame (or publish_child_frame)"),
      LL3D_PARAM(node, "node", publish_child_frame, kString, "frame id", kNone, false, kNone, false,
                 "", "\"\" = cloud frame; else grid -> this frame (the root of the cloud's tree)"),
      LL3D_PARAM(node, "node", odom_frame, kString, "frame id", kNone, false, kNone, false, "",
                 "\"\" = no hint; else the cloud's motion in this frame is an odometry hint"),
      LL3D_PARAM(node, "node", tf_timeout, kDouble, "s, wall time", 0.0, false, 10.0, false, "",
                 "wait for each tf lookup at most this"),
      LL3D_PARAM(node, "node", path_length, kInt, "count", 1, false, 1000000, false, "",
                 "poses kept in ~path"),
      LL3D_PARAM(node, "node", surfels_rate, kDouble, "Hz", 0.0, false, 100.0, false, "",
                 "~surfels publication rate; 0 = off"),
      LL3D_PARAM(node, "node", queue_size, kInt, "messages", 1, false, 100, false, "",
                 "subscriber queue of metaspin"),
      LL3D_PARAM(node, "node", map_file, kString, "path", kNone, false, kNone, false, "",
                 "\"\" = off; else loaded at start when it exists (refused if corrupt or made "
                 "with other grid parameters) and written by ~save_map; in an existing directory"),
      LL3D_PARAM(node, "node", save_map_on_shutdown, kBool, "bool", kNone, false, kNone, false, "",
                 "also save to map_file when the nodelet is unloaded (needs map_file)"),
      LL3D_PARAM(node, "node", map_pcd_file, kString, "path", kNone, false, kNone, false, "",
                 "\"\" = off; else every save also exports the surfels here as PCD (needs "
                 "map_file)"),
      LL3D_PARAM(node, "node", deskew, kString, "", kNone, false, kNone, false, "auto|on|off",
                 "raw sweeps (a driver's output as it comes): auto = deskew when the cloud has a "
                 "per-point time field of a known driver, on = also from the azimuth without one, "
                 "off = never (a cloud deskewed upstream may keep its time field)"),
      LL3D_PARAM(node, "node", stamp_at, kString, "", kNone, false, kNone, false, "auto|start|end",
                 "the instant the header stamp is: the sweep's start or end, auto = the driver's"),
      LL3D_PARAM(node, "node", max_sweep_duration, kDouble, "s", 0.0, true, 10.0, false, "",
                 "a per-point time field spanning more is refused (the sweep is not deskewed)"),
      LL3D_PARAM(node, "node", sweep_period, kDouble, "s", 0.0, true, 10.0, false, "",
                 "spin period, for times from the azimuth (deskew on)"),
      LL3D_PARAM(node, "node", spin_direction, kString, "", kNone, false, kNone, false,
                 "clockwise|counter_clockwise",
                 "seen from above, for times from the azimuth: clockwise for Velodyne, Ouster, "
                 "Hesai in their ROS frames"),
  };
}

#undef LL3D_PARAM

std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r"), e = s.find_last_not_of(" \t\r");
  return b == std::string::npos ? "" : s.substr(b, e - b + 1);
}

std::size_t editDistance(const std::string& a, const std::string& b) {
  std::vector<std::size_t> d(b.size() + 1);
  for (std::size_t j = 0; j <= b.size(); ++j) d[j] = j;
  for (std::size_t i = 1; i <= a.size(); ++i) {
    std::size_t prev = d[0];
    d[0] = i;
    for (std::size_t j = 1; j <= b.size(); ++j) {
      const std::size_t cur = d[j];
      d[j] = std::min({d[j] + 1, d[j - 1] + 1, prev + (a[i - 1] == b[j - 1] ? 0 : 1)});
      prev = cur;
    }
  }
  return d[b.size()];
}

std::string number(double v) {
  std::ostringstream o;
  o << std::setprecision(12) << v;
  return o.str();
}

// The shortest text that reads back as exactly v (a value written to a file and read again is
// the same value).
std::string exactNumber(double v) {
  for (int digits = 12; digits <= 17; ++digits) {
    std::ostringstream o;
    o << std::setprecision(digits) << v;
    if (std::strtod(o.str().c_str(), nullptr) == v) return o.str();
  }
  return number(v);
}

std::string rangeText(const ParamSpec& s) {
  const bool lo = std::isfinite(s.min), hi = std::isfinite(s.max);
  std::string r;
  if (lo && hi) {
    r = std::string(s.min_open ? "in (" : "in [") + number(s.min) + ", " + number(s.max) +
        (s.max_open ? ")" : "]");
  } else if (lo) {
    r = std::string(s.min_open ? "> " : ">= ") + number(s.min);
  } else if (hi) {
    r = std::string(s.max_open ? "< " : "<= ") + number(s.max);
  }
  if (!r.empty() && s.unit[0] != '\0' && std::string(s.unit) != "-") r += std::string(" ") + s.unit;
  return r;
}

double numberOf(const ParamSpec& s, const Params& p) {
  const void* f = s.get(p);
  if (std::string(s.name) == "subsample_seed") {
    return static_cast<double>(*static_cast<const std::uint32_t*>(f));
  }
  return s.type == Type::kInt ? static_cast<double>(*static_cast<const int*>(f))
                              : *static_cast<const double*>(f);
}

bool validFrame(const std::string& f) {
  return !f.empty() && f[0] != '/' &&
         std::none_of(f.begin(), f.end(), [](unsigned char c) { return std::isspace(c); });
}

// The directory a file would be written in exists (a typo is found at start, not at the first
// save, possibly on shutdown).
bool parentDirectoryExists(const std::string& path) {
  const std::size_t slash = path.rfind('/');
  if (slash != std::string::npos && slash + 1 == path.size()) return false;  // "dir/"
  const std::string dir =
      slash == std::string::npos ? "." : (slash == 0 ? "/" : path.substr(0, slash));
  struct stat sb;
  return stat(dir.c_str(), &sb) == 0 && S_ISDIR(sb.st_mode);
}

// The checks of one group: every range of its rows, then what its parameters must satisfy
// together.
std::string validateGroup(const Params& p, const std::string& group) {
  for (const ParamSpec& s : paramTable()) {
    if (group != s.group) continue;
    if (s.type == Type::kInt || s.type == Type::kDouble) {
      const double v = numberOf(s, p);
      const bool ok = std::isfinite(v) &&
                      (!std::isfinite(s.min) || (s.min_open ? v > s.min : v >= s.min)) &&
                      (!std::isfinite(s.max) || (s.max_open ? v < s.max : v <= s.max));
      if (!ok) return std::string(s.name) + " must be " + rangeText(s) + " (got " + number(v) + ")";
    } else if (s.type == Type::kString && s.choices[0] != '\0') {
      const std::string v = *static_cast<const std::string*>(s.get(p));
      const std::string all = std::string("|") + s.choices + "|";
      if (all.find("|" + v + "|") == std::string::npos) {
        return std::string(s.name) + " must be one of " + s.choices + " (got \"" + v + "\")";
      }
    }
  }
  std::ostringstream e;
  if (group == "grid") {
    const GridParams& g = p.grid;
    if (!(g.half_extent_xy >= g.voxel_size)) {
      e << "half_extent_xy must be >= voxel_size (" << g.voxel_size << " m) (got "
        << g.half_extent_xy << ")";
    } else if (!(g.z_max - g.z_min >= g.voxel_size)) {
      e << "z_min/z_max must satisfy z_max - z_min >= voxel_size (got z_min " << g.z_min
        << ", z_max " << g.z_max << ")";
    } else if (std::fabs(g.z_min / g.voxel_size) > 1e9 || std::fabs(g.z_max / g.voxel_size) > 1e9) {
      e << "z_min/z_max must be within 1e9 voxel sizes of 0 (voxel keys are ints)";
    } else if (g.max_points_per_voxel < g.min_points) {
      e << "max_points_per_voxel must be >= min_points (" << g.min_points << ") (got "
        << g.max_points_per_voxel << ")";
    } else {
      const double n = 2.0 * std::ceil(g.half_extent_xy / g.voxel_size);
      const double nz = std::ceil(g.z_max / g.voxel_size) - std::floor(g.z_min / g.voxel_size);
      if (n * n * nz > kMaxGridSlots) {
        e << "the volume holds " << n * n * nz << " voxels, more than the " << kMaxGridSlots
          << " allowed: raise voxel_size or shrink half_extent_xy / z_min..z_max";
      }
    }
  } else if (group == "node") {
    const NodeSettings& r = p.node;
    if (!validFrame(r.grid_frame)) {
      e << "grid_frame must be a non-empty frame id without leading '/' or whitespace (got \""
        << r.grid_frame << "\")";
    } else if (!r.gravity_frame.empty() && !validFrame(r.gravity_frame)) {
      e << "gravity_frame must be \"\" (no gravity) or a frame id without leading '/' or "
           "whitespace";
    } else if (r.gravity_frame == r.grid_frame) {
      e << "gravity_frame must be different from grid_frame";
    } else if (!r.publish_child_frame.empty() && !validFrame(r.publish_child_frame)) {
      e << "publish_child_frame must be \"\" (the cloud frame) or a frame id without leading "
           "'/' or whitespace";
    } else if (r.publish_child_frame == r.grid_frame) {
      e << "publish_child_frame must be different from grid_frame";
    } else if (!r.odom_frame.empty() && !validFrame(r.odom_frame)) {
      e << "odom_frame must be \"\" (no hint) or a frame id without leading '/' or whitespace";
    } else if (r.odom_frame == r.grid_frame) {
      e << "odom_frame must be different from grid_frame";
    } else if (!r.map_file.empty() && !parentDirectoryExists(r.map_file)) {
      e << "map_file must be \"\" (no map persistence) or a file path in an existing directory "
           "(got \""
        << r.map_file << "\")";
    } else if (r.save_map_on_shutdown && r.map_file.empty()) {
      e << "save_map_on_shutdown must be false when map_file is \"\"";
    } else if (!r.map_pcd_file.empty() && (r.map_file.empty() || r.map_pcd_file == r.map_file ||
                                           !parentDirectoryExists(r.map_pcd_file))) {
      e << "map_pcd_file must be \"\" (no export) or, with map_file set, another file path in "
           "an existing directory";
    }
  }
  return e.str();
}

}  // namespace

const std::vector<ParamSpec>& paramTable() {
  static const std::vector<ParamSpec> table = makeTable();
  return table;
}

const ParamSpec* findParam(const std::string& name) {
  for (const ParamSpec& s : paramTable())
    if (name == s.name) return &s;
  return nullptr;
}

std::string closestParamName(const std::string& name) {
  std::string best;
  std::size_t d = std::numeric_limits<std::size_t>::max();
  for (const ParamSpec& s : paramTable()) {
    const std::size_t e = editDistance(name, s.name);
    if (e < d) {
      d = e;
      best = s.name;
    }
  }
  return best;
}

std::string setParam(Params* p, const std::string& name, const ParamValue& value) {
  const ParamSpec* s = findParam(name);
  if (s == nullptr) {
    return "unknown parameter '" + name + "' (did you mean '" + closestParamName(name) + "'?)";
  }
  void* f = s->field(*p);
  const std::string what = "parameter '" + name + "' must be ";
  switch (s->type) {
    case Type::kBool:
      if (!std::holds_alternative<bool>(value)) return what + "a boolean";
      *static_cast<bool*>(f) = std::get<bool>(value);
      return "";
    case Type::kInt: {
      if (!std::holds_alternative<long long>(value)) return what + "an integer";
      const long long v = std::get<long long>(value);
      if (name == "subsample_seed") {
        if (v < 0 || v > 4294967295LL) return what + rangeText(*s);
        *static_cast<std::uint32_t*>(f) = static_cast<std::uint32_t>(v);
        return "";
      }
      if (v < std::numeric_limits<int>::min() || v > std::numeric_limits<int>::max()) {
        return what + rangeText(*s) + " (got " + std::to_string(v) + ")";
      }
      *static_cast<int*>(f) = static_cast<int>(v);
      return "";
    }
    case Type::kDouble:
      if (std::holds_alternative<double>(value)) {
        // A number too large for a double (1e999) reads as inf: no parameter takes one.
        if (!std::isfinite(std::get<double>(value))) return what + "a finite number";
        *static_cast<double*>(f) = std::get<double>(value);
      } else if (std::holds_alternative<long long>(value)) {
        *static_cast<double*>(f) = static_cast<double>(std::get<long long>(value));
      } else {
        return what + "a number";
      }
      return "";
    case Type::kString:
      if (std::holds_alternative<bool>(value) &&
          (std::string("|") + s->choices + "|").find("|off|") != std::string::npos) {
        // YAML 1.1 (rosparam, roslaunch) reads an unquoted on/off as a boolean.
        *static_cast<std::string*>(f) = std::get<bool>(value) ? "on" : "off";
        return "";
      }
      if (!std::holds_alternative<std::string>(value)) return what + "a string";
      *static_cast<std::string*>(f) = std::get<std::string>(value);
      return "";
  }
  return "";
}

std::string setParamText(Params* p, const std::string& name, const std::string& text) {
  const std::string t = trim(text);
  ParamValue v;
  char* end = nullptr;
  if (t == "true" || t == "True" || t == "TRUE") {
    v = true;
  } else if (t == "false" || t == "False" || t == "FALSE") {
    v = false;
  } else if (t.size() >= 2 &&
             ((t.front() == '"' && t.back() == '"') || (t.front() == '\'' && t.back() == '\''))) {
    v = t.substr(1, t.size() - 2);
  } else if (!t.empty() && (std::strtoll(t.c_str(), &end, 10), *end == '\0')) {
    errno = 0;
    const long long i = std::strtoll(t.c_str(), nullptr, 10);
    if (errno == ERANGE) return "parameter '" + name + "': '" + t + "' is out of range";
    v = i;
  } else if (!t.empty() && (std::strtod(t.c_str(), &end), *end == '\0')) {
    v = std::strtod(t.c_str(), nullptr);
  } else {
    v = t;  // a plain YAML string (a frame id)
  }
  return setParam(p, name, v);
}

std::string paramText(const Params& p, const ParamSpec& s) {
  const void* f = s.get(p);
  switch (s.type) {
    case Type::kBool:
      return *static_cast<const bool*>(f) ? "true" : "false";
    case Type::kInt:
    case Type::kDouble: {
      const double v = numberOf(s, p);
      std::string t = exactNumber(v);
      if (s.type == Type::kDouble) {
        // YAML 1.1 (rosparam's reader) takes "1e-05" for a string: a float needs its dot.
        const std::size_t e = t.find('e');
        if (t.find('.') == std::string::npos) t.insert(e == std::string::npos ? t.size() : e, ".0");
      }
      return t;
    }
    case Type::kString: {
      // Quoted: YAML 1.1 would read an unquoted off/on as a boolean, a digit string as a number.
      return "\"" + *static_cast<const std::string*>(f) + "\"";
    }
  }
  return "";
}

std::string validate(const Params& p) {
  for (const char* g : {"grid", "icp", "tracker", "node"}) {
    const std::string e = validateGroup(p, g);
    if (!e.empty()) return e;
  }
  return "";
}

std::string validate(const GridParams& g) {
  Params p;
  p.grid = g;
  return validateGroup(p, "grid");
}
std::string validate(const AlignerParams& a) {
  Params p;
  p.aligner = a;
  return validateGroup(p, "icp");
}
std::string validate(const TrackerParams& t) {
  Params p;
  p.tracker = t;
  return validateGroup(p, "tracker");
}

std::string annotatedYaml() {
  const Params defaults;
  std::ostringstream out;
  out << "# ll3d_aligner parameters (private to the nodelet; ll3d_align_bag --params reads the "
         "same\n"
         "# file). Generated by `ll3d_params` from the parameter table (core/params.hpp): every\n"
         "# value is the default; a parameter left out takes it. Each line: name: value  # "
         "meaning\n"
         "# [unit] (allowed range). A bad value or an unknown name stops the nodelet naming it.\n";
  std::string group;
  for (const ParamSpec& s : paramTable()) {
    if (group != s.group) {
      group = s.group;
      out << "\n# ---- "
          << (group == "grid"      ? "the voxel grid (GridParams)"
              : group == "icp"     ? "ICP (AlignerParams)"
              : group == "tracker" ? "motion model, search, gates, recovery (TrackerParams)"
                                   : "the node and the tools (NodeSettings)")
          << " ----\n";
    }
    std::string line = std::string(s.name) + ": " + paramText(defaults, s);
    if (line.size() < 32) line.resize(32, ' ');
    const std::string unit = s.unit;
    std::string range;
    if (s.type == Type::kBool) {
      range = "true|false";
    } else if (s.type == Type::kString) {
      range = s.choices[0] != '\0' ? s.choices : "string";
    } else {
      range = rangeText(s);
      if (range.rfind("in ", 0) == 0) range = range.substr(3);
      const std::size_t u = range.rfind(' ' + unit);
      if (!unit.empty() && u != std::string::npos && u + unit.size() + 1 == range.size()) {
        range.resize(u);
      }
    }
    out << line << " # " << s.doc
        << (unit.empty() || unit == "bool" || unit == "-" ? "" : " [" + unit + "]") << " (" << range
        << ")\n";
  }
  return out.str();
}

std::string loadParamsText(const std::string& text, const std::string& origin, Params* p) {
  Params read = *p;  // *p changes only when the whole text was read
  std::istringstream in(text);
  std::string line;
  for (int n = 1; std::getline(in, line); ++n) {
    // A '#' starts a comment unless it is inside quotes.
    bool quoted = false;
    char quote = 0;
    for (std::size_t i = 0; i < line.size(); ++i) {
      if (!quoted && (line[i] == '"' || line[i] == '\'')) {
        quoted = true;
        quote = line[i];
      } else if (quoted && line[i] == quote) {
        quoted = false;
      } else if (!quoted && line[i] == '#') {
        line.resize(i);
        break;
      }
    }
    if (trim(line).empty()) continue;
    const auto colon = line.find(':');
    if (colon == std::string::npos) {
      return origin + ":" + std::to_string(n) + ": expected 'name: value'";
    }
    const std::string key = trim(line.substr(0, colon)), value = trim(line.substr(colon + 1));
    const std::string e = setParamText(&read, key, value);
    if (!e.empty()) return origin + ":" + std::to_string(n) + ": " + e;
  }
  *p = read;
  return "";
}

std::string loadParamsFile(const std::string& path, Params* p) {
  std::ifstream f(path);
  if (!f) return "cannot open parameters file '" + path + "'";
  std::ostringstream text;
  text << f.rdbuf();
  return loadParamsText(text.str(), path, p);
}

}  // namespace ll3d_aligner
