// Times the per-sweep pipeline (Tracker: align + insert) on the real KITTI scans and on a
// synthetic HDL-64-like drive. Prints figures; asserts nothing.
// Usage: ll3d_bench_core [--repeats N] [--sweeps N] [--<param> value ...] (any core parameter
// of config/aligner.yaml)
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <map>
#include <random>
#include <string>
#include <vector>

#include "ll3d_aligner/core/deskew.hpp"
#include "ll3d_aligner/core/params.hpp"
#include "ll3d_aligner/core/range_image.hpp"
#include "ll3d_aligner/core/tracker.hpp"
#include "ll3d_aligner/io/kitti_bin.hpp"
#include "ll3d_aligner/sim/drive.hpp"

using namespace ll3d_aligner;
using Clock = std::chrono::steady_clock;

namespace {

using Config = CoreParams;

struct Sample {
  double total_ms = 0, assoc_ms = 0, solve_ms = 0, insert_ms = 0, refresh_ms = 0;
  int iterations = 0;
  std::size_t points = 0, align_points = 0, lookups = 0;
  double inliers = 0;
  bool accepted = false;
  double err_t = -1.0, err_r_deg = -1.0;  // against the truth, when known
  std::size_t index = 0;                  // the sweep's index in its sequence
};

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[static_cast<std::size_t>(q * static_cast<double>(v.size() - 1) + 0.5)];
}

// Runs the sweeps through a fresh Tracker `repeats` times. The first sweep of each repeat starts
// the grid and is not timed. `truth` (world_from_cloud) gives errors in the frame of the first.
std::vector<Sample> runSequence(const std::vector<PointVector>& sweeps, int repeats,
                                const Config& cfg,
                                const std::vector<Eigen::Isometry3d>* truth = nullptr) {
  std::vector<Sample> out;
  if (sweeps.size() < 2) return out;  // nothing to align
  for (int rep = 0; rep < repeats; ++rep) {
    Tracker tracker(cfg.grid, cfg.aligner, cfg.tracker);
    tracker.process(sweeps[0], 0.0);
    for (std::size_t k = 1; k < sweeps.size(); ++k) {
      const auto t0 = Clock::now();
      const SweepResult r = tracker.process(sweeps[k], 0.1 * static_cast<double>(k));
      Sample s;
      s.total_ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
      const AlignResult& a = r.alignment;
      const auto& st = tracker.grid().lastInsertStats();
      s.assoc_ms = 1e3 * a.association_seconds;
      s.solve_ms = 1e3 * a.solve_seconds;
      s.insert_ms = r.inserted > 0 ? 1e3 * st.insert_seconds : 0.0;
      s.refresh_ms = r.inserted > 0 ? 1e3 * st.refresh_seconds : 0.0;
      s.iterations = a.iterations;
      s.lookups = a.lookups;
      s.points = sweeps[k].size();
      s.align_points = a.num_points;
      s.inliers = a.inlier_fraction;
      s.accepted = r.status == SweepResult::Status::kAligned;
      s.index = k;
      if (truth != nullptr) {
        const Eigen::Isometry3d expected = (*truth)[0].inverse() * (*truth)[k];
        const Eigen::Isometry3d e = expected.inverse() * r.grid_from_cloud;
        s.err_t = e.translation().norm();
        s.err_r_deg = Eigen::AngleAxisd(e.linear()).angle() * 180.0 / M_PI;
      }
      out.push_back(s);
    }
  }
  return out;
}

