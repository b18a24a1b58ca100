// All core parameters by name (the struct field names, as in config/aligner.yaml): one table for
// the offline tools and benchmarks. ROS-free.
#pragma once

#include <string>
#include <vector>

#include "ll3d_aligner/core/tracker.hpp"

namespace ll3d_aligner {

struct CoreParams {
  GridParams grid;
  AlignerParams aligner;
  TrackerParams tracker;
};

/// Sets the parameter `name` from its text `value`. Returns "" or an error naming the parameter
/// (unknown name, not a number / bool).
std::string setParam(CoreParams* p, const std::string& name, const std::string& value);
/// True when `name` is one of the core's parameters.
bool isCoreParam(const std::string& name);
/// "" when every struct is valid, else the first error.
std::string validate(const CoreParams& p);
/// Reads the flat `name: value  # comment` lines of a parameters file (config/aligner.yaml);
/// keys that are not core parameters (the ROS settings) are ignored. Returns "" or an error with
/// the line number.
std::string loadParamsFile(const std::string& path, CoreParams* p);

}  // namespace ll3d_aligner
