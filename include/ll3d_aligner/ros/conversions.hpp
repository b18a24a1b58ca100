// The one place where ROS messages meet the core's types: PointCloud2 ⇄ PointVector (and the
// per-point times of raw sweeps) and Eigen::Isometry3d ⇄ geometry_msgs::Transform / Pose.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include <geometry_msgs/Pose.h>
#include <geometry_msgs/Transform.h>
#include <sensor_msgs/PointCloud2.h>
#include <std_msgs/Header.h>
#include <visualization_msgs/Marker.h>

#include "ll3d_aligner/core/params.hpp"
#include "ll3d_aligner/core/types.hpp"

namespace ll3d_aligner {

class VoxelGrid;

/// Reads the x/y/z fields (FLOAT32 or FLOAT64, count 1; other fields ignored) of `msg` into
/// `out`, skipping non-finite points (their number goes to `skipped_non_finite` when non-null).
/// Returns "" on success, else a message naming the problem, with `out` left empty. The layout
/// (point_step, row_step, offsets, data size) is checked before any byte is read, and every read
/// is bounds-checked: a hostile message cannot make it read out of bounds. A cloud with no point
/// (width·height = 0) is valid whatever its fields and yields an empty vector. Big-endian data is
/// rejected.
std::string readPointCloud2(const sensor_msgs::PointCloud2& msg, PointVector* out,
                            std::size_t* skipped_non_finite);

/// Which instant of the sweep the header stamp is.
enum class StampAt {
  kAuto,   ///< the driver's convention (the time values tell, see readPointTimes)
  kStart,  ///< the start of the sweep (its first firing)
  kEnd,    ///< the end of the sweep (its last firing)
};
/// "auto", "start", "end" → StampAt; false (and `*out` untouched) for anything else.
bool parseStampAt(const std::string& s, StampAt* out);

struct PointTimeOptions {
  StampAt stamp_at = StampAt::kAuto;
  /// A time field whose returned times span more than this, or any of whose times lies farther
  /// than this from the header stamp, is refused [s] (> 0; default: two 10 Hz sweeps).
  double max_sweep_duration = 0.2;
  /// A FLOAT64 field holds absolute times when its values' mid-range lies within this of the
  /// header stamp (as seconds, or as nanoseconds), relative seconds when within this of 0; the
  /// nearer wins [s] (> 0).
  double absolute_window = 1.0;
  /// Times within this of the stamp still count as "at" it, when telling whether the stamp is
  /// the start or the end of the sweep [s] (≥ 0): a Velodyne stamped at its last packet has that
  /// packet's points up to its duration (1.3 ms for a VLP-16) after the stamp.
  double stamp_tolerance = 2e-3;
  /// "" = find the field by the drivers' names; else only this field (missing = an error).
  std::string field;
};

/// What readPointTimes found.
struct PointTimeInfo {
  enum class Unit { kNone, kSeconds, kNanoseconds };
  enum class Origin { kNone, kRelative, kAbsolute };  ///< values relative to an instant, or epoch
  enum class Instant { kUnknown, kStart, kEnd, kWithin };
  std::string field;          ///< the field used; "" = none
  std::string driver;         ///< the driver whose convention it matches; "none" without a field
  std::uint8_t datatype = 0;  ///< sensor_msgs::PointField datatype of the field
  Unit unit = Unit::kNone;
  Origin origin = Origin::kNone;
  /// Where the header stamp lies in the sweep, from the returned times (start: none before it,
  /// end: none after it, within: both, beyond `stamp_tolerance`).
  Instant stamp = Instant::kUnknown;
  double shift = 0.0;   ///< added to the relative values to refer them to the stamp [s]
  double min = 0.0;     ///< earliest returned time, relative to the stamp [s]
  double max = 0.0;     ///< latest [s]
  double span = 0.0;    ///< max − min [s]
  std::string warning;  ///< a consistency note that did not refuse the times ("" = none)
};
/// One line for diagnostics, e.g. "field 'time' (velodyne, FLOAT32 s relative), stamp at the end,
/// times -0.0998..0.0012 s".
std::string describe(const PointTimeInfo& info);

/// Per-point times of `msg` in seconds relative to its header stamp (negative: before it), one
/// per point that readPointCloud2 returns, in the same order: `(*times)[i]` belongs to the i-th
/// point of readPointCloud2(msg, ...) (the same layout checks and errors, and the same skipping
/// of points with a non-finite x/y/z, whose times are not read).
///
/// The time field is found by name and datatype as the drivers publish it (count 1, within
/// point_step):
///  - `time`, FLOAT32: velodyne_pointcloud, seconds relative to the header stamp, which the
///    driver sets to its first packet (times ≥ 0) or, by default, its last one (times ≤ 0);
///    FLOAT64 `time` is read as a FLOAT64 `timestamp` (below);
///  - `t`, UINT32: ouster_ros, nanoseconds after the header stamp (the scan's first column);
///  - `offset_time`, UINT32: Livox CustomMsg converted to PointCloud2, nanoseconds after the
///    header stamp (the CustomMsg's timebase);
///  - `timestamp`, FLOAT64: absolute times, seconds since the epoch (HesaiLidar_ROS_2.0,
///    rslidar_sdk, both stamping the header at the first or the last point) or nanoseconds
///    (livox_ros_driver2, stamping the header at the first point); relative seconds are accepted
///    too: which one is told from the values (PointTimeOptions::absolute_window). (Relative
///    nanoseconds in a FLOAT64 are not: any small clock, e.g. seconds since power-on, would pass
///    for them.)
/// The first of `t`, `offset_time`, `time`, `timestamp` present is used; a field of one of these
/// names with another datatype or count, or extending beyond point_step, is an error (not
/// ignored). No time field: "" with `times` empty and info.driver "none".
///
/// The stamp's instant: relative values are relative to the stamp by every driver above, and are
/// returned as they are with StampAt::kAuto. With kStart (kEnd) the caller says the stamp is the
/// sweep's start (end): values that are all ≤ stamp_tolerance (≥ −stamp_tolerance) were measured
/// from the other end (an old velodyne_pointcloud: times from the first packet, stamp at the
/// last) and are shifted so that the earliest (latest) is 0; values on both sides of the stamp
/// are kept, with a warning. Absolute values are exact whatever the option (a contradiction is a
/// warning). info.stamp reports what the returned times show.
///
/// Refused, with a message and `times` empty (the caller then aligns the sweep undeskewed): a
/// non-finite time, returned times spanning more than max_sweep_duration or lying farther than
/// that from the stamp (absolute times of another clock, nanoseconds taken for seconds...), a
/// FLOAT64 field whose values are near neither the stamp nor 0, invalid options. Monotonicity is
/// not checked: no order holds across the drivers' layouts (ouster_ros destaggers each row by its
/// own shift, dual returns repeat a block's times, clouds get sorted by ring), and deskew needs
/// none. Times all equal (a field the driver leaves at 0) are returned, with a warning. Like
/// readPointCloud2, every read is bounds-checked and big-endian data is refused.
std::string readPointTimes(const sensor_msgs::PointCloud2& msg, const PointTimeOptions& options,
                           std::vector<float>* times, PointTimeInfo* info);

/// A PointCloud2 field description (for code that builds clouds of a given layout: the tools,
/// tests, fuzz seeds).
inline sensor_msgs::PointField pointField(const std::string& name, std::uint32_t offset,
                                          std::uint8_t datatype, std::uint32_t count = 1) {
  sensor_msgs::PointField f;
  f.name = name;
  f.offset = offset;
  f.datatype = datatype;
  f.count = count;
  return f;
}

/// Writes `points` transformed by `transform` as a dense x/y/z FLOAT32 cloud (height 1).
void writePointCloud2(const PointVector& points, const Eigen::Isometry3d& transform,
                      const std_msgs::Header& header, sensor_msgs::PointCloud2* msg);

/// The grid's surfels as one rviz TRIANGLE_LIST marker (ns "surfels", id 0, in `header`'s frame,
/// identity pose): each surfel a square of 0.8·s in its plane (s the voxel size) centred on its
/// voxel's mean projected onto the plane, as two triangles (6 points), coloured by |normal| (x
/// red, y green, z blue). Action DELETE when there is no surfel (the previous one is removed).
void surfelMarker(const VoxelGrid& grid, const std_msgs::Header& header,
                  visualization_msgs::Marker* m);

/// Rigid transforms. The quaternion of a message is normalized on the way in (a slightly
/// non-unit quaternion from a hand-written tf must not shear the points).
Eigen::Isometry3d toEigen(const geometry_msgs::Transform& msg);
Eigen::Isometry3d toEigen(const geometry_msgs::Pose& msg);
geometry_msgs::Transform toTransformMsg(const Eigen::Isometry3d& T);
geometry_msgs::Pose toPoseMsg(const Eigen::Isometry3d& T);

/// The per-point times a raw sweep is deskewed with, as the node settings ask (NodeSettings::
/// deskew, stamp_at, max_sweep_duration, sweep_period, spin_direction): "off" gives none; "auto"
/// the cloud's time field (readPointTimes); "on" that, or without a field times from the azimuth
/// (timesFromAzimuth; the stamp at the sweep's start unless stamp_at is "end"). `points` are
/// readPointCloud2's of `msg`. A time field that is present but inconsistent gives no times and
/// a message in `*problem` (the sweep is aligned undeskewed); `*source` says where the times came
/// from ("" = none).
void sweepTimes(const sensor_msgs::PointCloud2& msg, const PointVector& points,
                const NodeSettings& settings, std::vector<float>* times, std::string* source,
                std::string* problem);

}  // namespace ll3d_aligner
