// Every parameter of the package in one table: its name, type, unit, range and documentation, and
// the field it sets. The nodelet's loader, the offline tools' --params/--set, validation, the
// tests and config/aligner.yaml (checked against it) all go through this table. ROS-free.
#pragma once

#include <functional>
#include <string>
#include <variant>
#include <vector>

#include "ll3d_aligner/core/tracker.hpp"

namespace ll3d_aligner {

/// The settings of the ROS node and the offline tools (frames, outputs, map persistence, raw
/// sweeps). Plain data: the ROS layer reads them through the table like the others.
struct NodeSettings {
  std::string grid_frame = "grid";          ///< frame of the voxel grid (tf parent we publish)
  std::string gravity_frame = "local_utm";  ///< z opposite to gravity; "" = no regularizer
  bool publish_tf = true;                   ///< broadcast grid → cloud frame (or child)
  std::string publish_child_frame;          ///< "" = the cloud frame; else grid → this frame
  std::string odom_frame;                   ///< "" = no odometry hint
  double tf_timeout = 0.05;                 ///< wait for each tf lookup at most this [s]
  int path_length = 1000;                   ///< poses kept in ~path
  double surfels_rate = 1.0;                ///< ~surfels publication rate [Hz]; 0 = off
  int queue_size = 2;                       ///< subscriber queue of metaspin
  std::string map_file;                     ///< "" = off; loaded at start, written by ~save_map
  bool save_map_on_shutdown = false;        ///< save to map_file when the nodelet is unloaded
  std::string map_pcd_file;                 ///< "" = off; else each save also exports the surfels
  /// Raw sweeps: "auto" deskews when the cloud carries a per-point time field a driver is known
  /// for, "on" also from the azimuth when it has none, "off" never. Off by default: a cloud that
  /// was deskewed upstream often keeps its driver's time field (the built-in drives do), and
  /// deskewing it again costs more than not deskewing a raw one (docs/results.md).
  std::string deskew = "off";
  /// Which instant the header stamp is: "start" or "end" of the sweep, or "auto" (the driver's
  /// convention: start, or end when a Velodyne time field is ≤ 0).
  std::string stamp_at = "auto";
  double max_sweep_duration = 0.2;  ///< a time field spanning more is refused [s]
  double sweep_period = 0.1;        ///< spin period, for times from the azimuth (deskew "on") [s]
  /// Spin direction seen from above (+z), for times from the azimuth: "clockwise" (Velodyne,
  /// Ouster, Hesai in their ROS frames) or "counter_clockwise".
  std::string spin_direction = "clockwise";
};

/// All parameters.
struct Params {
  GridParams grid;
  AlignerParams aligner;
  TrackerParams tracker;
  NodeSettings node;
};
using CoreParams = Params;

/// A value as a parameter source gives it (YAML, the ROS parameter server, the command line).
using ParamValue = std::variant<bool, long long, double, std::string>;

/// One row of the table.
struct ParamSpec {
  enum class Type { kBool, kInt, kDouble, kString };
  const char* name;
  const char* group;  ///< "grid", "icp", "tracker", "node"
  Type type;
  const char* unit;
  /// Numbers: the allowed range, min < v < max or min ≤ v ≤ max (`min_open`, `max_open`).
  double min, max;
  bool min_open, max_open;
  /// Strings: the allowed values separated by '|' ("" = any; frames and paths are checked by
  /// validate()).
  const char* choices;
  const char* doc;
  std::function<void*(Params&)> field;
  const void* get(const Params& p) const { return field(const_cast<Params&>(p)); }
};

/// The table, in the order of config/aligner.yaml.
const std::vector<ParamSpec>& paramTable();
/// The row of `name`, or nullptr.
const ParamSpec* findParam(const std::string& name);
/// The nearest name in the table (for "did you mean").
std::string closestParamName(const std::string& name);

/// Sets `name` from `value`. A double accepts an integer; an integer must be one, in range of
/// int; a bool and a string must be those. Returns "" or an error naming the parameter (an
/// unknown name: the closest real one). Ranges are checked by validate(), not here.
std::string setParam(Params* p, const std::string& name, const ParamValue& value);
/// The same from text as written in a YAML file or on a command line ("true", "3", "1e-4",
/// "grid", "\"\"").
std::string setParamText(Params* p, const std::string& name, const std::string& text);
/// The value of `name` as text (as the YAML file writes it).
std::string paramText(const Params& p, const ParamSpec& spec);

/// "" when every parameter is in its range and they agree with each other, else the first error
/// ("NAME must be RANGE (got V)").
std::string validate(const Params& p);

/// config/aligner.yaml as it should be: every parameter of the table with its default, meaning,
/// unit and range, by group.
std::string annotatedYaml();

/// Reads the flat `name: value  # comment` lines of a parameters file (config/aligner.yaml, the
/// same file rosparam loads for the nodelet). An unknown name is an error naming the closest one;
/// values are read as YAML scalars. Returns "" or an error with the line number; on an error *p
/// is unchanged.
std::string loadParamsFile(const std::string& path, Params* p);
/// The same for the text of such a file (`origin` names it in errors). *p is changed only when
/// every line was read.
std::string loadParamsText(const std::string& text, const std::string& origin, Params* p);

}  // namespace ll3d_aligner
