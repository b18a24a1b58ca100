#include "ll3d_aligner/core/params.hpp"

#include <cstdlib>
#include <fstream>
#include <functional>
#include <map>

namespace ll3d_aligner {
namespace {

using Setter = std::function<bool(CoreParams*, const std::string&)>;

bool toDouble(const std::string& s, double* v) {
  char* end = nullptr;
  *v = std::strtod(s.c_str(), &end);
  return end != s.c_str() && *end == '\0';
}
bool toBool(const std::string& s, bool* v) {
  if (s == "true" || s == "True" || s == "1") return (*v = true), true;
  if (s == "false" || s == "False" || s == "0") return (*v = false), true;
  return false;
}
template <typename T>
Setter num(T CoreParams::*group, double T::*field) {
  return [=](CoreParams* p, const std::string& s) { return toDouble(s, &((p->*group).*field)); };
}
template <typename T>
Setter integer(T CoreParams::*group, int T::*field) {
  return [=](CoreParams* p, const std::string& s) {
    double v;
    if (!toDouble(s, &v) || v != static_cast<double>(static_cast<long long>(v)) || v > 2e9 ||
        v < -2e9)
      return false;
    (p->*group).*field = static_cast<int>(v);
    return true;
  };
}
template <typename T>
Setter boolean(T CoreParams::*group, bool T::*field) {
  return [=](CoreParams* p, const std::string& s) { return toBool(s, &((p->*group).*field)); };
}

const std::map<std::string, Setter>& table() {
  static const std::map<std::string, Setter> t = {
      {"voxel_size", num(&CoreParams::grid, &GridParams::voxel_size)},
      {"half_extent_xy", num(&CoreParams::grid, &GridParams::half_extent_xy)},
      {"z_min", num(&CoreParams::grid, &GridParams::z_min)},
      {"z_max", num(&CoreParams::grid, &GridParams::z_max)},
      {"min_points", integer(&CoreParams::grid, &GridParams::min_points)},
      {"max_planarity_ratio", num(&CoreParams::grid, &GridParams::max_planarity_ratio)},
      {"max_points_per_voxel", integer(&CoreParams::grid, &GridParams::max_points_per_voxel)},
      {"surfel_refresh_fraction", num(&CoreParams::grid, &GridParams::surfel_refresh_fraction)},
      {"confirm_sweeps", integer(&CoreParams::grid, &GridParams::confirm_sweeps)},
      {"max_iterations", integer(&CoreParams::aligner, &AlignerParams::max_iterations)},
      {"translation_tolerance", num(&CoreParams::aligner, &AlignerParams::translation_tolerance)},
      {"rotation_tolerance", num(&CoreParams::aligner, &AlignerParams::rotation_tolerance)},
      {"pitch_roll_weight", num(&CoreParams::aligner, &AlignerParams::pitch_roll_weight)},
      {"max_alignment_points", integer(&CoreParams::aligner, &AlignerParams::max_alignment_points)},
      {"coarse_alignment_points",
       integer(&CoreParams::aligner, &AlignerParams::coarse_alignment_points)},
      {"coarse_tolerance_factor",
       num(&CoreParams::aligner, &AlignerParams::coarse_tolerance_factor)},
      {"gate_distance", num(&CoreParams::aligner, &AlignerParams::gate_distance)},
      {"accelerate", boolean(&CoreParams::aligner, &AlignerParams::accelerate)},
      {"threads", integer(&CoreParams::aligner, &AlignerParams::threads)},
      {"subsample_seed",
       [](CoreParams* p, const std::string& s) {
         double v;
         if (!toDouble(s, &v) || v < 0 || v > 4294967295.0) return false;
         p->aligner.subsample_seed = static_cast<std::uint32_t>(v);
         return true;
       }},
      {"acceleration_noise", num(&CoreParams::tracker, &TrackerParams::acceleration_noise)},
      {"acceleration_sigma", num(&CoreParams::tracker, &TrackerParams::acceleration_sigma)},
      {"acceleration_time", num(&CoreParams::tracker, &TrackerParams::acceleration_time)},
      {"angular_velocity_time", num(&CoreParams::tracker, &TrackerParams::angular_velocity_time)},
      {"lateral_acceleration_noise",
       num(&CoreParams::tracker, &TrackerParams::lateral_acceleration_noise)},
      {"angular_acceleration_noise",
       num(&CoreParams::tracker, &TrackerParams::angular_acceleration_noise)},
      {"lateral_velocity_sigma", num(&CoreParams::tracker, &TrackerParams::lateral_velocity_sigma)},
      {"max_speed", num(&CoreParams::tracker, &TrackerParams::max_speed)},
      {"alignment_effective_points",
       num(&CoreParams::tracker, &TrackerParams::alignment_effective_points)},
      {"alignment_bias", num(&CoreParams::tracker, &TrackerParams::alignment_bias)},
      {"alignment_min_sigma", num(&CoreParams::tracker, &TrackerParams::alignment_min_sigma)},
      {"odom_velocity_sigma", num(&CoreParams::tracker, &TrackerParams::odom_velocity_sigma)},
      {"odom_angular_velocity_sigma",
       num(&CoreParams::tracker, &TrackerParams::odom_angular_velocity_sigma)},
      {"fine_search_sigma", num(&CoreParams::tracker, &TrackerParams::fine_search_sigma)},
      {"coarse_levels", integer(&CoreParams::tracker, &TrackerParams::coarse_levels)},
      {"innovation_gate", num(&CoreParams::tracker, &TrackerParams::innovation_gate)},
      {"maneuver_factor", num(&CoreParams::tracker, &TrackerParams::maneuver_factor)},
      {"min_inlier_fraction", num(&CoreParams::tracker, &TrackerParams::min_inlier_fraction)},
      {"min_relative_inlier_fraction",
       num(&CoreParams::tracker, &TrackerParams::min_relative_inlier_fraction)},
      {"max_residual_rms", num(&CoreParams::tracker, &TrackerParams::max_residual_rms)},
      {"max_gravity_angle", num(&CoreParams::tracker, &TrackerParams::max_gravity_angle)},
      {"max_consecutive_failures",
       integer(&CoreParams::tracker, &TrackerParams::max_consecutive_failures)},
      {"max_stamp_gap", num(&CoreParams::tracker, &TrackerParams::max_stamp_gap)},
      {"restart_sweeps", integer(&CoreParams::tracker, &TrackerParams::restart_sweeps)},
  };
  return t;
}

std::string trim(const std::string& s) {
  const auto b = s.find_first_not_of(" \t\r\"'"), e = s.find_last_not_of(" \t\r\"'");
  return b == std::string::npos ? "" : s.substr(b, e - b + 1);
}

}  // namespace

bool isCoreParam(const std::string& name) { return table().count(name) > 0; }

std::string setParam(CoreParams* p, const std::string& name, const std::string& value) {
  const auto it = table().find(name);
  if (it == table().end()) return "unknown parameter '" + name + "'";
  if (!it->second(p, value)) return "parameter '" + name + "': cannot read '" + value + "'";
  return "";
}

std::string validate(const CoreParams& p) {
  std::string e = validate(p.grid);
  if (e.empty()) e = validate(p.aligner);
  if (e.empty()) e = validate(p.tracker);
  return e;
}

std::string loadParamsFile(const std::string& path, CoreParams* p) {
  std::ifstream f(path);
  if (!f) return "cannot open parameters file '" + path + "'";
  std::string line;
  for (int n = 1; std::getline(f, line); ++n) {
    const auto hash = line.find('#');
    if (hash != std::string::npos) line.resize(hash);
    if (trim(line).empty()) continue;
    const auto colon = line.find(':');
    if (colon == std::string::npos)
      return path + ":" + std::to_string(n) + ": expected 'name: value'";
    const std::string key = trim(line.substr(0, colon)), value = trim(line.substr(colon + 1));
    if (!isCoreParam(key)) continue;  // ROS settings
    const std::string e = setParam(p, key, value);
    if (!e.empty()) return path + ":" + std::to_string(n) + ": " + e;
  }
  return "";
}

}  // namespace ll3d_aligner
