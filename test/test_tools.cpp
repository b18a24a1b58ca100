// End to end through the command-line tools: the sample drive as a bag, the offline aligner,
// the accuracy report; and the tools' errors on bad input.
#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <string>
#include <vector>

#include "ll3d_aligner/io/kitti_bin.hpp"
#include "tool_runner.hpp"

namespace {

using ll3d_aligner::test::jsonValue;
using ll3d_aligner::test::runTool;
const std::string& kTmp = ll3d_aligner::test::kToolTmp;

}  // namespace

// A 60-sweep drive (the hill's foot): measured 0.12 % relative translation error, 5 mm max z
// error, 0.05° max roll error (with and without the odometry hint); the bounds leave ~4x margin.
TEST(Tools, SampleDriveThroughTheOfflineAlignerIsAccurate) {
  const std::string bag = kTmp + "/drive.bag", truth = kTmp + "/truth.tum", est = kTmp + "/est.tum",
                    json = kTmp + "/report.json";
  std::string out;
  ASSERT_EQ(runTool(std::string(LL3D_SIMULATE_DRIVE) + " --bag " + bag + " --truth " + truth +
                        " --sweeps 60",
                    &out),
            0)
      << out;
  ASSERT_EQ(runTool(std::string(LL3D_ALIGN_BAG) + " " + bag + " --out " + est + " --params " +
                        LL3D_CONFIG,
                    &out),
            0)
      << out;
  EXPECT_NE(out.find("aligned 59"), std::string::npos) << out;
  ASSERT_EQ(runTool("/usr/bin/python3 " + std::string(LL3D_REPORT) + " --est " + est + " --gt " +
                        truth + " --json " + json + " --png " + kTmp + "/report.png",
                    &out),
            0)
      << out;
  EXPECT_EQ(jsonValue(json, "['poses']['matched']"), 60.0);
  EXPECT_LT(jsonValue(json, "['relative']['trans_err_pct']"), 0.5);
  EXPECT_GT(jsonValue(json, "['relative']['trans_err_pct']"), 0.0);  // a real comparison
  EXPECT_LT(jsonValue(json, "['first_pose_aligned']['max_abs_z_err_m']"), 0.05);
  EXPECT_LT(jsonValue(json, "['first_pose_aligned']['max_pitch_err_deg']"), 0.2);
  EXPECT_LT(jsonValue(json, "['first_pose_aligned']['max_roll_err_deg']"), 0.2);
}

// A bag stamped at an epoch time, as every recorded one is: the trajectory, the trace and the
// truth keep each sweep's own stamp, and the report matches them (at a stream's default precision
// every stamp is "1.7e+09" and nothing matches).
TEST(Tools, EpochStampsKeepEachSweepApartInTheOutputs) {
  const std::string bag = kTmp + "/epoch.bag", truth = kTmp + "/epoch_truth.tum",
                    est = kTmp + "/epoch_est.tum", trace = kTmp + "/epoch.csv",
                    json = kTmp + "/epoch.json";
  std::string out;
  ASSERT_EQ(runTool(std::string(LL3D_SIMULATE_DRIVE) + " --bag " + bag + " --truth " + truth +
                        " --sweeps 12 --start-stamp 1700000000.05",
                    &out),
            0)
      << out;
  ASSERT_EQ(runTool(std::string(LL3D_ALIGN_BAG) + " " + bag + " --out " + est + " --trace " +
                        trace + " --params " + LL3D_CONFIG + " --quiet",
                    &out),
            0)
      << out;
  // Each sweep's stamp (the bag's: the double 1700000000.05 + k/10 to the nanosecond), 0.1 s
  // apart.
  std::ifstream f(est);
  std::string line;
  std::getline(f, line);  // the header
  std::vector<double> stamps;
  while (std::getline(f, line)) stamps.push_back(std::stod(line.substr(0, line.find(' '))));
  ASSERT_EQ(stamps.size(), 12u);
  EXPECT_NEAR(stamps[0], 1700000000.05, 1e-6);
  for (std::size_t k = 1; k < stamps.size(); ++k)
    EXPECT_NEAR(stamps[k] - stamps[k - 1], 0.1, 1e-6) << k;
  std::ifstream t(trace);
  std::getline(t, line);  // the header
  ASSERT_TRUE(std::getline(t, line));
  EXPECT_NEAR(std::stod(line.substr(0, line.find(','))), 1700000000.05, 1e-6) << line;
  ASSERT_EQ(runTool("/usr/bin/python3 " + std::string(LL3D_REPORT) + " --est " + est + " --gt " +
                        truth + " --trace " + trace + " --json " + json,
                    &out),
            0)
      << out;
  EXPECT_EQ(jsonValue(json, "['poses']['matched']"), 12.0);
  EXPECT_LT(jsonValue(json, "['max_matched_dt_s']"), 1e-6);
  EXPECT_EQ(jsonValue(json, "['covariance']['pose']['steps']"), 11.0);
}

