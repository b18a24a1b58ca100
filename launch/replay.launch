<?xml version="1.0"?>
<!-- Replays a bag (simulated time) through the aligner; optionally shows it in rviz. -->
<launch>
  <arg name="bag" doc="bag file to play"/>
  <arg name="rate" default="1.0" doc="rosbag play rate"/>
  <arg name="input" default="metaspin"/>
  <arg name="config" default="$(find ll3d_aligner)/config/aligner.yaml"/>
  <arg name="grid_frame" default="grid"/>
  <arg name="gravity_frame" default="local_utm"/>
  <arg name="publish_child_frame" default=""/>
  <arg name="odom_frame" default=""/>
  <arg name="rviz" default="false"/>

  <param name="use_sim_time" value="true"/>
  <node pkg="rosbag" type="play" name="player" args="--clock --wait-for-subscribers --rate $(arg rate) $(arg bag)"/>

  <include file="$(find ll3d_aligner)/launch/aligner.launch">
    <arg name="input" value="$(arg input)"/>
    <arg name="config" value="$(arg config)"/>
    <arg name="grid_frame" value="$(arg grid_frame)"/>
    <arg name="gravity_frame" value="$(arg gravity_frame)"/>
    <arg name="publish_child_frame" value="$(arg publish_child_frame)"/>
    <arg name="odom_frame" value="$(arg odom_frame)"/>
  </include>

  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz"
        args="-d $(find ll3d_aligner)/rviz/ll3d_aligner.rviz"/>
</launch>
