// rostest: parameters. config/aligner.yaml equals the structs' defaults and holds only known
// names; bad values and wrong types are refused naming the parameter; a nodelet with a bad
// parameter does not run.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include <nodelet/NodeletList.h>
#include <nodelet/NodeletLoad.h>
#include <nodelet/NodeletUnload.h>
#include <ros/ros.h>
#include <sensor_msgs/PointCloud2.h>
#include <std_srvs/Trigger.h>

#include "ll3d_aligner/ros/aligner_ros.hpp"

using namespace ll3d_aligner;

TEST(Params, ConfigFileEqualsTheStructDefaults) {
  // test_params.test loads config/aligner.yaml into /config_check: every parameter of the table
  // is in it (no other name: loadParams refuses unknown ones) with its default value.
  ros::NodeHandle nh("/config_check");
  const AlignerRosParams p = loadParams(nh);
  const Params defaults;
  for (const ParamSpec& spec : paramTable()) {
    EXPECT_TRUE(nh.hasParam(spec.name)) << spec.name << " is missing from config/aligner.yaml";
    EXPECT_EQ(paramText(p, spec), paramText(defaults, spec)) << spec.name;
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

// Every numeric parameter of the table: just beyond each end of its range, NaN and ±inf are
// refused, naming it.
TEST(Params, EveryOutOfRangeValueIsRefusedByName) {
  for (const ParamSpec& spec : paramTable()) {
    SCOPED_TRACE(spec.name);
    if (spec.type == ParamSpec::Type::kDouble) {
      if (std::isfinite(spec.min))
        expectRefused(spec.name, spec.min - 1e-6 * (1.0 + std::fabs(spec.min)));
      if (std::isfinite(spec.max))
        expectRefused(spec.name, spec.max + 1e-6 * (1.0 + std::fabs(spec.max)));
      if (spec.min_open) expectRefused(spec.name, spec.min);
      for (const double v :
           {std::numeric_limits<double>::quiet_NaN(), std::numeric_limits<double>::infinity(),
            -std::numeric_limits<double>::infinity()}) {
        expectRefused(spec.name, v);
      }
    } else if (spec.type == ParamSpec::Type::kInt) {
      if (std::isfinite(spec.min) && spec.min > -2e9) {
        expectRefused(spec.name, static_cast<int>(spec.min) - 1);
      }
      if (std::isfinite(spec.max) && spec.max < 2e9) {
        expectRefused(spec.name, static_cast<int>(spec.max) + 1);
      }
    } else if (spec.type == ParamSpec::Type::kString && spec.choices[0] != '\0') {
      expectRefused(spec.name, std::string("no-such-choice"), "one of");
    }
  }
}

TEST(Params, BadValuesAreRefusedByName) {
  expectRefused("voxel_size", -0.5, "in (0, 100] m");
  expectRefused("min_points", 2);
  expectRefused("max_iterations", 0, "[1, 10000]");
  expectRefused("min_inlier_fraction", 1.5, "[0, 1]");
  expectRefused("subsample_seed", -3);
  expectRefused("grid_frame", std::string(""));
  expectRefused("grid_frame", std::string("/grid"));
  expectRefused("gravity_frame", std::string("grid"));
  expectRefused("publish_child_frame", std::string("grid"));
  expectRefused("tf_timeout", -0.1, "[0, 10] s");
  expectRefused("surfels_rate", -1.0, "Hz");
}

TEST(Params, ParameterServerCarriesNaN) {
  // The cases above rely on a NaN reaching loadParams as a NaN (XML-RPC "nan").
  ros::NodeHandle nh("/nan_check");
  nh.setParam("x", std::numeric_limits<double>::quiet_NaN());
  double x = 0.0;
  ASSERT_TRUE(nh.getParam("x", x));
  EXPECT_TRUE(std::isnan(x));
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
                        "the volume holds");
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

TEST(Params, UnknownNamesAreRefusedNamingTheClosest) {
  ros::NodeHandle nh("/typo");
  nh.setParam("voxle_size", 0.3);
  try {
    loadParams(nh);
    ADD_FAILURE() << "a misspelt name was accepted";
  } catch (const std::invalid_argument& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("voxle_size"), std::string::npos) << what;
    EXPECT_NE(what.find("did you mean 'voxel_size'"), std::string::npos) << what;
  }
  nh.deleteParam("voxle_size");
}

TEST(Params, NodeletWithABadParameterDoesNotRun) {
  // test_params.test starts a manager with /good_aligner. A load request for a nodelet whose
  // voxel_size is -1 fails (the nodelet refuses to start), the manager
  // survives and still runs the good one.
  ASSERT_TRUE(ros::service::waitForService("/good_aligner/reset", ros::Duration(60.0)));
  ASSERT_TRUE(ros::service::waitForService("/manager/load_nodelet", ros::Duration(60.0)));
  ros::NodeHandle nh;
  nh.setParam("/bad_direct/voxel_size", -1.0);
  nodelet::NodeletLoad load;
  load.request.name = "/bad_direct";
  load.request.type = "ll3d_aligner/AlignerNodelet";
  // The nodelet's onInit throws; nodelet::Loader lets it out of the service callback, which the
  // caller sees as a failed call (the exception's text in the manager's log).
  const bool called = ros::service::call("/manager/load_nodelet", load);
  EXPECT_TRUE(!called || !load.response.success) << "a nodelet with voxel_size -1 was loaded";
  nodelet::NodeletList list;
  ASSERT_TRUE(ros::service::call("/manager/list", list));
  const auto& names = list.response.nodelets;
  EXPECT_EQ(std::count(names.begin(), names.end(), "/bad_direct"), 0);
  EXPECT_EQ(std::count(names.begin(), names.end(), "/good_aligner"), 1);
  EXPECT_FALSE(ros::service::exists("/bad_direct/reset", false));
  std_srvs::Trigger reset;
  EXPECT_TRUE(ros::service::call("/good_aligner/reset", reset));
  EXPECT_TRUE(reset.response.success);
  // The same with a valid value loads.
  nh.setParam("/good_direct/voxel_size", 0.5);
  nodelet::NodeletLoad good;
  good.request.name = "/good_direct";
  good.request.type = "ll3d_aligner/AlignerNodelet";
  ASSERT_TRUE(ros::service::call("/manager/load_nodelet", good));
  EXPECT_TRUE(good.response.success);
  nodelet::NodeletUnload unload;
  unload.request.name = "/good_direct";
  ASSERT_TRUE(ros::service::call("/manager/unload_nodelet", unload));
  EXPECT_TRUE(unload.response.success);
}

TEST(Params, NodeExecutableRunsTheNodelet) {
  // ll3d_aligner_node (nodelet::Loader in a plain node) serves the nodelet's services and
  // subscribes to its input: its ~reset answers as the nodelet's does.
  ASSERT_TRUE(ros::service::waitForService("/node_aligner/reset", ros::Duration(60.0)));
  std_srvs::Trigger reset;
  ASSERT_TRUE(ros::service::call("/node_aligner/reset", reset));
  EXPECT_TRUE(reset.response.success);
  EXPECT_NE(reset.response.message.find("grid reset"), std::string::npos) << reset.response.message;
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
