// Real HDL-64E sweeps (KITTI 00, io::sharedDataDir()/kitti_00_scans: ../shared/data, or
// $LL3D_DATA_DIR when set): consecutive steps of the aligner agree with an independent
// registration (PCL's GICP) run here. Without the data the tests are skipped, saying where they
// looked.
#include <gtest/gtest.h>

#include <pcl/filters/voxel_grid.h>
#include <pcl/point_types.h>
#include <pcl/registration/gicp.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "ll3d_aligner/core/aligner.hpp"
#include "ll3d_aligner/io/kitti_bin.hpp"
#include "tool_runner.hpp"

using namespace ll3d_aligner;

namespace {

pcl::PointCloud<pcl::PointXYZ>::Ptr downsampled(const PointVector& pts, float leaf) {
  pcl::PointCloud<pcl::PointXYZ>::Ptr raw(new pcl::PointCloud<pcl::PointXYZ>);
  for (const auto& p : pts)
    if (p.norm() > 3.0f && p.norm() < 60.0f) raw->push_back(pcl::PointXYZ(p.x(), p.y(), p.z()));
  pcl::PointCloud<pcl::PointXYZ>::Ptr out(new pcl::PointCloud<pcl::PointXYZ>);
  pcl::VoxelGrid<pcl::PointXYZ> vg;
  vg.setLeafSize(leaf, leaf, leaf);
  vg.setInputCloud(raw);
  vg.filter(*out);
  return out;
}

// T_prev_curr: pose of sweep k in the frame of sweep k−1, by GICP (target k−1, source k).
Eigen::Isometry3d gicpStep(const PointVector& prev, const PointVector& curr) {
  pcl::GeneralizedIterativeClosestPoint<pcl::PointXYZ, pcl::PointXYZ> gicp;
  gicp.setInputTarget(downsampled(prev, 0.25f));
  gicp.setInputSource(downsampled(curr, 0.25f));
  gicp.setMaxCorrespondenceDistance(1.5);
  gicp.setMaximumIterations(100);
  gicp.setTransformationEpsilon(1e-9);
  pcl::PointCloud<pcl::PointXYZ> aligned;
  gicp.align(aligned);
  EXPECT_TRUE(gicp.hasConverged());
  Eigen::Isometry3d T(gicp.getFinalTransformation().cast<double>());
  return T;
}

double angleDeg(const Eigen::Matrix3d& R) { return Eigen::AngleAxisd(R).angle() * 180.0 / M_PI; }

}  // namespace

// Steps of GICP between consecutive sweeps (computed once for both tests).
const std::vector<Eigen::Isometry3d>& gicpSteps(const std::vector<PointVector>& sweeps) {
  static std::vector<Eigen::Isometry3d> steps;
  if (steps.empty()) {
    steps.push_back(Eigen::Isometry3d::Identity());
    for (std::size_t k = 1; k < sweeps.size(); ++k)
      steps.push_back(gicpStep(sweeps[k - 1], sweeps[k]));
  }
  return steps;
}

std::vector<PointVector> loadSweeps() {
  std::vector<PointVector> sweeps(6);
  for (int i = 0; i < 6; ++i) {
    char name[64];
    std::snprintf(name, sizeof(name), "/kitti_00_scans/%06d.bin", i);
    EXPECT_EQ(io::readKittiBin(io::sharedDataDir() + name, &sweeps[i]), "");
  }
  return sweeps;
}

// Skips the test when the scans are not there (the path looked at and LL3D_DATA_DIR named).
class Kitti : public ::testing::Test {
 protected:
  void SetUp() override {
    const std::string missing = io::missingSharedData("kitti_00_scans");
    if (!missing.empty()) GTEST_SKIP() << missing;
  }
};

TEST_F(Kitti, ConsecutiveStepsAgreeWithGicp) {
  const std::vector<PointVector> sweeps = loadSweeps();
  for (const PointVector& s : sweeps) ASSERT_GT(s.size(), 100000u);
  VoxelGrid grid;
  Aligner aligner;
  std::vector<Eigen::Isometry3d> poses = {Eigen::Isometry3d::Identity()};
  grid.insert(sweeps[0], poses[0]);
  for (int k = 1; k < 6; ++k) {
    // Constant-velocity prediction; the first step starts from standing still.
    const Eigen::Isometry3d step =
        k >= 2 ? poses[k - 2].inverse() * poses[k - 1] : Eigen::Isometry3d::Identity();
    const AlignResult r = aligner.align(grid, sweeps[k], poses[k - 1] * step);
    EXPECT_GT(r.inlier_fraction, 0.5) << "sweep " << k;
    poses.push_back(r.grid_from_cloud);
    grid.recenter(r.grid_from_cloud.translation());
    grid.insert(sweeps[k], r.grid_from_cloud);
  }
  for (int k = 1; k < 6; ++k) {
    const Eigen::Isometry3d ours = poses[k - 1].inverse() * poses[k];
    const Eigen::Isometry3d ref = gicpSteps(sweeps)[k];
    const double dt = (ours.translation() - ref.translation()).norm();
    const double dr = angleDeg(ours.linear() * ref.linear().transpose());
    std::printf(
        "step %d: ours t=(%.3f %.3f %.3f) gicp t=(%.3f %.3f %.3f)  |dt|=%.4f m  dr=%.4f deg\n", k,
        ours.translation().x(), ours.translation().y(), ours.translation().z(),
        ref.translation().x(), ref.translation().y(), ref.translation().z(), dt, dr);
    EXPECT_GT(ref.translation().norm(), 0.3);  // the vehicle moves: no trivial agreement
    EXPECT_LT(dt, 0.05) << "step " << k;
    EXPECT_LT(dr, 0.2) << "step " << k;
  }
}

// The offline tool on the real scans (converted to a bag by ll3d_kitti_to_bag): a 6-pose
// trajectory whose steps agree with GICP like the core's do.
TEST_F(Kitti, OfflineToolTrajectoryAgreesWithGicp) {
  const std::vector<PointVector> sweeps = loadSweeps();
  const std::string bag = test::kToolTmp + "/kitti.bag", tum = test::kToolTmp + "/kitti.tum";
  std::string out;
  ASSERT_EQ(test::runTool(std::string(LL3D_KITTI_TO_BAG) + " " + io::sharedDataDir() +
                              "/kitti_00_scans " + bag,
                          &out),
            0)
      << out;
  ASSERT_EQ(test::runTool(
                std::string(LL3D_ALIGN_BAG) + " " + bag + " --out " + tum + " --no-gravity --quiet",
                &out),
            0)
      << out;
  std::ifstream f(tum);
  std::vector<Eigen::Isometry3d> poses;
  std::string line;
  while (std::getline(f, line)) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream in(line);
    double t, x, y, z, qx, qy, qz, qw;
    ASSERT_TRUE(in >> t >> x >> y >> z >> qx >> qy >> qz >> qw) << line;
    Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
    T.linear() = Eigen::Quaterniond(qw, qx, qy, qz).normalized().toRotationMatrix();
    T.translation() = Eigen::Vector3d(x, y, z);
    poses.push_back(T);
  }
  ASSERT_EQ(poses.size(), 6u);
  for (int k = 1; k < 6; ++k) {
    const Eigen::Isometry3d ours = poses[k - 1].inverse() * poses[k];
    const Eigen::Isometry3d& ref = gicpSteps(sweeps)[k];
    EXPECT_LT((ours.translation() - ref.translation()).norm(), 0.05) << "step " << k;
    EXPECT_LT(angleDeg(ours.linear() * ref.linear().transpose()), 0.2) << "step " << k;
  }
}
