// Accuracy on the built-in drives, end to end through the tools a user runs
// (ll3d_simulate_drive → ll3d_align_bag → ll3d_accuracy_report), with bounds at ~1.5× what is
// measured (docs/results.md): a regression from 0.1 % to 0.2 %, or one confined to heading, z or
// tilt, fails here. Drives long enough for 100 m segments: `default` (300 sweeps, 299 m: the
// hill, the crest, two turns, the open stretch) and `hard-short` (200 sweeps: traffic, vegetation,
// beam calibration error), each without and with the INS-like odometry hint; `gnss` of seed 2
// (a turn ending at the open stretch) without.
//
// Deterministic: the drives are generated from a seed and the aligner runs one thread, so the
// figures are the same on every run of the same build. Not built under the sanitizers (~10×
// slower): accuracy is the optimized build's business, memory errors the other's.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <limits>
#include <sstream>
#include <string>
#include <vector>

#include "tool_runner.hpp"

namespace {

using ll3d_aligner::test::jsonValue;
using ll3d_aligner::test::runTool;
const std::string& kTmp = ll3d_aligner::test::kToolTmp;

// Upper bounds of one run: relative translation [%], rotation [°/100 m], ATE RMSE [m], max |z|
// error [m], max pitch and roll error [°] (first pose aligned); and where given, the band of the
// mean NEES of the published step covariance (ll3d_align_bag --trace; honest: 6).
struct Bounds {
  double trans_pct, rot_deg_100m, ate_m, z_m, pitch_deg, roll_deg;
  double nees_lo = 0.0, nees_hi = std::numeric_limits<double>::infinity();
};

// The drive (of the simulator's seed `seed`) generated once per test binary run.
std::string drive(const std::string& name, int seed) {
  const std::string stem = kTmp + "/" + name + (seed == 1 ? "" : "@" + std::to_string(seed));
  const std::string bag = stem + ".bag", truth = stem + ".tum";
  if (!std::ifstream(truth).good()) {
    std::string out;
    EXPECT_EQ(runTool(std::string(LL3D_SIMULATE_DRIVE) + " --drive " + name + " --seed " +
                          std::to_string(seed) + " --bag " + bag + " --truth " + truth,
                      &out),
              0)
        << out;
  }
  return stem;
}

void expectAccuracy(const std::string& name, bool hint, const Bounds& b, int seed = 1,
                    const std::string& extra = "") {
  const std::string base = drive(name, seed), tag = base + (hint ? "_hint" : "_cv");
  std::string out;
  ASSERT_EQ(
      runTool(std::string(LL3D_ALIGN_BAG) + " " + base + ".bag --out " + tag + ".tum --params " +
                  LL3D_CONFIG + " --quiet --trace " + tag + ".csv" +
                  (hint ? " --odom-frame local_utm" : "") + (extra.empty() ? "" : " " + extra),
              &out),
      0)
      << out;
  ASSERT_EQ(
      runTool("/usr/bin/python3 " + std::string(LL3D_REPORT) + " --est " + tag + ".tum --gt " +
                  base + ".tum --trace " + tag + ".csv --json " + tag + ".json",
              &out),
      0)
      << out;
  const std::string j = tag + ".json";
  const double trans = jsonValue(j, "['relative']['trans_err_pct']");
  const double rot = jsonValue(j, "['relative']['rot_err_deg_per_100m']");
  const double ate = jsonValue(j, "['ate']['rmse_m']");
  const double z = jsonValue(j, "['first_pose_aligned']['max_abs_z_err_m']");
  const double pitch = jsonValue(j, "['first_pose_aligned']['max_pitch_err_deg']");
  const double roll = jsonValue(j, "['first_pose_aligned']['max_roll_err_deg']");
  const double nees = jsonValue(j, "['covariance']['pose']['mean']");
  std::printf(
      "%s%s: %.3f %%, %.3f deg/100 m, ATE %.3f m, max |z| %.3f m, pitch %.3f, roll %.3f deg, "
      "mean NEES %.2f\n",
      name.c_str(), hint ? " + hint" : "", trans, rot, ate, z, pitch, roll, nees);
  EXPECT_EQ(jsonValue(j, "['relative']['per_length'][0]['length_m']"), 100.0);  // 100 m segments
  EXPECT_LT(trans, b.trans_pct);
  EXPECT_LT(rot, b.rot_deg_100m);
  EXPECT_LT(ate, b.ate_m);
  EXPECT_LT(z, b.z_m);
  EXPECT_LT(pitch, b.pitch_deg);
  EXPECT_LT(roll, b.roll_deg);
  EXPECT_GT(nees, b.nees_lo);
  EXPECT_LT(nees, b.nees_hi);
}

}  // namespace

// Measured (docs/results.md): 0.044 %, 0.027°/100 m, ATE 0.032 m, |z| 0.075 m, 0.036° / 0.045°;
// mean NEES 3.1. Every drive's band, [1.5, 12], is honest (6) within 4× in variance: the constant
// covariance of alignment_bias gave 0.17 (default) to 1.2 (hard-short).
TEST(Drives, DefaultWithoutHint) {
  expectAccuracy("default", false, {0.066, 0.051, 0.045, 0.12, 0.074, 0.068, 1.5, 12.0});
}

