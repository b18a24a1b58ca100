// Times align + insert per sweep on the real KITTI scans and on a synthetic HDL-64-like drive.
// Prints figures; asserts nothing. Usage: ll3d_bench_core [--repeats N] [--sweeps N]
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "ll3d_aligner/core/aligner.hpp"
#include "ll3d_aligner/io/kitti_bin.hpp"
#include "ll3d_aligner/sim/scene.hpp"

using namespace ll3d_aligner;
using Clock = std::chrono::steady_clock;

namespace {

struct Sample {
  double total_ms, assoc_ms, solve_ms, insert_ms, refresh_ms;
  int iterations;
  std::size_t points, align_points;
  double inliers;
};

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  const std::size_t i = static_cast<std::size_t>(q * (v.size() - 1) + 0.5);
  return v[i];
}

// Sequential scan-to-map over `sweeps` (cloud frames), `repeats` times from an empty grid; the
// first sweep of each repeat only builds the grid and is not timed.
std::vector<Sample> runSequence(const std::vector<PointVector>& sweeps,
                                const Eigen::Isometry3d& first_pose, int repeats,
                                const AlignerParams& ap, const GridParams& gp) {
  std::vector<Sample> out;
  for (int rep = 0; rep < repeats; ++rep) {
    VoxelGrid grid(gp);
    Aligner aligner(ap);
    std::vector<Eigen::Isometry3d> poses = {first_pose};
    grid.recenter(first_pose.translation());
    grid.insert(sweeps[0], first_pose);
    for (std::size_t k = 1; k < sweeps.size(); ++k) {
      const Eigen::Isometry3d step =
          k >= 2 ? poses[k - 2].inverse() * poses[k - 1] : Eigen::Isometry3d::Identity();
      const auto t0 = Clock::now();
      const AlignResult r = aligner.align(grid, sweeps[k], poses[k - 1] * step);
      grid.recenter(r.grid_from_cloud.translation());
      grid.insert(sweeps[k], r.grid_from_cloud);
      const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
      poses.push_back(r.grid_from_cloud);
      const auto& st = grid.lastInsertStats();
      out.push_back({ms, 1e3 * r.association_seconds, 1e3 * r.solve_seconds,
                     1e3 * st.insert_seconds, 1e3 * st.refresh_seconds, r.iterations,
                     sweeps[k].size(), r.num_points, r.inlier_fraction});
    }
  }
  return out;
}

void report(const char* label, const std::vector<Sample>& s) {
  std::vector<double> total, assoc, solve, ins, refr, iters, nspi, inl;
  double pts = 0;
  for (const Sample& x : s) {
    total.push_back(x.total_ms);
    assoc.push_back(x.assoc_ms);
    solve.push_back(x.solve_ms);
    ins.push_back(x.insert_ms);
    refr.push_back(x.refresh_ms);
    iters.push_back(x.iterations);
    inl.push_back(x.inliers);
    // association passes = iterations + the final evaluation
    nspi.push_back(1e6 * x.assoc_ms / (static_cast<double>(x.align_points) * (x.iterations + 1)));
    pts += static_cast<double>(x.points);
  }
  std::printf("%-28s sweeps %3zu  points/sweep %6.0f  align points %zu\n", label, s.size(),
              pts / s.size(), s.empty() ? 0 : s[0].align_points);
  std::printf("  align+insert ms: median %7.2f  p95 %7.2f\n", percentile(total, 0.5),
              percentile(total, 0.95));
  std::printf(
      "  split (median ms): association %.2f  solve %.3f  insert %.2f  surfel refresh %.2f\n",
      percentile(assoc, 0.5), percentile(solve, 0.5), percentile(ins, 0.5), percentile(refr, 0.5));
  std::printf("  iterations: median %.0f  p95 %.0f   association ns/point/iteration: median %.1f\n",
              percentile(iters, 0.5), percentile(iters, 0.95), percentile(nspi, 0.5));
  std::printf("  |I|/N median %.3f\n", percentile(inl, 0.5));
}

}  // namespace

int main(int argc, char** argv) {
  int repeats = 5, n_sim = 30;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--repeats")) repeats = std::atoi(argv[i + 1]);
    if (!std::strcmp(argv[i], "--sweeps")) n_sim = std::atoi(argv[i + 1]);
  }
  const AlignerParams ap;
  const GridParams gp;
  std::printf(
      "ll3d_bench_core: one thread; voxel %.2f m, max_alignment_points %d, max_iterations %d\n",
      gp.voxel_size, ap.max_alignment_points, ap.max_iterations);

  // Real scans.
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
  if (have_kitti)
    report("KITTI 00 (real, 6 sweeps)",
           runSequence(kitti, Eigen::Isometry3d::Identity(), repeats, ap, gp));

  // Synthetic drive: 10 m/s at 10 Hz down the structured street.
  const sim::Scene scene = sim::makeStructuredScene(1);
  sim::LidarModel lm;
  std::vector<PointVector> sim_sweeps;
  Eigen::Isometry3d start = Eigen::Isometry3d::Identity();
  start.translation() = Eigen::Vector3d(-15.0, 0.0, 1.8);
  for (int k = 0; k < n_sim; ++k) {
    Eigen::Isometry3d T = start;
    T.translation().x() += 1.0 * k;
    sim_sweeps.push_back(sim::sweepPoints(sim::simulateSweep(scene, T, lm, 100 + k)));
  }
  report("synthetic HDL-64 street",
         runSequence(sim_sweeps, start, std::max(1, repeats / 2), ap, gp));
  return 0;
}
