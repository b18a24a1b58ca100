// rostest: parameters. config/aligner.yaml equals the structs' defaults and holds only known
// names; bad values and wrong types are refused naming the parameter; a nodelet with a bad
// parameter does not run.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <string>
#include <utility>
#include <vector>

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

// Issue 6: every invalid value gives a clear error at start. One case per line: the parameter,
// the bad value, and a word the message must contain.
TEST(Params, NegativeSizesAreRefused) {
  for (const char* name :
       {"voxel_size", "half_extent_xy", "max_planarity_ratio", "translation_tolerance",
        "rotation_tolerance", "pitch_roll_weight", "gate_distance", "min_inlier_fraction",
        "min_relative_inlier_fraction", "max_residual_rms", "max_jump_translation",
        "max_jump_rotation", "degeneracy_threshold", "tf_timeout", "surfels_rate"}) {
    SCOPED_TRACE(name);
    expectRefused(name, -1.0);
  }
  for (const char* name : {"min_points", "max_points_per_voxel", "max_iterations",
                           "max_alignment_points", "threads", "subsample_seed", "coarse_levels",
                           "max_consecutive_failures", "path_length", "queue_size"}) {
    SCOPED_TRACE(name);
    expectRefused(name, -1);
  }
}

TEST(Params, NonFiniteValuesAreRefused) {
  for (const char* name : {"voxel_size", "half_extent_xy", "z_min", "z_max", "max_planarity_ratio",
                           "translation_tolerance", "rotation_tolerance", "pitch_roll_weight",
                           "gate_distance", "min_inlier_fraction", "min_relative_inlier_fraction",
                           "max_residual_rms", "max_jump_translation", "max_jump_rotation",
                           "degeneracy_threshold", "tf_timeout", "surfels_rate"}) {
    for (const double v :
         {std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity(),
          -std::numeric_limits<double>::infinity()}) {
      SCOPED_TRACE(std::string(name) + " = " + std::to_string(v));
      expectRefused(name, v);
    }
  }
}

TEST(Params, ParameterServerCarriesNaN) {
  // The cases above rely on a NaN reaching loadParams as a NaN (XML-RPC "nan").
  ros::NodeHandle nh("/nan_check");
  nh.setParam("x", std::numeric_limits<double>::quiet_NaN());
  double x = 0.0;
  ASSERT_TRUE(nh.getParam("x", x));
  EXPECT_TRUE(std::isnan(x));
}

TEST(Params, ZeroIterationsAndCountsAreRefused) {
  expectRefused("max_iterations", 0, "max_iterations must be in [1, 10000]");
  expectRefused("max_iterations", 10001);
  expectRefused("threads", 17);
  expectRefused("coarse_levels", 5);
  expectRefused("max_consecutive_failures", 0);
  expectRefused("path_length", 1000001);
  expectRefused("queue_size", 101);
  expectRefused("max_planarity_ratio", 0.0);
  expectRefused("translation_tolerance", 0.0);
  expectRefused("max_residual_rms", 0.0);
  expectRefused("max_jump_translation", 0.0);
  expectRefused("max_jump_rotation", 0.0);
  expectRefused("degeneracy_threshold", 1.0);
}

namespace {
// Sets several parameters in /bad at once and expects a refusal naming `name`.
void expectRefusedTogether(const std::vector<std::pair<std::string, double>>& values,
                           const std::string& name, const std::string& also = "") {
  ros::NodeHandle nh("/bad");
  nh.deleteParam("");
  for (const auto& [k, v] : values) nh.setParam(k, v);
  try {
    loadParams(nh);
    ADD_FAILURE() << "accepted; expected a refusal naming " << name;
  } catch (const std::invalid_argument& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find(name), std::string::npos) << what;
    if (!also.empty()) {
      EXPECT_NE(what.find(also), std::string::npos) << what;
    }
  }
  for (const auto& kv : values) nh.deleteParam(kv.first);
}
}  // namespace

TEST(Params, AVolumeSmallerThanAVoxelIsRefused) {
  expectRefusedTogether({{"voxel_size", 2.0}, {"half_extent_xy", 1.0}}, "half_extent_xy",
                        "voxel_size");
  expectRefusedTogether({{"z_min", 1.0}, {"z_max", 1.2}}, "z_max", "voxel_size");
  expectRefusedTogether({{"z_min", 3.0}, {"z_max", -3.0}}, "z_max");  // upside down
  // A volume too large to index (more than 2^28 voxels) is refused too, not allocated.
  expectRefusedTogether({{"voxel_size", 0.01}, {"half_extent_xy", 1000.0}}, "voxel_size",
                        "parameters of /bad: the volume holds");
}

TEST(Params, ValuesBeyondTheGridIndexAreRefused) {
  // Voxel keys are ints: a z bound or an extent beyond ±2^31 voxels cannot be indexed.
  expectRefusedTogether({{"z_min", 1e12}, {"z_max", 1e12 + 10.0}}, "z_min");
  expectRefusedTogether({{"z_min", -1e12}, {"z_max", -1e12 + 10.0}}, "z_min");
  // The coarse-to-fine grids count up to max_points_per_voxel·8^coarse_levels points a voxel.
  expectRefused("max_points_per_voxel", 2000000000);
}

TEST(Params, InvalidOrCollidingFramesAreRefused) {
  for (const char* name : {"grid_frame", "gravity_frame", "publish_child_frame", "odom_frame"}) {
    SCOPED_TRACE(name);
    expectRefused(name, std::string("/leading_slash"));
    expectRefused(name, std::string("two words"));
    expectRefused(name, std::string("tab\tframe"));
  }
  expectRefused("grid_frame", std::string(""));
  expectRefused("gravity_frame", std::string("grid"), "different from grid_frame");
  expectRefused("publish_child_frame", std::string("grid"), "different from grid_frame");
  expectRefused("odom_frame", std::string("grid"), "different from grid_frame");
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
