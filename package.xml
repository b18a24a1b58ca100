<?xml version="1.0"?>
<package format="3">
  <name>ll3d_aligner</name>
  <version>0.1.0</version>
  <description>
    Aligns LiDAR metaspins (sensor_msgs/PointCloud2) to a bounded local voxel/surfel map by
    closed-form ICP with a pitch/roll gravity regularizer, and publishes grid_from_cloud on tf2.
  </description>
  <maintainer email="perception@ll3d-aligner.dev">ll3d_aligner team</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>catkin</buildtool_depend>

  <depend>roscpp</depend>
  <depend>nodelet</depend>
  <depend>pluginlib</depend>
  <depend>sensor_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>std_srvs</depend>
  <depend>visualization_msgs</depend>
  <depend>diagnostic_updater</depend>
  <depend>tf2</depend>
  <depend>tf2_ros</depend>
  <depend>tf2_eigen</depend>
  <depend>rosbag</depend>
  <depend>eigen</depend>

  <test_depend>rostest</test_depend>
  <test_depend>roslaunch</test_depend>
  <test_depend>gtest</test_depend>
  <test_depend>libpcl-all-dev</test_depend>

  <export>
    <nodelet plugin="${prefix}/nodelets.xml"/>
  </export>
</package>
