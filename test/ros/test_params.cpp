// rostest: parameters. config/aligner.yaml equals the structs' defaults and holds only known
// names; bad values and wrong types are refused naming the parameter; a nodelet with a bad
// parameter does not run.
#include <gtest/gtest.h>

#include <ros/ros.h>
#include <sensor_msgs/PointCloud2.h>

#include "ll3d_aligner/ros/aligner_ros.hpp"

using namespace ll3d_aligner;

TEST(Params, ConfigFileEqualsTheStructDefaults) {
  // test_params.test loads config/aligner.yaml into /config_check.
  const AlignerRosParams p = loadParams(ros::NodeHandle("/config_check"));
  EXPECT_TRUE(p.unknown.empty()) << "unknown: " << p.unknown.front();
  const GridParams g;
  EXPECT_EQ(p.grid.voxel_size, g.voxel_size);
  EXPECT_EQ(p.grid.half_extent_xy, g.half_extent_xy);
  EXPECT_EQ(p.grid.z_min, g.z_min);
  EXPECT_EQ(p.grid.z_max, g.z_max);
  EXPECT_EQ(p.grid.min_points, g.min_points);
  EXPECT_EQ(p.grid.max_planarity_ratio, g.max_planarity_ratio);
  EXPECT_EQ(p.grid.max_points_per_voxel, g.max_points_per_voxel);
  const AlignerParams a;
  EXPECT_EQ(p.aligner.max_iterations, a.max_iterations);
  EXPECT_EQ(p.aligner.translation_tolerance, a.translation_tolerance);
  EXPECT_EQ(p.aligner.rotation_tolerance, a.rotation_tolerance);
  EXPECT_EQ(p.aligner.pitch_roll_weight, a.pitch_roll_weight);
  EXPECT_EQ(p.aligner.max_alignment_points, a.max_alignment_points);
  EXPECT_EQ(p.aligner.gate_distance, a.gate_distance);
  EXPECT_EQ(p.aligner.accelerate, a.accelerate);
  EXPECT_EQ(p.aligner.subsample_seed, a.subsample_seed);
  EXPECT_EQ(p.aligner.threads, a.threads);
  const TrackerParams t;
  EXPECT_EQ(p.tracker.min_inlier_fraction, t.min_inlier_fraction);
  EXPECT_EQ(p.tracker.min_relative_inlier_fraction, t.min_relative_inlier_fraction);
  EXPECT_EQ(p.tracker.max_residual_rms, t.max_residual_rms);
  EXPECT_EQ(p.tracker.degeneracy_threshold, t.degeneracy_threshold);
  EXPECT_EQ(p.tracker.max_jump_translation, t.max_jump_translation);
  EXPECT_EQ(p.tracker.max_jump_rotation, t.max_jump_rotation);
  EXPECT_EQ(p.tracker.require_convergence, t.require_convergence);
  EXPECT_EQ(p.tracker.coarse_levels, t.coarse_levels);
  EXPECT_EQ(p.tracker.max_consecutive_failures, t.max_consecutive_failures);
  const RosSettings r;
  EXPECT_EQ(p.ros.grid_frame, r.grid_frame);
  EXPECT_EQ(p.ros.gravity_frame, r.gravity_frame);
  EXPECT_EQ(p.ros.publish_tf, r.publish_tf);
  EXPECT_EQ(p.ros.publish_child_frame, r.publish_child_frame);
  EXPECT_EQ(p.ros.odom_frame, r.odom_frame);
  EXPECT_EQ(p.ros.tf_timeout, r.tf_timeout);
  EXPECT_EQ(p.ros.path_length, r.path_length);
  EXPECT_EQ(p.ros.surfels_rate, r.surfels_rate);
  EXPECT_EQ(p.ros.queue_size, r.queue_size);
  // Every name the node reads is in the file (except those of other readers).
  ros::NodeHandle nh("/config_check");
  for (const std::string& name : parameterNames()) {
    if (name == "diagnostic_period" || name == "num_worker_threads") continue;
    EXPECT_TRUE(nh.hasParam(name)) << name << " is missing from config/aligner.yaml";
  }
}

