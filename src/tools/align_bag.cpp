// ll3d_align_bag: runs the aligner (the same core and parameters file as the nodelet) over a bag,
// as fast as the CPU allows, without a ROS master. Writes the trajectory (TUM, grid_from_cloud)
// and optionally a bag with the tf and the aligned clouds.
#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <tf2/buffer_core.h>
#include <tf2/exceptions.h>
#include <tf2_msgs/TFMessage.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <optional>
#include <string>
#include <vector>

#include <unistd.h>

#include "cli.hpp"
#include "ll3d_aligner/core/params.hpp"
#include "ll3d_aligner/core/session.hpp"
#include "ll3d_aligner/ros/conversions.hpp"

using namespace ll3d_aligner;
using Clock = std::chrono::steady_clock;

namespace {

void usage() {
  std::fprintf(
      stderr,
      "usage: ll3d_align_bag IN.bag --out TRAJ.tum [--topic /metaspin] [--params aligner.yaml]\n"
      "                      [--set NAME=VALUE ...] [--gravity-frame local_utm | --no-gravity]\n"
      "                      [--odom-frame FRAME] [--out-bag OUT.bag] [--grid-frame grid] "
      "[--quiet]\n"
      "                      [--loop N (1)] [--rss-every K (0)] [--trace TRACE.csv]\n"
      "  TRAJ.tum: 'stamp tx ty tz qx qy qz qw' of grid_from_cloud per sweep.\n"
      "  --loop N: plays the bag N times (a soak); pass k's stamps are shifted forward by\n"
      "    k * (bag duration + 2 s) and no odometry hint crosses the seam; the grid is reset at\n"
      "    each seam (the jump back to the bag's start is no motion a prediction could bridge).\n"
      "  --rss-every K: prints 'rss SWEEPS KiB' (VmRSS of this process) every K sweeps.\n"
      "  --trace TRACE.csv: one line per sweep: what the tracker did (status, search, gates);\n"
      "    H = the alignment's information, step_cov = the pose's published covariance given the\n"
      "    previous sweep's ((dtheta, dp), grid frame), S = the alignment's residual scatter (its\n"
      "    pull summed by surfel, in H's units), each its 21 upper-triangle values row by row;\n"
      "    twist = (omega, v) in the cloud frame [rad/s, m/s], twist_cov its covariance (21);\n"
      "    gravity_sigma = the gravity noise step_cov assumed [rad]; process_ms = the sweep's\n"
      "    wall time in the session [ms], align_ms of it the kept alignment's lookups and steps\n"
      "    (not the other hypotheses'), insert_ms the insert's (free_space_ms of it the\n"
      "    free-space check, refresh_ms the surfels' refresh); moved_in of moved_in_tested\n"
      "    points were held out of the alignment (something moved in at them)\n"
      "    (ll3d_accuracy_report --trace checks step_cov and twist_cov against the truth).\n");
}

int fail(const std::string& m) { return tools::fail("ll3d_align_bag", m); }

std::optional<Eigen::Isometry3d> lookup(const tf2::BufferCore& tf, const std::string& target,
                                        const std::string& source, const ros::Time& t) {
  try {
    return toEigen(tf.lookupTransform(target, source, t).transform);
  } catch (const tf2::TransformException&) {
    return std::nullopt;
  }
}

// VmRSS of this process [KiB] (0 when /proc is not readable).
long rssKiB() {
  std::ifstream status("/proc/self/status");
  std::string line;
  while (std::getline(status, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::atol(line.c_str() + 6);
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  std::string in, out, out_bag, topic = "/metaspin", params_file, trace_path;
  // Frames given on the command line win over the parameters file's (NodeSettings).
  std::optional<std::string> gravity_flag, odom_flag, grid_flag;
  bool quiet = false;
  long loops = 1, rss_every = 0;
  CoreParams params;
  std::vector<std::string> sets;
  tools::Args args(argc, argv, usage);
  while (args.more()) {
    const std::string a = args.next();
    auto next = [&args]() { return args.value(); };
    if (a == "--out")
      out = next();
    else if (a == "--topic")
      topic = next();
    else if (a == "--params")
      params_file = next();
    else if (a == "--set")
      sets.push_back(next());
    else if (a == "--gravity-frame")
      gravity_flag = next();
    else if (a == "--no-gravity")
      gravity_flag = std::string();
    else if (a == "--odom-frame")
      odom_flag = next();
    else if (a == "--out-bag")
      out_bag = next();
    else if (a == "--grid-frame")
      grid_flag = next();
    else if (a == "--quiet")
      quiet = true;
    else if (a == "--loop")
      loops = std::atol(next().c_str());
    else if (a == "--rss-every")
      rss_every = std::atol(next().c_str());
    else if (a == "--trace")
      trace_path = next();
    else if (a == "-h" || a == "--help") {
      usage();
      return 0;
    } else if (!a.empty() && a[0] != '-' && in.empty())
      in = a;
    else {
      usage();
      return 2;
    }
  }
  if (in.empty() || out.empty() || loops < 1 || rss_every < 0) {
    usage();
    return 2;
  }
  if (!params_file.empty()) {
    const std::string e = loadParamsFile(params_file, &params);
    if (!e.empty()) return fail(e);
  }
  for (const std::string& s : sets) {
    const auto eq = s.find('=');
    if (eq == std::string::npos) return fail("--set expects NAME=VALUE, got '" + s + "'");
    const std::string e = setParamText(&params, s.substr(0, eq), s.substr(eq + 1));
    if (!e.empty()) return fail(e);
  }
  if (gravity_flag) params.node.gravity_frame = *gravity_flag;
  if (odom_flag) params.node.odom_frame = *odom_flag;
  if (grid_flag) params.node.grid_frame = *grid_flag;
  if (const std::string e = validate(params); !e.empty()) return fail("invalid parameter: " + e);
  const std::string& gravity_frame = params.node.gravity_frame;
  const std::string& odom_frame = params.node.odom_frame;
  const std::string& grid_frame = params.node.grid_frame;

  rosbag::Bag bag;
  try {
    bag.open(in, rosbag::bagmode::Read);
  } catch (const std::exception& e) {
    return fail("cannot open bag '" + in + "': " + e.what() +
                " (a bag cut short may need `rosbag reindex " + in + "`)");
  }
  // The topic must exist and carry sensor_msgs/PointCloud2.
  rosbag::View all(bag);
  std::string topics;
  bool found = false;
  for (const rosbag::ConnectionInfo* c : all.getConnections()) {
    topics += " " + c->topic + " (" + c->datatype + ")";
    if (c->topic == topic) {
      if (c->datatype != "sensor_msgs/PointCloud2")
        return fail("topic '" + topic + "' carries " + c->datatype +
                    ", not sensor_msgs/PointCloud2");
      found = true;
    }
  }
  if (!found) return fail("topic '" + topic + "' is not in '" + in + "'; it has:" + topics);

  // All tf of the bag in one buffer (the bag's duration + margin of history).
  const double duration = (all.getEndTime() - all.getBeginTime()).toSec();
  tf2::BufferCore tf(ros::Duration(std::max(10.0, duration + 10.0)));
  std::size_t tf_msgs = 0;
  try {
    for (const rosbag::MessageInstance& m :
         rosbag::View(bag, rosbag::TopicQuery(std::vector<std::string>{"/tf", "/tf_static"}))) {
      const auto msg = m.instantiate<tf2_msgs::TFMessage>();
      if (!msg) continue;
      for (const auto& t : msg->transforms) {
        tf.setTransform(t, "bag", m.getTopic() == "/tf_static");
      }
      ++tf_msgs;
    }
  } catch (const std::exception& e) {
    return fail(tools::bagReadError(in, e) + " (reading its tf)");
  }

  // Every output under a temporary name until the run has succeeded (tools::AtomicOutput).
  tools::AtomicOutput traj_file(out);
  std::ofstream traj(traj_file.temp());
  if (!traj) return fail("cannot write '" + out + "'");
  traj << "# stamp tx ty tz qx qy qz qw   (grid_from_cloud by ll3d_align_bag from " << in << ")\n";
  traj.precision(9);
  rosbag::Bag obag;
  std::optional<tools::AtomicOutput> obag_file;
  if (!out_bag.empty()) {
    obag_file.emplace(out_bag);
    try {
      obag.open(obag_file->temp(), rosbag::bagmode::Write);
    } catch (const std::exception& e) {
      return fail("cannot write bag '" + out_bag + "': " + e.what());
    }
  }

  std::ofstream trace;
  std::optional<tools::AtomicOutput> trace_file;
  if (!trace_path.empty()) {
    trace_file.emplace(trace_path);
    trace.open(trace_file->temp());
    if (!trace) return fail("cannot write '" + trace_path + "'");
    trace
        << "stamp,status,skip,wide,hypotheses,mahalanobis2,inlier_fraction,residual_rms,"
           "iterations,position_sigma,rotation_sigma_deg,v_x,v_y,v_z,w_z,weak,gravity_refused,"
           "hint_refused,reset,icp_tx,icp_ty,icp_tz,icp_qx,icp_qy,icp_qz,icp_qw,H,step_cov,S,twist,"
           "twist_cov,gravity_sigma,process_ms,align_ms,insert_ms,free_space_ms,refresh_ms,moved_"
           "in,moved_in_tested,message\n";
    trace.precision(9);
  }
  rosbag::View clouds(bag, rosbag::TopicQuery(topic));
  const std::size_t total = clouds.size() * static_cast<std::size_t>(loops);
  Session session(params);
  PointVector points;
  std::vector<float> times;
  std::vector<double> ms, convert_ms;
  std::size_t done = 0, no_gravity = 0, time_errors = 0;
  const auto t_start = Clock::now();
  try {
    for (long pass = 0; pass < loops; ++pass) {
      // --loop: this pass's stamps are shifted; tf is looked up at the bag's own stamps.
      const ros::Duration shift(static_cast<double>(pass) * (duration + 2.0));
      if (pass > 0 && session.tracker().started()) {
        // The vehicle jumps back to the bag's start: no motion a prediction could bridge.
        session.reset();
        if (!quiet) std::fprintf(stderr, "\nll3d_align_bag: pass %ld: grid reset\n", pass + 1);
      }
      for (const rosbag::MessageInstance& m : clouds) {
        const auto cloud = m.instantiate<sensor_msgs::PointCloud2>();
        ++done;
        if (rss_every > 0 && done % static_cast<std::size_t>(rss_every) == 0) {
          std::fprintf(stderr, "rss %zu %ld\n", done, rssKiB());
        }
        if (!cloud) continue;
        // As the nodelet does (AlignerRos::processCloud): the points, their times, the gravity
        // reference and the odometry pose at the stamp, then one session step.
        std::size_t skipped = 0;
        SweepInput in;
        const auto t_convert = Clock::now();
        in.refused = readPointCloud2(*cloud, &points, &skipped);
        in.points = &points;
        const ros::Time bag_stamp = cloud->header.stamp;
        const ros::Time stamp = bag_stamp + shift;
        in.stamp = stamp.toSec();
        in.frame = cloud->header.frame_id;
        std::string time_source, time_problem;
        if (in.refused.empty()) {
          sweepTimes(*cloud, points, params.node, &times, &time_source, &time_problem);
          if (!time_problem.empty()) ++time_errors;
          convert_ms.push_back(
              std::chrono::duration<double, std::milli>(Clock::now() - t_convert).count());
          in.times = &times;
          if (!gravity_frame.empty()) {
            if (const auto T = lookup(tf, gravity_frame, cloud->header.frame_id, bag_stamp)) {
              in.gravity_up = T->linear().transpose() * Eigen::Vector3d::UnitZ();  // eq. 9
            } else {
              ++no_gravity;
            }
          }
          if (!odom_frame.empty()) {
            in.odom_pose = lookup(tf, odom_frame, cloud->header.frame_id, bag_stamp);
          }
        }
        const auto t0 = Clock::now();
        const SessionResult res = session.process(in);
        if (res.outcome == SessionResult::Outcome::kRefused) {
          std::fprintf(stderr, "\nll3d_align_bag: message %zu rejected: %s\n", done,
                       res.message.c_str());
          continue;
        }
        const double sweep_ms =
            std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
        ms.push_back(sweep_ms);
        const SweepResult& r = res.sweep;
        if (r.reset && !quiet) std::fprintf(stderr, "\nll3d_align_bag: %s\n", r.message.c_str());
        if (trace.is_open()) {
          std::string msg = r.message;
          std::replace(msg.begin(), msg.end(), ',', ';');
          const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> ps(
              r.pose_covariance.bottomRightCorner<3, 3>()),
              rs(r.pose_covariance.topLeftCorner<3, 3>());
          trace << tools::stampText(stamp.sec, stamp.nsec) << ',' << static_cast<int>(r.status)
                << ',' << static_cast<int>(r.skip) << ',' << r.wide_search << ',' << r.hypotheses
                << ',' << r.mahalanobis2 << ',' << r.alignment.inlier_fraction << ','
                << r.alignment.residual_rms << ',' << r.alignment.iterations << ','
                << std::sqrt(std::max(0.0, ps.eigenvalues().maxCoeff())) << ','
                << std::sqrt(std::max(0.0, rs.eigenvalues().maxCoeff())) * 180.0 / M_PI << ','
                << r.twist(3) << ',' << r.twist(4) << ',' << r.twist(5) << ',' << r.twist(2) << ','
                << r.weak_directions.size() << ',' << r.gravity_refused << ',' << r.hint_refused
                << ',' << r.reset << ',';
          const Eigen::Isometry3d& A = r.alignment.grid_from_cloud;
          const Eigen::Quaterniond qa(A.linear());
          trace << A.translation().x() << ',' << A.translation().y() << ',' << A.translation().z()
                << ',' << qa.x() << ',' << qa.y() << ',' << qa.z() << ',' << qa.w() << ',';
          for (int i = 0; i < 6; ++i)
            for (int j = i; j < 6; ++j)
              trace << (i + j ? " " : "") << r.alignment.information(i, j);
          trace << ',';
          for (int i = 0; i < 6; ++i)
            for (int j = i; j < 6; ++j) trace << (i + j ? " " : "") << r.step_covariance(i, j);
          trace << ',';
          for (int i = 0; i < 6; ++i)
            for (int j = i; j < 6; ++j)
              trace << (i + j ? " " : "") << r.alignment.residual_scatter(i, j);
          trace << ',';
          for (int i = 0; i < 6; ++i) trace << (i ? " " : "") << r.twist(i);
          trace << ',';
          for (int i = 0; i < 6; ++i)
            for (int j = i; j < 6; ++j) trace << (i + j ? " " : "") << r.twist_covariance(i, j);
          // The grid's stats are the last insert's: this sweep's only when it inserted.
          const VoxelGrid::InsertStats none;
          const VoxelGrid::InsertStats& ins =
              r.inserted > 0 ? session.tracker().grid().lastInsertStats() : none;
          trace << ',' << r.gravity_sigma << ',' << sweep_ms << ','
                << 1e3 * (r.alignment.association_seconds + r.alignment.solve_seconds) << ','
                << 1e3 * (ins.insert_seconds + ins.refresh_seconds) << ','
                << 1e3 * ins.free_space_seconds << ',' << 1e3 * ins.refresh_seconds << ','
                << r.moved_in << ',' << r.moved_in_tested << ',' << msg << '\n';
        }
        if (!res.publish) continue;
        const Eigen::Isometry3d& T = r.grid_from_cloud;
        const Eigen::Quaterniond q(T.linear());
        traj << tools::stampText(stamp.sec, stamp.nsec) << ' ' << T.translation().x() << ' '
             << T.translation().y() << ' ' << T.translation().z() << ' ' << q.x() << ' ' << q.y()
             << ' ' << q.z() << ' ' << q.w() << '\n';
        if (obag.isOpen()) {
          tf2_msgs::TFMessage tfm;
          geometry_msgs::TransformStamped ts;
          ts.header.stamp = stamp;
          ts.header.frame_id = grid_frame;
          ts.child_frame_id = cloud->header.frame_id;
          ts.transform = toTransformMsg(T);
          tfm.transforms.push_back(ts);
          obag.write("/tf", stamp, tfm);
          sensor_msgs::PointCloud2 aligned;
          std_msgs::Header h = cloud->header;
          h.frame_id = grid_frame;
          writePointCloud2(res.deskewed ? session.tracker().deskewedPoints() : points, T, h,
                           &aligned);
          obag.write("/aligned_cloud", stamp, aligned);
        }
        // A bar on a terminal; a line every 10 % in a log.
        const bool tty = isatty(fileno(stderr)) != 0;
        const std::size_t every = tty ? 5 : std::max<std::size_t>(1, total / 10);
        if (!quiet && (done % every == 0 || done == total)) {
          const double el = std::chrono::duration<double>(Clock::now() - t_start).count();
          const int bar = static_cast<int>(30.0 * done / std::max<std::size_t>(1, total));
          std::fprintf(stderr,
                       tty ? "\r[%-30s] %zu/%zu sweeps  %.1f sweeps/s  rejected %llu"
                           : "[%-30s] %zu/%zu sweeps  %.1f sweeps/s  rejected %llu\n",
                       std::string(bar, '#').c_str(), done, total, done / std::max(1e-9, el),
                       static_cast<unsigned long long>(session.counters().predicted));
        }
      }
    }
  } catch (const std::exception& e) {  // a truncated or corrupted bag
    if (obag.isOpen()) obag.close();
    return fail(tools::bagReadError(in, e) + " after " + std::to_string(done) + " sweeps");
  }
  if (obag.isOpen()) obag.close();
  traj.close();
  if (!traj) return fail("writing '" + out + "' failed");
  if (trace.is_open()) {
    trace.close();
    if (!trace) return fail("writing '" + trace_path + "' failed");
  }
  for (tools::AtomicOutput* f :
       {&traj_file, obag_file ? &*obag_file : nullptr, trace_file ? &*trace_file : nullptr}) {
    if (f == nullptr) continue;
    if (const std::string e = f->commit(); !e.empty()) return fail(e);
  }
  std::sort(ms.begin(), ms.end());
  std::sort(convert_ms.begin(), convert_ms.end());
  // The value at percent `pct` of a sorted sample (0 when it is empty; 100: the largest).
  const auto at = [](const std::vector<double>& v, std::size_t pct) {
    return v.empty() ? 0.0 : v[std::min(v.size() - 1, v.size() * pct / 100)];
  };
  const double el = std::chrono::duration<double>(Clock::now() - t_start).count();
  std::fprintf(
      stderr,
      "\nll3d_align_bag: %zu sweeps in %.1f s (%.1f sweeps/s); per sweep median %.2f ms, "
      "p95 %.2f ms, p99 %.2f ms, max %.2f ms (the message's points and times read: median %.2f "
      "ms more); aligned %llu, rejected by the quality gate %llu, "
      "messages rejected %llu, "
      "without gravity %zu, grid resets %llu, start hypotheses switched %llu, skipped %llu, "
      "deskewed %llu, time fields refused %zu, with points not aligned (moved in) %llu, turns "
      "ended in weak yaw %llu, turns begun past the process noise %llu; %zu tf messages -> %s\n",
      done, el, done / std::max(1e-9, el), at(ms, 50), at(ms, 95), at(ms, 99), at(ms, 100),
      at(convert_ms, 50), static_cast<unsigned long long>(session.counters().aligned),
      static_cast<unsigned long long>(session.counters().predicted),
      static_cast<unsigned long long>(session.counters().refused), no_gravity,
      static_cast<unsigned long long>(session.counters().resets),
      static_cast<unsigned long long>(session.counters().hypothesis_switches),
      static_cast<unsigned long long>(session.counters().skipped),
      static_cast<unsigned long long>(session.counters().deskewed), time_errors,
      static_cast<unsigned long long>(session.counters().with_moved_in),
      static_cast<unsigned long long>(session.counters().turns_ended),
      static_cast<unsigned long long>(session.counters().turns_changed), tf_msgs, out.c_str());
  return 0;
}