void report(const char* label, const std::vector<Sample>& s) {
  if (s.empty()) {
    std::printf("%s: no timed sweeps\n", label);
    return;
  }
  std::vector<double> total, assoc, solve, ins, refr, iters, nspi, inl, et, er, lookups;
  double pts = 0;
  int rejected = 0;
  for (const Sample& x : s) {
    total.push_back(x.total_ms);
    assoc.push_back(x.assoc_ms);
    solve.push_back(x.solve_ms);
    ins.push_back(x.insert_ms);
    refr.push_back(x.refresh_ms);
    iters.push_back(x.iterations);
    inl.push_back(x.inliers);
    lookups.push_back(static_cast<double>(x.lookups));
    nspi.push_back(1e6 * x.assoc_ms / static_cast<double>(std::max<std::size_t>(1, x.lookups)));
    pts += static_cast<double>(x.points);
    rejected += x.accepted ? 0 : 1;
    if (x.err_t >= 0.0) {
      et.push_back(x.err_t);
      er.push_back(x.err_r_deg);
    }
  }
  std::printf("%s: %zu timed sweeps, %.0f points/sweep, %zu used for alignment, %d rejected\n",
              label, s.size(), pts / static_cast<double>(s.size()),
              s.empty() ? 0 : s[0].align_points, rejected);
  std::printf("  align+insert ms   median %7.2f   p95 %7.2f\n", percentile(total, 0.5),
              percentile(total, 0.95));
  std::printf(
      "  split, median ms  association %.2f  solve %.3f  insert %.2f  surfel refresh %.2f\n",
      percentile(assoc, 0.5), percentile(solve, 0.5), percentile(ins, 0.5), percentile(refr, 0.5));
  std::printf(
      "  iterations        median %.0f  p95 %.0f;  voxel lookups/sweep median %.0f  p95 %.0f;  "
      "association ns/lookup median %.1f\n",
      percentile(iters, 0.5), percentile(iters, 0.95), percentile(lookups, 0.5),
      percentile(lookups, 0.95), percentile(nspi, 0.5));
  std::printf("  |I|/N             median %.3f\n", percentile(inl, 0.5));
  // A short sequence's median is its start's: the second sweep searches widely (the motion is
  // unknown) and the next few as widely as the motion is still uncertain.
  std::map<std::size_t, std::vector<double>> by_index, iters_by_index;
  for (const Sample& x : s) {
    by_index[x.index].push_back(x.total_ms);
    iters_by_index[x.index].push_back(x.iterations);
  }
  if (by_index.size() <= 8) {
    std::printf("  by sweep, median ms (iterations)");
    for (const auto& [k, v] : by_index)
      std::printf("  %zu: %.2f (%.0f)", k, percentile(v, 0.5), percentile(iters_by_index[k], 0.5));
    std::printf("\n");
  }
  if (!et.empty()) {
    std::printf(
        "  error vs truth    translation median %.4f m, max %.4f m; rotation median %.4f deg, max "
        "%.4f deg\n",
        percentile(et, 0.5), percentile(et, 1.0), percentile(er, 0.5), percentile(er, 1.0));
  }
}

}  // namespace

