// rostest (issue 4): the same drive through the nodelet gives the same trajectory as the offline
// tool, ll3d_align_bag (same core, same parameters file, same inputs), and both follow the truth.
//
// The test generates a short sample drive (ll3d_simulate_drive), runs ll3d_align_bag on it
// (gravity from local_utm and local_utm's motion as the odometry hint, as the nodelet is
// configured in test_nodelet_vs_offline.test), then reads the same bag with the rosbag API and
// feeds it to the nodelet sweep by sweep: the bag's /tf up to the sweep's stamp (the sample at
// the stamp and the half-way sample before it), then the cloud, then it waits until the nodelet
// has published the transform for that stamp before the next sweep, so that no sweep is dropped
// and every gravity lookup finds its tf. grid_from_cloud = lookupTransform("grid", "velodyne",
// stamp) is then compared with the offline TUM line of the same stamp.
//
// Frames: the bag's /tf is local_utm → velodyne, so the nodelet runs with publish_child_frame =
// local_utm and publishes grid → local_utm; grid → velodyne is looked up through the chain.
//
// With the argument --raw (test_nodelet_vs_offline_raw.test, the nodelet with deskew: auto) the
// drive is `raw`: motion-distorted sweeps with the driver's per-point `time` field, deskewed by
// both (the time field read by the conversions in the nodelet, from the bag in the tool).
#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <rosbag/bag.h>
#include <rosbag/view.h>
#include <sensor_msgs/PointCloud2.h>
#include <tf2_msgs/TFMessage.h>
#include <tf2_ros/transform_listener.h>

#include "../tool_runner.hpp"
#include "ros_test_helpers.hpp"

using namespace ll3d_aligner;
using namespace ll3d_aligner::test;