TEST(Tools, ClearErrorsForBadInput) {
  std::string out;
  EXPECT_EQ(
      runTool(std::string(LL3D_ALIGN_BAG) + " /nonexistent.bag --out " + kTmp + "/x.tum", &out), 1);
  EXPECT_NE(out.find("cannot open bag"), std::string::npos) << out;
  EXPECT_EQ(runTool(std::string(LL3D_KITTI_TO_BAG) + " /nonexistent " + kTmp + "/y.bag", &out), 1);
  EXPECT_EQ(runTool(std::string(LL3D_ALIGN_BAG), &out), 2);  // usage
  // A stamp a bag cannot hold, or not a number: a usage error, not an exception.
  for (const char* start : {"-5", "0", "abc", "5e9", "1000x"}) {
    EXPECT_EQ(runTool(std::string(LL3D_KITTI_TO_BAG) + " /nonexistent " + kTmp + "/y.bag --start " +
                          start,
                      &out),
              2)
        << start << ": " << out;
    EXPECT_NE(out.find("--start"), std::string::npos) << out;
    EXPECT_EQ(runTool(std::string(LL3D_SIMULATE_DRIVE) + " --bag " + kTmp + "/s.bag --truth " +
                          kTmp + "/s.tum --sweeps 2 --start-stamp " + start,
                      &out),
              2)
        << start << ": " << out;
  }
  EXPECT_EQ(
      runTool(std::string(LL3D_KITTI_TO_BAG) + " /nonexistent " + kTmp + "/y.bag --rate 0", &out),
      2);
  // The rest on a bag of the real KITTI scans (io::sharedDataDir(), LL3D_DATA_DIR).
  const std::string missing = ll3d_aligner::io::missingSharedData("kitti_00_scans");
  if (!missing.empty()) GTEST_SKIP() << missing;
  const std::string bag = kTmp + "/kitti.bag";
  ASSERT_EQ(runTool(std::string(LL3D_KITTI_TO_BAG) + " " + ll3d_aligner::io::sharedDataDir() +
                        "/kitti_00_scans " + bag,
                    &out),
            0)
      << out;
  EXPECT_EQ(
      runTool(std::string(LL3D_ALIGN_BAG) + " " + bag + " --topic /nope --out " + kTmp + "/x.tum",
              &out),
      1);
  EXPECT_NE(out.find("is not in"), std::string::npos) << out;
  EXPECT_NE(out.find("/metaspin (sensor_msgs/PointCloud2)"), std::string::npos) << out;
  EXPECT_EQ(runTool(std::string(LL3D_ALIGN_BAG) + " " + bag + " --set voxel_size=-1 --out " + kTmp +
                        "/x.tum",
                    &out),
            1);
  EXPECT_NE(out.find("voxel_size"), std::string::npos) << out;
  EXPECT_EQ(runTool(std::string(LL3D_ALIGN_BAG) + " " + bag + " --set nonsense=1 --out " + kTmp +
                        "/x.tum",
                    &out),
            1);
  EXPECT_NE(out.find("unknown parameter"), std::string::npos) << out;
}

// A failed run leaves no partial output (the tools write under a temporary name and rename), and
// a truncated bag says how it may be repaired.
TEST(Tools, FailedRunsLeaveNoPartialOutput) {
  auto exists = [](const std::string& p) { return std::ifstream(p).good(); };
  const std::string bag = kTmp + "/small.bag", truth = kTmp + "/small.tum";
  std::string out;
  ASSERT_EQ(runTool(std::string(LL3D_SIMULATE_DRIVE) + " --bag " + bag + " --truth " + truth +
                        " --sweeps 4",
                    &out),
            0)
      << out;
  EXPECT_EQ(runTool("ls " + kTmp + " | grep -c partial", &out), 1) << out;  // none left
  // --out-bag into a directory that does not exist: no trajectory either.
  const std::string est = kTmp + "/est_small.tum";
  EXPECT_EQ(runTool(std::string(LL3D_ALIGN_BAG) + " " + bag + " --out " + est + " --out-bag " +
                        kTmp + "/no/such/dir/out.bag",
                    &out),
            1);
  EXPECT_NE(out.find("cannot write bag"), std::string::npos) << out;
  EXPECT_FALSE(exists(est));
  // The bag cut in half: an error naming `rosbag reindex`, no trajectory.
  {
    std::ifstream in(bag, std::ios::binary);
    std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    std::ofstream cut(kTmp + "/cut.bag", std::ios::binary);
    cut.write(bytes.data(), static_cast<std::streamsize>(bytes.size() / 2));
  }
  EXPECT_EQ(runTool(std::string(LL3D_ALIGN_BAG) + " " + kTmp + "/cut.bag --out " + est, &out), 1);
  EXPECT_NE(out.find("rosbag reindex"), std::string::npos) << out;
  EXPECT_FALSE(exists(est));
  // A folder with a bad .bin: no bag.
  ASSERT_EQ(runTool("mkdir -p " + kTmp + "/bins"), 0);
  std::ofstream(kTmp + "/bins/000000.bin") << "abcde";  // not a whole number of points
  EXPECT_EQ(
      runTool(std::string(LL3D_KITTI_TO_BAG) + " " + kTmp + "/bins " + kTmp + "/bins.bag", &out),
      1);
  EXPECT_NE(out.find("no bag written"), std::string::npos) << out;
  EXPECT_FALSE(exists(kTmp + "/bins.bag"));
  EXPECT_EQ(runTool("ls " + kTmp + " | grep -c partial", &out), 1) << out;
}