// The built-in sample drive through the Tracker with the gravity reference, sweeps cast on the fly.
void runDrive(int n, const Config& cfg, bool open_stretch, bool hint) {
  sim::DriveParams dp;
  dp.sweeps = n;
  dp.open_stretch = open_stretch;
  const sim::Drive d = sim::makeDrive(dp);
  Tracker tracker(cfg.grid, cfg.aligner, cfg.tracker);
  std::vector<double> ms, iters, rms, assoc, ins, refr, refreshed, lookups;
  double max_z = 0.0, max_tilt = 0.0, final_t = 0.0;
  int rejected = 0;
  Eigen::Isometry3d world_from_grid = Eigen::Isometry3d::Identity();
  Eigen::Isometry3d prev_est = Eigen::Isometry3d::Identity();
  for (int k = 0; k < n; ++k) {
    const PointVector pts = sim::sweepPoints(sim::simulateSweep(
        d.scene, d.world_from_sensor[k], dp.lidar, 1000 + static_cast<unsigned>(k)));
    const Eigen::Vector3d up = d.reported[k].linear().transpose() * Eigen::Vector3d::UnitZ();
    const auto t0 = Clock::now();
    std::optional<Eigen::Isometry3d> motion;
    if (hint && k > 0) motion = d.reported[k - 1].inverse() * d.reported[k];
    const SweepResult r = tracker.process(pts, d.stamps[k], up, motion);
    ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
    iters.push_back(r.alignment.iterations);
    if (r.inserted > 0 && k > 0) {
      const auto& st = tracker.grid().lastInsertStats();
      ins.push_back(1e3 * st.insert_seconds);
      refr.push_back(1e3 * st.refresh_seconds);
      refreshed.push_back(static_cast<double>(st.refreshed));
      assoc.push_back(1e3 * r.alignment.association_seconds);
      lookups.push_back(static_cast<double>(r.alignment.lookups));
    }
    if (k > 0) rms.push_back(r.alignment.residual_rms);
    if (k == 0) world_from_grid = d.world_from_sensor[0] * r.grid_from_cloud.inverse();
    if (r.status == SweepResult::Status::kRejected) ++rejected;
    if (std::getenv("LL3D_VERBOSE") != nullptr && r.status != SweepResult::Status::kAligned) {
      std::printf("  sweep %d: status %d: %s\n", k, static_cast<int>(r.status), r.message.c_str());
    }
    const Eigen::Isometry3d est = world_from_grid * r.grid_from_cloud;
    const Eigen::Isometry3d& gt = d.world_from_sensor[k];
    if (std::getenv("LL3D_TRACE") != nullptr && k > 0) {
      // Per sweep: the step's length against the truth's, the prediction's, the degenerate
      // directions kept at the prediction, the iterations.
      const double step = (r.grid_from_cloud.translation() - prev_est.translation()).norm();
      const double step_gt = (gt.translation() - d.world_from_sensor[k - 1].translation()).norm();
      const double step_pred = (r.prediction.translation() - prev_est.translation()).norm();
      std::printf(
          "  trace %3d: step %.3f m, truth %.3f m, prediction %.3f m; %zu degenerate; %d it; "
          "|I|/N %.2f; error %.3f m\n",
          k, step, step_gt, step_pred, r.weak_directions.size(), r.alignment.iterations,
          r.alignment.inlier_fraction, (est.translation() - gt.translation()).norm());
      // H/N's eigenvalues (increasing) and its two weakest directions, ξ = (ω·L, τ).
      const Eigen::SelfAdjointEigenSolver<Matrix6d> es(r.alignment.information);
      const Eigen::IOFormat f(3, Eigen::DontAlignCols, " ", " ");
      std::cout << "    H/N eigenvalues " << es.eigenvalues().transpose().format(f) << "; weakest "
                << es.eigenvectors().col(0).transpose().format(f) << "; next "
                << es.eigenvectors().col(1).transpose().format(f) << "\n";
    }
    prev_est = r.grid_from_cloud;
    max_z = std::max(max_z, std::abs(est.translation().z() - gt.translation().z()));
    const Eigen::Vector3d up_est = est.linear().transpose() * Eigen::Vector3d::UnitZ();
    const Eigen::Vector3d up_gt = gt.linear().transpose() * Eigen::Vector3d::UnitZ();
    max_tilt = std::max(max_tilt, std::acos(std::min(1.0, up_est.dot(up_gt))) * 180.0 / M_PI);
    final_t = (est.translation() - gt.translation()).norm();
  }
  std::printf("sample drive (%d sweeps, %.0f m, pitch_roll_weight %.1f, %s): %d rejected\n", n,
              d.length, cfg.aligner.pitch_roll_weight,
              hint ? "INS delta as motion hint" : "constant velocity", rejected);
  std::printf(
      "  split, median ms  association %.2f  insert %.2f  surfel refresh %.2f (%.0f voxels); "
      "voxel lookups %.0f\n",
      percentile(assoc, 0.5), percentile(ins, 0.5), percentile(refr, 0.5),
      percentile(refreshed, 0.5), percentile(lookups, 0.5));
  std::printf("  align+insert ms   median %7.2f   p95 %7.2f;  iterations median %.0f p95 %.0f\n",
              percentile(ms, 0.5), percentile(ms, 0.95), percentile(iters, 0.5),
              percentile(iters, 0.95));
  std::printf(
      "  final position error %.3f m (%.2f %% of distance), max z error %.3f m, max tilt error "
      "%.3f deg\n",
      final_t, 100.0 * final_t / d.length, max_z, max_tilt);
}