namespace {

constexpr int kSweeps = 40;
bool g_raw = false;  // --raw: the `raw` drive, deskewed

using ll3d_aligner::test::runTool;
const std::string& kTmp = ll3d_aligner::test::kToolTmp;

struct StampedPose {
  double stamp;
  Eigen::Isometry3d T;
};

// 'stamp tx ty tz qx qy qz qw' lines; '#' lines are comments.
std::vector<StampedPose> readTum(const std::string& path) {
  std::vector<StampedPose> poses;
  std::ifstream f(path);
  std::string line;
  while (std::getline(f, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream s(line);
    double t, x, y, z, qx, qy, qz, qw;
    if (!(s >> t >> x >> y >> z >> qx >> qy >> qz >> qw)) continue;
    StampedPose p{t, Eigen::Isometry3d::Identity()};
    p.T.linear() = Eigen::Quaterniond(qw, qx, qy, qz).normalized().toRotationMatrix();
    p.T.translation() = Eigen::Vector3d(x, y, z);
    poses.push_back(p);
  }
  return poses;
}

class NodeletVsOfflineTest : public ::testing::Test {
 protected:
  NodeletVsOfflineTest() : listener_(buffer_), diag_(nh_) {
    pub_ = nh_.advertise<sensor_msgs::PointCloud2>("points", 2);
    tf_pub_ = nh_.advertise<tf2_msgs::TFMessage>("/tf", 100);
  }
  // The one wall-clock wait of the test: until the nodelet is subscribed and /tf is connected
  // both ways (as in test_nodelet.cpp).
  void waitForConnections() { ASSERT_TRUE(waitForNodeletConnections(nh_, pub_, tf_pub_)); }

  ros::NodeHandle nh_;
  tf2_ros::Buffer buffer_;
  tf2_ros::TransformListener listener_;
  DiagnosticsReader diag_;
  ros::Publisher pub_, tf_pub_;
};

}  // namespace

TEST_F(NodeletVsOfflineTest, SameTrajectoryAsTheOfflineTool) {
  // 1. The sample drive.
  const std::string bag_path = kTmp + "/drive.bag", truth = kTmp + "/truth.tum",
                    offline_path = kTmp + "/offline.tum";
  std::string out;
  ASSERT_EQ(runTool(std::string(LL3D_SIMULATE_DRIVE) + (g_raw ? " --drive raw" : "") + " --bag " +
                        bag_path + " --truth " + truth + " --sweeps " + std::to_string(kSweeps),
                    &out),
            0)
      << out;

  // 2. The offline tool (default gravity frame local_utm, local_utm's motion as the hint).
  ASSERT_EQ(runTool(std::string(LL3D_ALIGN_BAG) + " " + bag_path + " --out " + offline_path +
                        " --params " + LL3D_CONFIG + " --odom-frame local_utm --quiet" +
                        (g_raw ? " --set deskew=auto" : ""),
                    &out),
            0)
      << out;
  const std::size_t summary = out.rfind("ll3d_align_bag:");
  std::printf("[test_nodelet_vs_offline] offline: %s",
              out.substr(summary == std::string::npos ? 0 : summary).c_str());
  const std::vector<StampedPose> offline = readTum(offline_path);
  ASSERT_EQ(offline.size(), static_cast<std::size_t>(kSweeps)) << out;

  // 3. The same bag through the nodelet.
  waitForConnections();
  rosbag::Bag bag;
  bag.open(bag_path, rosbag::bagmode::Read);
  std::vector<tf2_msgs::TFMessage::ConstPtr> tfs;  // in bag-time order
  for (const rosbag::MessageInstance& m :
       rosbag::View(bag, rosbag::TopicQuery(std::vector<std::string>{"/tf"}))) {
    if (const auto msg = m.instantiate<tf2_msgs::TFMessage>()) tfs.push_back(msg);
  }
  ASSERT_EQ(tfs.size(), static_cast<std::size_t>(2 * kSweeps - 1));
  std::vector<StampedPose> nodelet;
  std::size_t next_tf = 0;
  for (const rosbag::MessageInstance& m : rosbag::View(bag, rosbag::TopicQuery("/metaspin"))) {
    const auto cloud = m.instantiate<sensor_msgs::PointCloud2>();
    ASSERT_TRUE(cloud);
    const ros::Time stamp = cloud->header.stamp;
    const std::string& frame = cloud->header.frame_id;
    // The bag's /tf up to the sweep's stamp; our own listener has them before the cloud goes.
    for (; next_tf < tfs.size(); ++next_tf) {
      const tf2_msgs::TFMessage& tf = *tfs[next_tf];
      ASSERT_FALSE(tf.transforms.empty());
      if (tf.transforms.front().header.stamp > stamp) break;
      tf_pub_.publish(tf);
    }
    Eigen::Isometry3d ignored;
    ASSERT_TRUE(waitForTransform(buffer_, "local_utm", frame, stamp, 10.0, &ignored))
        << "our own /tf at " << stamp;
    pub_.publish(cloud);
    // The nodelet's transform for this stamp (grid → local_utm, which exists only once the
    // nodelet has processed the sweep: tf2 does not extrapolate past the previous one).
    StampedPose p{stamp.toSec(), Eigen::Isometry3d::Identity()};
    ASSERT_TRUE(waitForTransform(buffer_, "grid", frame, stamp, 10.0, &p.T))
        << "no grid -> " << frame << " at sweep " << nodelet.size() << " (" << stamp << ")";
    nodelet.push_back(p);
  }
  bag.close();
  ASSERT_EQ(nodelet.size(), static_cast<std::size_t>(kSweeps));

  // 4. Sweep by sweep, the same grid_from_cloud. The TUM file has 9 significant digits
  // (≤ 1e-7 m for the ≤ 40 m of this drive, ~1e-9 rad for the quaternion). Measured: 4.9e-8 m,
  // 1e-10 rad; raw 1.1e-5 m, 1e-6 rad — the two runs are not bit-identical (not traced; the
  // nodelet's gravity and hint go through tf2 messages and lookups, the tool's through the bag,
  // and raw, the per-point times through the conversions), and ICP stops when a step is below
  // translation_tolerance (1e-4 m), so a tiny input difference can move the fixed point it stops
  // at by that much. Raw, such a difference can also flip a threshold of the map (a voxel seen
  // through by the sweeps before it or not: GridParams::free_space_hold_sweeps), which changes
  // the points aligned: measured 3.6e-4 m, 3.2e-5 rad by sweep 39. 1e-5 (raw: 1e-3 m, 1e-4 rad)
  // bounds it; a different computation (parameters, gravity, order) differs by millimetres or
  // more.
  const double kTolTranslation = g_raw ? 1e-3 : 1e-5;  // m
  const double kTolRotation = g_raw ? 1e-4 : 1e-5;     // rad
  double max_dt = 0.0, max_dr = 0.0;
  for (std::size_t i = 0; i < nodelet.size(); ++i) {
    const StampedPose& n = nodelet[i];
    const StampedPose* o = nullptr;
    for (const StampedPose& c : offline) {
      if (std::fabs(c.stamp - n.stamp) < 1e-4) o = &c;
    }
    ASSERT_NE(o, nullptr) << "no offline pose at " << n.stamp;
    const double dt = (n.T.translation() - o->T.translation()).norm();
    const double dr = Eigen::AngleAxisd(n.T.linear() * o->T.linear().transpose()).angle();
    EXPECT_LT(dt, kTolTranslation) << "sweep " << i << " at " << n.stamp;
    EXPECT_LT(dr, kTolRotation) << "sweep " << i << " at " << n.stamp;
    max_dt = std::max(max_dt, dt);
    max_dr = std::max(max_dr, dr);
  }
  std::printf(
      "[test_nodelet_vs_offline] %zu sweeps, %.1f m: max |nodelet - offline| %.3g m, %.3g rad\n",
      nodelet.size(), nodelet.back().T.translation().norm(), max_dt, max_dr);
  // A real drive, not two identities.
  EXPECT_GT(nodelet.back().T.translation().norm(), 30.0);

  // 5. Against the truth (world_from_velodyne), step by step: within 2 cm and 0.05° a 1 m step
  // (measured: at most ~5 mm, 0.02°); raw: within 5 cm and 0.1° (issue 12's bound for a start at
  // speed: the first raw sweep is in the map smeared until the second measures the motion).
  const std::vector<StampedPose> gt = readTum(truth);
  ASSERT_EQ(gt.size(), static_cast<std::size_t>(kSweeps));
  double max_step_dt = 0.0, max_step_dr = 0.0;
  for (std::size_t i = 1; i < nodelet.size(); ++i) {
    const Eigen::Isometry3d est = nodelet[i - 1].T.inverse() * nodelet[i].T;
    const Eigen::Isometry3d ref = gt[i - 1].T.inverse() * gt[i].T;
    ASSERT_NEAR(gt[i].stamp, nodelet[i].stamp, 1e-4);
    const Eigen::Isometry3d e = ref.inverse() * est;
    max_step_dt = std::max(max_step_dt, e.translation().norm());
    max_step_dr = std::max(max_step_dr, Eigen::AngleAxisd(e.linear()).angle());
  }
  std::printf("[test_nodelet_vs_offline] against the truth: step error max %.4f m, %.4f deg\n",
              max_step_dt, max_step_dr * 180.0 / M_PI);
  EXPECT_LT(max_step_dt, g_raw ? 0.05 : 0.02);
  EXPECT_LT(max_step_dr * 180.0 / M_PI, g_raw ? 0.1 : 0.05);

  // Nothing dropped, every sweep with gravity.
  double processed = 0.0;
  EXPECT_TRUE(diag_.waitFor(
      "sweeps processed", [](double x) { return x >= kSweeps; }, 5.0, &processed))
      << processed;
  EXPECT_EQ(diag_.get("frames dropped (aligner busy)"), "0");
  EXPECT_EQ(diag_.get("messages rejected"), "0");
  EXPECT_EQ(diag_.get("tf publish failures"), "0");
  EXPECT_EQ(diag_.get("gravity reference"), "available");
  if (g_raw) {
    EXPECT_NE(out.find("deskewed " + std::to_string(kSweeps - 1)), std::string::npos) << out;
    double deskewed = 0.0;
    EXPECT_TRUE(diag_.waitFor(
        "sweeps deskewed", [](double x) { return x >= kSweeps - 1; }, 5.0, &deskewed))
        << deskewed << "\n"
        << diag_.dump();
    EXPECT_EQ(diag_.get("time fields refused"), "0");
  }
}

int main(int argc, char** argv) {
  for (int i = 1; i < argc; ++i) g_raw = g_raw || std::string(argv[i]) == "--raw";
  return runRosTests(argc, argv, "test_nodelet_vs_offline");
}