// Measured: 0.111 %, 0.058°/100 m, ATE 0.084 m, |z| 0.064 m, 0.035° / 0.046°; NEES 3.4.
TEST(Drives, DefaultWithHint) {
  expectAccuracy("default", true, {0.17, 0.087, 0.13, 0.096, 0.053, 0.069, 1.5, 12.0});
}

// Measured: 0.107 %, 0.090°/100 m, ATE 0.069 m, |z| 0.037 m, 0.116° / 0.176°; NEES 3.9.
TEST(Drives, HardShortWithoutHint) {
  expectAccuracy("hard-short", false, {0.16, 0.135, 0.10, 0.056, 0.17, 0.26, 1.5, 12.0});
}

// Measured: 0.099 %, 0.103°/100 m, ATE 0.050 m, |z| 0.029 m, 0.068° / 0.081°; NEES 2.9.
TEST(Drives, HardShortWithHint) {
  expectAccuracy("hard-short", true, {0.15, 0.155, 0.075, 0.044, 0.10, 0.12, 1.5, 12.0});
}

// The gnss drive of seed 2 (the default drive's town, its gravity reference the GNSS/INS-like
// one), without a hint: a turn ends where the open stretch begins, and the rotation about the up
// axis is hardly constrained there. The alignment from the prediction went on turning (1.5° a
// step; 4.45 %, heading 14.7° off at the end) until the turn-ended alignment was tried beside it.
// Measured: 0.059 %, 0.046°/100 m, ATE 0.037 m, |z| 0.087 m, 0.061° / 0.077°; NEES 4.7.
TEST(Drives, GnssSeed2TurnEndingInTheOpen) {
  expectAccuracy("gnss", false, {0.09, 0.07, 0.055, 0.13, 0.091, 0.115, 1.5, 12.0}, 2);
}

// The hard drive of seed 4 (traffic, vegetation, beam calibration error, an open field) starts at
// 10 m/s in a street whose length its geometry hardly constrains. With the alignment subset of
// seed 2 (at ef67c85) the search took 12.6 m/s, and a start hypothesis at 21.4 m/s ended the
// window 8 % below it: along the street each hypothesis's map is consistent with its own speed.
// It was kept, and every step was ~1.05 m too long for the rest of the drive (74 %). The fit now
// charges a hypothesis for its points where its own earlier sweeps saw through (docs/design.md
// 6.5b): the 21.4 m/s map moves the static world through space it saw empty (window sums 2.35
// against 1.91 with the search of 61fec9f). With this search (votes within 0.15 m, 5 hypotheses)
// that hypothesis no longer wins even on the fit alone: a regression case, not one part's guard.
// Its drift after the start is chaotic in the alignment subset: over subset seeds 1-5, at 9e2b895
// and with the static sample of Tracker::processOne, 0.22-0.65 %, 0.17-0.51°/100 m, ATE
// 0.14-0.71 m, |z| 0.38-0.46 m, tilt 0.17-0.37° (benchmarks/drives.sh hard@4); the bounds are that
// spread with a margin, far below the lost start's 74 %.
// Measured (subset seed 2): 0.298 %, 0.246°/100 m, ATE 0.293 m, |z| 0.422 m, tilt 0.168°.
TEST(Drives, HardSeed4StartAlongAWeaklyConstrainedStreet) {
  expectAccuracy("hard", false, {1.0, 0.75, 1.0, 0.66, 0.5, 0.5, 1.5, 12.0}, 4,
                 "--set subsample_seed=2");
}

// The hard drive of seed 3: at sweep 146, in a stretch that holds the rotation about the up axis
// loosely, a turn begins at once (0 → 2.3° a sweep). With the alignment subset of seed 2 the
// alignment from the prediction (no turn) ran out of iterations 2.5° short, its residual RMS
// 0.018 → 0.049 m, and the next sweeps caught up the rate but never the heading: 6.4° off for
// the rest of the drive (3.73 %, ATE 3.96 m; subset seed 4: 4.78 %). The alignment from the
// prediction turned by ± turn_search_rate · Δt is now tried beside it (TrackerParams). Over subset
// seeds 1-5: 0.225-0.308 %, 0.149-0.270°/100 m, ATE 0.18-0.31 m, |z| 0.35-0.38 m, tilt
// 0.081-0.097° (benchmarks/drives.sh hard@3); the bounds are that spread with a margin.
// Measured (subset seed 2): 0.267 %, 0.226°/100 m, ATE 0.307 m, |z| 0.347 m, 0.093° / 0.082°.
TEST(Drives, HardSeed3TurnBegunAtOnceInALooseStretch) {
  expectAccuracy("hard", false, {0.5, 0.45, 0.5, 0.6, 0.15, 0.15, 1.5, 12.0}, 3,
                 "--set subsample_seed=2");
}