// ms per sweep against the number of points: the structured street cast at finer azimuth steps
// (all points used for alignment, and the default subset).
void runScaling(const Config& cfg) {
  const sim::Scene scene = sim::makeStructuredScene(1);
  std::printf("scaling (synthetic street, 10 sweeps at 1 m, medians):\n");
  for (double az : {0.68, 0.34, 0.17, 0.085}) {
    sim::LidarModel lm;
    lm.azimuth_step_deg = az;
    std::vector<PointVector> sweeps;
    for (int k = 0; k < 11; ++k) {
      Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
      T.translation() = Eigen::Vector3d(-5.0 + k, 0.0, 1.8);
      sweeps.push_back(
          sim::sweepPoints(sim::simulateSweep(scene, T, lm, 7 + static_cast<unsigned>(k))));
    }
    for (int all : {0, 1}) {
      Config c = cfg;
      if (all) c.aligner.max_alignment_points = 0;
      std::vector<double> ms, ins;
      for (const Sample& x : runSequence(sweeps, 2, c)) {
        ms.push_back(x.total_ms);
        ins.push_back(x.insert_ms + x.refresh_ms);
      }
      std::printf(
          "  %7zu points, alignment on %-7s: align+insert %7.2f ms (insert+refresh %5.2f ms)\n",
          sweeps[1].size(), all ? "all" : "subset", percentile(ms, 0.5), percentile(ins, 0.5));
    }
  }
}

// Association alone: the grid of KITTI sweep 0, then many passes of sweep 1's subset at a fixed
// pose (Aligner::cost), in rounds; the median round gives ns per point per pass.
void runMicro(const std::vector<PointVector>& kitti, const Config& cfg) {
  VoxelGrid grid(cfg.grid);
  grid.insert(kitti[0], Eigen::Isometry3d::Identity());
  Aligner aligner(cfg.aligner);
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation().x() = 0.68;
  const AlignResult r = aligner.align(grid, kitti[1], T);  // also selects the subset
  std::vector<double> ns;
  double sink = 0.0;
  for (int round = 0; round < 15; ++round) {
    const auto t0 = Clock::now();
    for (int k = 0; k < 50; ++k) sink += aligner.cost(grid, r.grid_from_cloud);
    ns.push_back(std::chrono::duration<double, std::nano>(Clock::now() - t0).count() /
                 (50.0 * static_cast<double>(r.num_points)));
  }
  std::printf(
      "association micro (KITTI, %zu points a pass, 15 rounds of 50 passes): median %.2f ns "
      "per point per pass, min %.2f (checksum %.3g)\n",
      r.num_points, percentile(ns, 0.5), percentile(ns, 0.0), sink);

  // Insert: the last KITTI sweep into copies of a grid built from the others (the copy is not
  // timed), so that every round does the same work on a warm map.
  VoxelGrid base(cfg.grid);
  for (std::size_t k = 0; k + 1 < kitti.size(); ++k)
    base.insert(kitti[k], Eigen::Isometry3d::Identity());
  std::vector<double> ins, free_space, refr;
  std::size_t refreshed = 0;
  for (int round = 0; round < 15; ++round) {
    VoxelGrid g = base;
    g.insert(kitti.back(), Eigen::Isometry3d::Identity());
    const VoxelGrid::InsertStats& st = g.lastInsertStats();
    ins.push_back(1e9 * (st.insert_seconds - st.free_space_seconds) /
                  static_cast<double>(kitti.back().size()));
    free_space.push_back(1e3 * st.free_space_seconds);
    refr.push_back(1e3 * st.refresh_seconds);
    refreshed = st.refreshed;
  }
  std::printf(
      "insert micro (KITTI, %zu points into a 5-sweep map, 15 rounds): moments median %.2f ns per "
      "point, min %.2f; free-space check median %.3f ms, min %.3f; surfel refresh median %.3f ms, "
      "min %.3f (%zu voxels)\n",
      kitti.back().size(), percentile(ins, 0.5), percentile(ins, 0.0), percentile(free_space, 0.5),
      percentile(free_space, 0.0), percentile(refr, 0.5), percentile(refr, 0.0), refreshed);

  // The free-space check's view of a sweep (RangeImage::build, four points at a time under SSE2)
  // against its one-at-a-time form, in alternated rounds.
  {
    RangeImage image;
    std::vector<double> simd_us, portable_us;
    for (int round = 0; round < 31; ++round) {
      auto t0 = Clock::now();
      image.build(kitti.back());
      simd_us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
      t0 = Clock::now();
      image.buildPortable(kitti.back());
      portable_us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
    }
    std::printf(
        "range image micro (KITTI, %zu points, 31 alternated rounds): build median %.0f us, one "
        "point at a time median %.0f us, ratio %.2f\n",
        kitti.back().size(), percentile(simd_us, 0.5), percentile(portable_us, 0.5),
        percentile(simd_us, 0.5) / percentile(portable_us, 0.5));
  }

  // The alignment sample (Aligner::sampleOf) of a KITTI sweep: the plain stride and sample_cube
  // 0.35 m, each at factor 1 (the alignment's) and 2 (the moved-in test's), in alternated rounds.
  {
    AlignerParams cube_params = cfg.aligner;
    cube_params.sample_cube = 0.35;
    const Aligner plain(cfg.aligner), cube(cube_params);
    PointVector out;
    for (const std::size_t factor : {std::size_t{1}, std::size_t{2}}) {
      std::vector<double> plain_us, cube_us;
      std::size_t plain_n = 0, cube_n = 0;
      for (int round = 0; round < 31; ++round) {
        auto t0 = Clock::now();
        plain.sampleOf(kitti.back(), factor, &out);
        plain_us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
        plain_n = out.size();
        t0 = Clock::now();
        cube.sampleOf(kitti.back(), factor, &out);
        cube_us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
        cube_n = out.size();
      }
      std::printf(
          "sample micro (KITTI, %zu points, factor %zu, 31 alternated rounds): plain stride "
          "median %.0f us (%zu points), sample_cube 0.35 m median %.0f us (%zu points), ratio "
          "%.1f\n",
          kitti.back().size(), factor, percentile(plain_us, 0.5), plain_n, percentile(cube_us, 0.5),
          cube_n, percentile(cube_us, 0.5) / percentile(plain_us, 0.5));
    }
  }

  // Deskew (issue 13's budget: 1 ms a 120k-point sweep, one thread): a KITTI sweep with times
  // from its azimuths, moved under a 10 m/s, 0.3 rad/s twist, binned (default) and exact. One
  // round = one pass over the points (what each re-deskew costs); a fresh copy each round (the
  // copy is not timed).
  std::vector<float> times;
  timesFromAzimuth(kitti.back(), 0.1, SpinDirection::kClockwise, &times);
  Vector6d twist;
  twist << 0.0, 0.0, 0.3, 10.0, 0.0, 0.0;
  for (const bool exact : {false, true}) {
    DeskewOptions opt;
    if (exact) opt.time_quantum = 0.0;
    std::vector<double> ms;
    DeskewStats st;
    for (int round = 0; round < 31; ++round) {
      PointVector pts = kitti.back();
      const auto t0 = Clock::now();
      deskew(&pts, times, twist, opt, &st);
      ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
    }
    std::printf(
        "deskew micro (KITTI, %zu points, %s, 31 rounds): median %.3f ms, min %.3f ms (%zu "
        "transforms)\n",
        kitti.back().size(), exact ? "exact per time" : "50 us bins", percentile(ms, 0.5),
        percentile(ms, 0.0), st.transforms);
  }
}

