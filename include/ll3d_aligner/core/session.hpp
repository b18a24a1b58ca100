// One aligner session: what happens to each sweep between the message and the published pose,
// written once for the nodelet, the offline tool and the fuzzers. It checks the sweep's frame,
// keeps the odometry reference, deskews raw sweeps, runs the Tracker, decides what is published,
// keeps the path and counts every outcome. ROS-free.
#pragma once

#include <cstdint>
#include <deque>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "ll3d_aligner/core/params.hpp"

namespace ll3d_aligner {

/// One sweep as it reaches the aligner.
struct SweepInput {
  /// Cloud-frame points (non-finite ones are skipped). Empty with a non-empty `refused`: the
  /// message itself was refused by the conversion.
  const PointVector* points = nullptr;
  /// Per-point times relative to `stamp` [s], one per point (deskew); null or empty = none.
  const std::vector<float>* times = nullptr;
  double stamp = 0.0;
  std::string frame;  ///< the cloud frame (header.frame_id)
  /// u = R_L^C ẑ (eq. 9), when the gravity reference was available at the stamp.
  std::optional<Eigen::Vector3d> gravity_up;
  /// odom_from_cloud at the stamp, when an odometry frame is configured and was available: the
  /// session differences consecutive ones into the Tracker's hint.
  std::optional<Eigen::Isometry3d> odom_pose;
  /// Why the message was refused before it became points ("" = it was not).
  std::string refused;
  /// The stamp of the newest sweep of the stream the caller dropped unprocessed before this one
  /// (an overloaded caller), NaN = none: the stamp gap is measured from it (Tracker::noteDropped).
  double dropped_stamp = std::numeric_limits<double>::quiet_NaN();
};

/// What became of one sweep.
struct SessionResult {
  enum class Outcome {
    kRefused,    ///< the message or its frame was refused: nothing happened
    kSkipped,    ///< the tracker skipped it (stamp, no point): nothing published
    kStarted,    ///< a grid was started with it
    kAligned,    ///< aligned and inserted
    kPredicted,  ///< rejected by a gate: the pose is the prediction (dead reckoning), published
  };
  Outcome outcome = Outcome::kRefused;
  bool publish = false;   ///< a pose (tf, odometry, path) goes out for this sweep
  bool cleared = false;   ///< the cloud frame changed: the grid and the pose were dropped
  bool deskewed = false;  ///< the points were moved to the stamp's instant (raw sweep)
  SweepResult sweep;      ///< the tracker's account (not for kRefused)
  std::string message;    ///< why refused / skipped / rejected / reset
};

/// Every outcome and fault, counted since the session started.
struct SessionCounters {
  std::uint64_t received = 0, refused = 0, processed = 0;
  std::uint64_t started = 0, aligned = 0, predicted = 0, skipped = 0;
  std::uint64_t resets = 0, restarts = 0, frame_changes = 0;
  std::uint64_t duplicate_stamps = 0, earlier_stamps = 0, stamp_jumps = 0, time_gaps = 0;
  std::uint64_t no_gravity = 0, gravity_refused = 0, hints_refused = 0;
  std::uint64_t wide_searches = 0, maneuvers = 0, down_weighted = 0, weak_sweeps = 0;
  std::uint64_t deskewed = 0, hypothesis_switches = 0, turns_ended = 0, turns_changed = 0;
  /// Sweeps some of whose points were not aligned: where something moved in
  /// (SweepResult::moved_in).
  std::uint64_t with_moved_in = 0;
};

class Session {
 public:
  explicit Session(const Params& params);

  SessionResult process(const SweepInput& in);

  /// The ~reset service: the grid, the pose and the motion dropped, as at start-up; the next
  /// sweep starts a new grid at its own origin (level when gravity is known). The resets the
  /// tracker does itself (failures, a restart of the stamps) keep the pose instead.
  void reset();
  /// Continues on a saved grid (core/map_io) at `grid_from_cloud` for sweeps of `sensor_frame`
  /// ("" = the first sweep's frame).
  void resume(VoxelGrid&& grid, const Eigen::Isometry3d& grid_from_cloud,
              const std::string& sensor_frame);

  const Tracker& tracker() const { return tracker_; }
  const SessionCounters& counters() const { return counters_; }
  /// The published poses (stamp, grid_from_cloud), at most node.path_length of them.
  const std::deque<std::pair<double, Eigen::Isometry3d>>& path() const { return path_; }
  /// The frame of the sweeps the grid was built from ("" before the first).
  const std::string& cloudFrame() const { return cloud_frame_; }
  /// The stamp the next odometry hint is relative to (NaN: none yet).
  double lastStamp() const { return tracker_.lastStamp(); }

 private:
  Params params_;
  Tracker tracker_;
  std::string cloud_frame_;
  std::optional<Eigen::Isometry3d> last_odom_;  // odom_from_cloud of the tracker's last sweep
  std::deque<std::pair<double, Eigen::Isometry3d>> path_;
  SessionCounters counters_;
};

}  // namespace ll3d_aligner