namespace {
// Sets /bad/<name> = value alone and expects loadParams to refuse, naming `name`.
template <typename T>
void expectRefused(const std::string& name, const T& value, const std::string& also = "") {
  ros::NodeHandle nh("/bad");
  nh.deleteParam("");
  nh.setParam(name, value);
  try {
    loadParams(nh);
    ADD_FAILURE() << name << " accepted";
  } catch (const std::invalid_argument& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find(name), std::string::npos) << what;
    if (!also.empty()) {
      EXPECT_NE(what.find(also), std::string::npos) << what;
    }
  }
  nh.deleteParam(name);
}
}  // namespace

TEST(Params, BadValuesAreRefusedByName) {
  expectRefused("voxel_size", -0.5, "> 0");
  expectRefused("half_extent_xy", 0.1);
  expectRefused("min_points", 2);
  expectRefused("max_iterations", 0, "[1, 10000]");
  expectRefused("pitch_roll_weight", -1.0);
  expectRefused("min_inlier_fraction", 1.5, "[0, 1]");
  expectRefused("max_jump_rotation", 4.0);
  expectRefused("max_consecutive_failures", 0);
  expectRefused("subsample_seed", -3);
  expectRefused("threads", 0);
  expectRefused("grid_frame", std::string(""));
  expectRefused("grid_frame", std::string("/grid"));
  expectRefused("gravity_frame", std::string("grid"));
  expectRefused("publish_child_frame", std::string("grid"));
  expectRefused("tf_timeout", -0.1, "[0, 10] s");
  expectRefused("path_length", 0, "[1, 1000000]");
  expectRefused("surfels_rate", -1.0, "Hz");
  expectRefused("queue_size", 0);
}

TEST(Params, WrongTypesAreRefused) {
  expectRefused("max_iterations", 2.5, "an integer");
  expectRefused("accelerate", std::string("yes"), "a boolean");
  expectRefused("voxel_size", std::string("half a metre"), "a number");
  expectRefused("grid_frame", 3, "a string");
}

TEST(Params, IntegersAreAcceptedForDoubles) {
  ros::NodeHandle nh("/ints");
  nh.setParam("voxel_size", 1);
  EXPECT_EQ(loadParams(nh).grid.voxel_size, 1.0);
}

TEST(Params, UnknownNamesAreReported) {
  ros::NodeHandle nh("/typo");
  nh.setParam("voxle_size", 0.3);
  const AlignerRosParams p = loadParams(nh);
  ASSERT_EQ(p.unknown.size(), 1u);
  EXPECT_EQ(p.unknown[0], "voxle_size");
}

TEST(Params, NodeletWithABadParameterDoesNotRun) {
  // test_params.test loads /good_aligner and /bad_aligner (voxel_size: -1) into one manager.
  ASSERT_TRUE(ros::service::waitForService("/good_aligner/reset", ros::Duration(60.0)));
  ros::WallDuration(2.0).sleep();
  EXPECT_FALSE(ros::service::exists("/bad_aligner/reset", false));
  // The manager survived and still serves the good one.
  EXPECT_TRUE(ros::service::exists("/good_aligner/reset", false));
}

TEST(Params, NodeExecutableRunsTheNodelet) {
  EXPECT_TRUE(ros::service::waitForService("/node_aligner/reset", ros::Duration(60.0)));
  ros::NodeHandle nh;
  ros::Publisher pub = nh.advertise<sensor_msgs::PointCloud2>("/metaspin", 1);
  const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(30.0);
  while (pub.getNumSubscribers() < 2 && ros::WallTime::now() < end) {  // good_aligner + node
    ros::WallDuration(0.05).sleep();
  }
  EXPECT_EQ(pub.getNumSubscribers(), 2u);
}

int main(int argc, char** argv) {
  testing::InitGoogleTest(&argc, argv);
  ros::init(argc, argv, "test_params");
  ros::NodeHandle nh;
  return RUN_ALL_TESTS();
}