double rssMiB() {
  std::FILE* f = std::fopen("/proc/self/status", "r");
  if (f == nullptr) return 0.0;
  char line[256];
  double kb = 0.0;
  while (std::fgets(line, sizeof(line), f) != nullptr)
    if (std::sscanf(line, "VmRSS: %lf kB", &kb) == 1) break;
  std::fclose(f);
  return kb / 1024.0;
}

// RSS over a long drive (a procedural street of facades and poles, 1 m per sweep, a sparse
// 32-beam sensor to keep the run short): the bounded volume keeps memory flat.
void runMemory(int metres, const Config& cfg) {
  sim::Scene scene;
  scene.setFlatGround(0.0);
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (double x = -60.0; x < metres + 60.0; x += 12.0 + 8.0 * u(rng)) {
    scene.addBox(
        {{x, 12.0 + 3.0 * u(rng), 5.0}, {4.0 + 2.0 * u(rng), 2.0, 5.0 + 3.0 * u(rng)}, 0.0});
    scene.addBox({{x + 5.0, -12.0 - 3.0 * u(rng), 5.0}, {4.0 + 2.0 * u(rng), 2.0, 5.0}, 0.0});
    scene.addCylinder({{x + 3.0, 7.0}, 0.15, 0.0, 6.0});
  }
  scene.buildIndex(8.0);
  sim::LidarModel lm;
  lm.beams = 32;
  lm.azimuth_step_deg = 0.4;
  Tracker tracker(cfg.grid, cfg.aligner, cfg.tracker);
  std::printf("memory over distance (RSS of this process; grid memoryBytes):\n");
  const double rss0 = rssMiB();
  for (int k = 0; k <= metres; ++k) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(k, 0.0, 1.8);
    const PointVector pts =
        sim::sweepPoints(sim::simulateSweep(scene, T, lm, static_cast<unsigned>(k)));
    const SweepResult r = tracker.process(pts, 0.1 * k);
    if (k == 500 || k == 1000 || k == 2000 || k == metres) {
      const Eigen::Vector3d e =
          r.grid_from_cloud.translation() - (T.translation() - Eigen::Vector3d(0, 0, 1.8));
      std::printf(
          "  after %5d m: RSS %7.1f MiB (start %.1f), grid %6.1f MiB, %zu voxels, drift %.3f m\n",
          k, rssMiB(), rss0, tracker.grid().memoryBytes() / 1048576.0, tracker.grid().numVoxels(),
          e.norm());
    }
  }
}

