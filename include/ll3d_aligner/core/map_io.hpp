// A map that survives restarts (issue 6): the voxel grid saved to and loaded from a versioned,
// checksummed binary file written atomically, and a PCD export of its surfels. ROS-free; errors
// come back as messages (nothing is logged here). The format is described in map_io.cpp.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "ll3d_aligner/core/voxel_grid.hpp"

namespace ll3d_aligner {

/// What a map file holds besides the grid parameters and the voxels.
struct MapInfo {
  std::string frame_id;      ///< frame the grid is in (the nodelet's grid_frame); not empty
  std::string sensor_frame;  ///< frame of the sweeps grid_from_sensor refers to ("" = none)
  bool has_pose = false;     ///< grid_from_sensor holds the pose when the map was saved
  Eigen::Isometry3d grid_from_sensor = Eigen::Isometry3d::Identity();
};

/// Outcome of a map operation.
struct MapStatus {
  bool ok = false;
  std::string message;     ///< why it failed ("" when ok)
  std::size_t voxels = 0;  ///< voxels written or read
  std::size_t bytes = 0;   ///< bytes written or read
};

/// The format version this build writes; it reads only this one.
constexpr std::uint32_t kMapFormatVersion = 1;

/// What a map file stores of a grid, copied out of it: the nodelet takes it under its tracker
/// lock (a copy of the live voxels, no file work) and encodes and writes it after releasing it.
struct MapSnapshot {
  GridParams params;
  Eigen::Vector3i box_key = Eigen::Vector3i::Zero();  ///< key of the box's minimum corner
  std::vector<VoxelGrid::StoredVoxel> voxels;         ///< in storage order
  std::size_t surfels = 0;
};
MapSnapshot snapshotOf(const VoxelGrid& grid);

/// The map file's bytes for the snapshot and `info` into *bytes. Fails only on an empty or
/// over-long frame id, leaving *bytes empty.
MapStatus encodeMap(const MapSnapshot& snapshot, const MapInfo& info,
                    std::vector<std::uint8_t>* bytes);
/// The same for a grid.
MapStatus encodeMap(const VoxelGrid& grid, const MapInfo& info, std::vector<std::uint8_t>* bytes);

/// Checks `data` completely (size, magic, version, checksum, grid parameters, box, every voxel
/// record) into a fresh grid, and only then replaces *grid and *info: on failure both are
/// untouched. `params` are the running grid parameters; a map made with other parameters is
/// refused (its voxels and surfels would mean something else), naming the parameter.
MapStatus decodeMap(const std::uint8_t* data, std::size_t size, const GridParams& params,
                    VoxelGrid* grid, MapInfo* info);

/// Replaces `path` by `bytes` atomically: a temporary file in the same directory, written and
/// fsync'ed, renamed over `path`, then the directory fsync'ed. On failure `path` keeps its old
/// content and the temporary is removed. Temporaries left by a killed process (their name holds
/// its pid) are removed first.
MapStatus writeFileAtomically(const std::string& path, const std::vector<std::uint8_t>& bytes);

/// encodeMap + writeFileAtomically.
MapStatus saveMap(const std::string& path, const VoxelGrid& grid, const MapInfo& info);

/// Reads `path` (its size checked against the largest map `params` allow before anything is
/// allocated) and decodes it as decodeMap does.
MapStatus loadMap(const std::string& path, const GridParams& params, VoxelGrid* grid,
                  MapInfo* info);

/// The valid surfels as a binary PCD v0.7 (fields x y z normal_x normal_y normal_z, float32, in
/// the grid frame; point = the voxel's mean projected onto its plane), loadable by
/// pcl::io::loadPCDFile into pcl::PointNormal. `frame_id` goes into a comment line.
std::vector<std::uint8_t> encodeSurfelsPcd(const MapSnapshot& snapshot,
                                           const std::string& frame_id);
std::vector<std::uint8_t> encodeSurfelsPcd(const VoxelGrid& grid, const std::string& frame_id);

/// encodeSurfelsPcd + writeFileAtomically.
MapStatus exportSurfelsPcd(const std::string& path, const VoxelGrid& grid,
                           const std::string& frame_id);

/// CRC-32 (IEEE 802.3, as zlib's crc32) of `size` bytes, continuing from `crc` (0 to start).
std::uint32_t crc32(const std::uint8_t* data, std::size_t size, std::uint32_t crc = 0);

}  // namespace ll3d_aligner
