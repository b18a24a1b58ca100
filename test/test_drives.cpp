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

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <limits>
#include <string>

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
// seed 2 the search took 12.6 m/s, and a start hypothesis at 21.4 m/s ended the window 8 % below
// it: along the street each hypothesis's map is consistent with its own speed. It was kept, and
// every step was ~1.05 m too long for the rest of the drive (74 %). Where the information along
// the hypotheses' difference is below kDegenerateRatio of the largest, a switch needs a larger
// margin (here 22 %; traffic@2's right switch at 38 % with the same weak information stays).
// Measured: 0.388 %, 0.327°/100 m, ATE 0.351 m, |z| 0.514 m, 0.301° / 0.184°; NEES 2.7.
TEST(Drives, HardSeed4StartAlongAWeaklyConstrainedStreet) {
  expectAccuracy("hard", false, {0.58, 0.49, 0.53, 0.77, 0.45, 0.28, 1.5, 12.0}, 4,
                 "--set subsample_seed=2");
}