int main(int argc, char** argv) {
  int repeats = 3, n_sim = 30, n_drive = 0, memory = 0;
  bool scaling = false, micro = false;
  bool open_stretch = true, hint = false;
  Config cfg;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = std::string(argv[i]).substr(2);
    const double v = std::atof(argv[i + 1]);
    if (k == "repeats") {
      repeats = static_cast<int>(v);
    } else if (k == "sweeps") {
      n_sim = static_cast<int>(v);
    } else if (k == "micro") {
      micro = v != 0.0;
    } else if (k == "scaling") {
      scaling = v != 0.0;
    } else if (k == "memory") {
      memory = static_cast<int>(v);
    } else if (k == "hint") {
      hint = v != 0.0;
    } else if (k == "open_stretch") {
      open_stretch = v != 0.0;
    } else if (k == "drive") {
      n_drive = static_cast<int>(v);
    } else if (const std::string err = setParamText(&cfg, k, argv[i + 1]); !err.empty()) {
      std::fprintf(stderr, "%s\n", err.c_str());
      return 2;
    }
  }
  std::printf(
      "ll3d_bench_core: %d thread(s); voxel %.2f m, max_alignment_points %d, max_iterations %d, "
      "gate %.2f m, accelerate %d\n",
      cfg.aligner.threads, cfg.grid.voxel_size, cfg.aligner.max_alignment_points,
      cfg.aligner.max_iterations, cfg.aligner.gate_distance, cfg.aligner.accelerate ? 1 : 0);

  std::vector<PointVector> kitti(6);
  bool have_kitti = true;
  for (int i = 0; i < 6 && have_kitti; ++i) {
    char name[64];
    std::snprintf(name, sizeof(name), "/kitti_00_scans/%06d.bin", i);
    const std::string err = io::readKittiBin(io::sharedDataDir() + name, &kitti[i]);
    if (!err.empty()) {
      std::printf("KITTI scans not available: %s\n", err.c_str());
      have_kitti = false;
    }
  }
  if (scaling) {
    runScaling(cfg);
    return 0;
  }
  if (memory > 0) {
    runMemory(memory, cfg);
    return 0;
  }
  if (n_drive > 0) {
    runDrive(n_drive, cfg, open_stretch, hint);
    return 0;
  }
  if (micro && have_kitti) {
    runMicro(kitti, cfg);
    return 0;
  }
  if (have_kitti) report("KITTI 00 (real HDL-64E, 6 sweeps)", runSequence(kitti, repeats, cfg));

  // Synthetic drive: ~10 m/s at 10 Hz down the structured street with a slow turn.
  const sim::Scene scene = sim::makeStructuredScene(1);
  const sim::LidarModel lm;
  std::vector<PointVector> sweeps;
  std::vector<Eigen::Isometry3d> truth;
  for (int k = 0; k < n_sim; ++k) {
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.translation() = Eigen::Vector3d(-15.0 + 1.0 * k, 0.002 * k * k, 1.8);
    T.linear() = Eigen::AngleAxisd(0.004 * k, Eigen::Vector3d::UnitZ()).toRotationMatrix();
    truth.push_back(T);
    sweeps.push_back(
        sim::sweepPoints(sim::simulateSweep(scene, T, lm, 100 + static_cast<unsigned>(k))));
  }
  report("synthetic HDL-64 street", runSequence(sweeps, repeats, cfg, &truth));
  return 0;
}
