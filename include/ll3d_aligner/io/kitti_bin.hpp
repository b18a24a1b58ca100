// Reading KITTI Velodyne `.bin` sweeps (little-endian float32 x y z intensity per point).
#pragma once

#include <string>

#include "ll3d_aligner/core/types.hpp"

namespace ll3d_aligner {
namespace io {

/// Reads `path` into `points` (x, y, z; intensity dropped) and, when given, `intensity`.
/// Returns an empty string on success, else a message naming the problem (missing file, size
/// not a multiple of 16 bytes).
std::string readKittiBin(const std::string& path, PointVector* points,
                         std::vector<float>* intensity = nullptr);

/// ../shared/data as configured at build time, or $LL3D_DATA_DIR when set.
std::string sharedDataDir();

}  // namespace io
}  // namespace ll3d_aligner