namespace {

// The positions of a TUM file ('stamp tx ty tz qx qy qz qw' a line, '#' comments).
std::vector<std::vector<double>> positionsOf(const std::string& tum) {
  std::vector<std::vector<double>> out;
  std::ifstream f(tum);
  std::string line;
  while (std::getline(f, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream l(line);
    double stamp, x, y, z;
    if (l >> stamp >> x >> y >> z) out.push_back({x, y, z});
  }
  return out;
}

}  // namespace

// Short hard drives (`--sweeps N`: a drive of its own, not the first N sweeps of the long one)
// start at 10 m/s in streets whose length the geometry hardly constrains, among traffic: a lead
// vehicle keeping pace and oncoming cars make minima of their own, near 0 and 20 m/s. The start
// hypotheses decide within their window (the steps published before it ends are the search's);
// every step after it must be the static world's. Each drive guards one part of the choice
// (docs/design.md 6.5b), measured with it undone (mean / max step length error after the window):
//   20 sweeps, seed 3: the fit without the free-space term, or with 61fec9f's larger margin for
//   hypotheses apart along a weak direction, keeps 21 m/s (0.96 / 1.14 m);
//   28 sweeps, seed 1: votes pooled within 0.3 m keep 13 m/s, 10 m/s pooled into it (0.44 / 0.78
//   m); 24 sweeps, seed 4: with 3 start hypotheses 10 m/s is not among them (0.57 / 0.61 m); 12
//   sweeps, seed 2: lost at 61fec9f (0.74 / 0.98 m: its weak-direction margin, 30 %, kept 4.4 m/s
//   against 10 m/s fitting 19 % better); with any one part undone it passes.
// Measured: 0.004 / 0.016, 0.009 / 0.051, 0.003 / 0.012, 0.008 / 0.033 m (each part's guard
// checked at 23bed55, before the early choice).
TEST(Drives, ShortHardStartsKeepTheStaticWorldsSpeed) {
  // `decided`: the first step published by the hypothesis kept (the switch sweep's step is its
  // own, Tracker::rebase): h24@4 and h12@2 switch on the first window sweep (step 2), h20@3 on
  // the second (step 3); h28@1 from step 3 too (its step 2 is 4 cm off, near the bound); h20@9
  // (a speed too high followed, which only the map's seen-through surfaces show: 1.12 m mean
  // error without them) on the first window sweep.
  const struct {
    int sweeps, seed;
    std::size_t decided;
  } drives[] = {{20, 3, 3}, {28, 1, 3}, {24, 4, 2}, {12, 2, 2}, {20, 9, 2}};
  for (const auto& d : drives) {
    const std::string stem =
        kTmp + "/hard_" + std::to_string(d.sweeps) + "@" + std::to_string(d.seed);
    std::string out;
    ASSERT_EQ(runTool(std::string(LL3D_SIMULATE_DRIVE) + " --drive hard --sweeps " +
                          std::to_string(d.sweeps) + " --seed " + std::to_string(d.seed) +
                          " --bag " + stem + ".bag --truth " + stem + ".tum",
                      &out),
              0)
        << out;
    ASSERT_EQ(runTool(std::string(LL3D_ALIGN_BAG) + " " + stem + ".bag --out " + stem +
                          "_est.tum --params " + LL3D_CONFIG + " --quiet",
                      &out),
              0)
        << out;
    const auto truth = positionsOf(stem + ".tum"), est = positionsOf(stem + "_est.tum");
    ASSERT_EQ(est.size(), truth.size()) << stem;
    ASSERT_GT(est.size(), 8u) << stem;
    auto length = [](const std::vector<double>& a, const std::vector<double>& b) {
      return std::hypot(b[0] - a[0], b[1] - a[1], b[2] - a[2]);
    };
    // Step k is sweep k → k + 1 (est[k − 1] → est[k]). From the choice to the window's end
    // (step 4) every step within 5 cm.
    for (std::size_t k = d.decided; k <= 4; ++k) {
      const double e = std::abs(length(est[k - 1], est[k]) - length(truth[k - 1], truth[k]));
      EXPECT_LT(e, 0.05) << stem << ": step " << k;
    }
    // Steps from the fifth on (sweeps 5 → 6 ...): the window of start_hypothesis_sweeps (3)
    // after the second sweep has ended.
    double sum = 0.0, worst = 0.0;
    std::size_t n = 0;
    for (std::size_t k = 5; k < est.size(); ++k, ++n) {
      const double e = std::abs(length(est[k - 1], est[k]) - length(truth[k - 1], truth[k]));
      sum += e;
      worst = std::max(worst, e);
    }
    std::printf(
        "hard, %d sweeps, seed %d: step length error after the window: mean %.3f m, "
        "max %.3f m\n",
        d.sweeps, d.seed, sum / static_cast<double>(n), worst);
    EXPECT_LT(sum / static_cast<double>(n), 0.03) << stem;
    EXPECT_LT(worst, 0.2) << stem;
  }
}
