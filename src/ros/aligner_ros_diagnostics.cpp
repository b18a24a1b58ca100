// /diagnostics of the aligner node: the session's counters and the last sweep's figures
// (AlignerRos::Stats), published by the diagnostic updater on a wall timer and after each sweep.
#include <algorithm>
#include <cmath>
#include <vector>

#include "ll3d_aligner/ros/aligner_ros.hpp"

namespace ll3d_aligner {
namespace {

// The q-quantile (nearest rank) of `v` (not empty).
double quantile(std::vector<double> v, double q) {
  const std::size_t k = std::min(
      v.size() - 1, static_cast<std::size_t>(std::ceil(q * static_cast<double>(v.size()))) - 1);
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(k), v.end());
  return v[k];
}

}  // namespace

void AlignerRos::diagnose(diagnostic_updater::DiagnosticStatusWrapper& stat) {
  std::lock_guard<std::mutex> lock(stats_mutex_);
  Stats& s = stats_;
  const SessionCounters& c = s.counts;
  const ros::WallTime now = ros::WallTime::now();
  const double dt = (now - s.last_diag).toSec();
  const double rate =
      dt > 0.0 ? static_cast<double>(c.processed - s.processed_at_last_diag) / dt : 0.0;
  s.processed_at_last_diag = c.processed;
  s.last_diag = now;

  using diagnostic_msgs::DiagnosticStatus;
  if (s.error_since_diag) {
    stat.summaryf(DiagnosticStatus::WARN, "metaspin rejected: %s", s.last_error.c_str());
  } else if (s.map_warning) {
    stat.summaryf(DiagnosticStatus::WARN, "map file: %s", s.map_status.c_str());
  } else if (!s.have_sweep) {
    stat.summary(DiagnosticStatus::WARN, "no metaspin processed yet");
  } else if (s.last_status.rfind("aligned", 0) != 0 && s.last_status.rfind("started", 0) != 0) {
    stat.summaryf(DiagnosticStatus::WARN, "last sweep %s", s.last_status.c_str());
  } else if (!s.gravity_ok && !settings_.gravity_frame.empty()) {
    stat.summary(DiagnosticStatus::WARN, "no gravity reference: pitch/roll regularizer off");
  } else {
    stat.summary(DiagnosticStatus::OK, "aligning");
  }
  s.error_since_diag = false;

  stat.add("rate [Hz]", rate);
  stat.add("latency [s]", s.latency);
  stat.add("processing time [s]", s.process_seconds);
  stat.add("iterations", s.iterations);
  stat.add("inlier fraction |I|/N", s.inlier_fraction);
  stat.add("cost [m^2]", s.cost);
  stat.add("speed [m/s]", s.speed);
  stat.add("position sigma [m]", s.position_sigma);
  stat.add("regularizer", s.regularized ? "on" : "off");
  stat.add("gravity reference", s.gravity_ok ? "available" : "unavailable");
  stat.add("points", s.points);
  stat.add("non-finite points skipped", s.non_finite);
  stat.add("last sweep", s.last_status);
  stat.add("metaspins received", s.received);
  stat.add("sweeps processed", c.processed);
  stat.add("sweeps aligned", c.aligned);
  stat.add("sweeps rejected", c.predicted);
  stat.add("grids started", c.started);
  stat.add("frames dropped (aligner busy)", s.dropped);
  stat.add("messages rejected", c.refused);
  stat.add("last message error", s.last_error);
  stat.add("tf publish failures", s.tf_failures);
  stat.add("tf lookup failures", s.lookup_failures);
  stat.add("grid voxels", s.voxels);
  stat.add("grid surfels", s.surfels);
  stat.add("grid memory [bytes]", s.memory_bytes);
  stat.add("resets", c.resets);
  stat.add("resets (time jump)", c.restarts);
  stat.add("resets (cloud frame changed)", c.frame_changes);
  stat.add("map file", settings_.map_file.empty() ? std::string("off") : settings_.map_file);
  stat.add("map status", s.map_status);
  stat.add("deskew", settings_.deskew);
  stat.add("per-point times", s.time_source);
  stat.add("sweeps deskewed", c.deskewed);
  stat.add("time fields refused", s.time_field_errors);
  stat.add("last time field problem", s.last_time_problem);
  stat.add("sweeps without gravity reference (regularizer off)", c.no_gravity);
  stat.add("gravity references refused", c.gravity_refused);
  stat.add("odometry hints refused", c.hints_refused);
  stat.add("sweeps with degenerate directions", c.weak_sweeps);
  stat.add("degenerate directions", s.weak_directions);
  stat.add("sweeps with points not aligned (something moved in)", c.with_moved_in);
  stat.add("wide searches", c.wide_searches);
  stat.add("maneuvers", c.maneuvers);
  stat.add("start hypotheses switched", c.hypothesis_switches);
  stat.add("turns ended in weak yaw", c.turns_ended);
  stat.add("turns begun past the process noise", c.turns_changed);
  stat.add("alignments down-weighted", c.down_weighted);
  stat.add("duplicate stamps skipped", c.duplicate_stamps);
  stat.add("earlier stamps skipped", c.earlier_stamps);
  stat.add("forward stamp jumps skipped", c.stamp_jumps);
  stat.add("time gaps bridged", c.time_gaps);
  if (s.latency_count > 0) {
    const std::vector<double> window(
        s.latencies.begin(), s.latencies.begin() + static_cast<std::ptrdiff_t>(s.latency_count));
    stat.add("latency p50 [s]", quantile(window, 0.5));
    stat.add("latency p99 [s]", quantile(window, 0.99));
  } else {
    stat.add("latency p50 [s]", "n/a");
    stat.add("latency p99 [s]", "n/a");
  }
  stat.add("latency window [sweeps]", s.latency_count);
}

}  // namespace ll3d_aligner
