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

/// The directory holding the shared data sets (kitti_00_scans/, ...): $LL3D_DATA_DIR when set
/// and non-empty, else ../shared/data next to the source tree as configured at build time.
std::string sharedDataDir();

/// "" when sharedDataDir()/`subdir` is a directory; else a message naming the path looked at,
/// where it came from and LL3D_DATA_DIR (for a test to skip with, GTEST_SKIP() << message).
std::string missingSharedData(const std::string& subdir);

}  // namespace io
}  // namespace ll3d_aligner
