#include "ll3d_aligner/core/session.hpp"

#include <algorithm>
#include <cctype>

namespace ll3d_aligner {
namespace {

bool validFrame(const std::string& f) {
  return !f.empty() && f[0] != '/' &&
         std::none_of(f.begin(), f.end(), [](unsigned char c) { return std::isspace(c); });
}

}  // namespace

Session::Session(const Params& params)
    : params_(params), tracker_(params.grid, params.aligner, params.tracker) {}

void Session::reset() {
  tracker_.clear();
  path_.clear();
  last_odom_.reset();
  cloud_frame_.clear();
  ++counters_.resets;
}

void Session::resume(VoxelGrid&& grid, const Eigen::Isometry3d& grid_from_cloud,
                     const std::string& sensor_frame) {
  tracker_.resume(std::move(grid), grid_from_cloud);
  cloud_frame_ = sensor_frame;
  last_odom_.reset();
}

SessionResult Session::process(const SweepInput& in) {
  SessionResult out;
  ++counters_.received;
  if (std::isfinite(in.dropped_stamp)) tracker_.noteDropped(in.dropped_stamp);
  auto refuse = [&](const std::string& why) {
    out.outcome = SessionResult::Outcome::kRefused;
    out.message = why;
    ++counters_.refused;
    return out;
  };
  if (!in.refused.empty()) return refuse(in.refused);
  if (!validFrame(in.frame))
    return refuse("header.frame_id '" + in.frame + "' is not a valid frame id");
  if (in.frame == params_.node.grid_frame) {
    return refuse("header.frame_id is the grid frame '" + in.frame + "'");
  }
  if (in.points == nullptr ||
      std::none_of(in.points->begin(), in.points->end(),
                   [](const Eigen::Vector3f& p) { return finitePoint(p); })) {
    // Nothing to align or insert: not given to the tracker, so that it neither publishes a
    // dead-reckoned pose nor counts a failure.
    return refuse("no finite point");
  }
  // A new cloud frame: the grid and the pose belong to the old one (a map loaded without a
  // sensor frame takes the first sweep's).
  if (tracker_.started() && !cloud_frame_.empty() && in.frame != cloud_frame_) {
    tracker_.clear();
    path_.clear();
    last_odom_.reset();
    out.cleared = true;
    ++counters_.frame_changes;
  }
  cloud_frame_ = in.frame;
  std::optional<Eigen::Isometry3d> hint;
  if (in.odom_pose && last_odom_ && tracker_.started() && in.odom_pose->matrix().allFinite() &&
      last_odom_->matrix().allFinite()) {
    hint = last_odom_->inverse() * *in.odom_pose;  // cloud_prev_from_cloud
  }
  out.sweep = tracker_.process(*in.points, in.stamp, in.gravity_up, hint,
                               in.times != nullptr && !in.times->empty() ? in.times : nullptr);
  const SweepResult& r = out.sweep;
  ++counters_.processed;
  out.deskewed = r.deskewed;
  if (r.deskewed) ++counters_.deskewed;
  if (r.moved_in > 0) ++counters_.with_moved_in;
  out.message = r.message;
  if (r.status != SweepResult::Status::kSkipped) last_odom_ = in.odom_pose;
  if (r.restarted) {
    path_.clear();  // the stamps went back
    ++counters_.restarts;
  }
  if (r.reset) ++counters_.resets;
  switch (r.status) {
    case SweepResult::Status::kSkipped:
      out.outcome = SessionResult::Outcome::kSkipped;
      ++counters_.skipped;
      break;
    case SweepResult::Status::kStarted:
      out.outcome = SessionResult::Outcome::kStarted;
      ++counters_.started;
      break;
    case SweepResult::Status::kAligned:
      out.outcome = SessionResult::Outcome::kAligned;
      ++counters_.aligned;
      break;
    case SweepResult::Status::kRejected:
      out.outcome = SessionResult::Outcome::kPredicted;
      ++counters_.predicted;
      break;
  }
  switch (r.skip) {
    case SweepResult::Skip::kDuplicateStamp:
      ++counters_.duplicate_stamps;
      break;
    case SweepResult::Skip::kEarlierStamp:
      ++counters_.earlier_stamps;
      break;
    case SweepResult::Skip::kStampJump:
      ++counters_.stamp_jumps;
      break;
    default:
      break;
  }
  if (r.status != SweepResult::Status::kSkipped) {
    if (!in.gravity_up) ++counters_.no_gravity;
    if (r.gravity_refused) ++counters_.gravity_refused;
  }
  const bool used =
      r.status == SweepResult::Status::kAligned || r.status == SweepResult::Status::kRejected;
  if (used) {
    if (r.hint_refused) ++counters_.hints_refused;
    if (r.wide_search) ++counters_.wide_searches;
    if (r.maneuver) ++counters_.maneuvers;
    if (r.hypothesis_switched) ++counters_.hypothesis_switches;
    if (r.turn_ended) ++counters_.turns_ended;
    if (r.turn_changed) ++counters_.turns_changed;
    if (r.down_weighted) ++counters_.down_weighted;
    if (!r.weak_directions.empty()) ++counters_.weak_sweeps;
    if (r.time_gap > 0.0) ++counters_.time_gaps;
  }
  // Every sweep the tracker did not skip gives a pose: aligned, started, or the prediction of a
  // rejected one (continuous: a reset keeps the pose).
  out.publish = r.status != SweepResult::Status::kSkipped;
  if (out.publish) {
    path_.emplace_back(in.stamp, r.grid_from_cloud);
    while (path_.size() > static_cast<std::size_t>(std::max(1, params_.node.path_length))) {
      path_.pop_front();
    }
  }
  return out;
}

}  // namespace ll3d_aligner
