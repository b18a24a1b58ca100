<?xml version="1.0"?>
<!-- Loads ll3d_aligner/AlignerNodelet, into `manager` when given, else into its own manager. -->
<launch>
  <arg name="manager" default="" doc="nodelet manager to load into; empty = start one"/>
  <arg name="input" default="metaspin" doc="metaspin topic (sensor_msgs/PointCloud2)"/>
  <arg name="config" default="$(find ll3d_aligner)/config/aligner.yaml" doc="parameter file"/>
  <arg name="grid_frame" default="grid"/>
  <arg name="gravity_frame" default="local_utm" doc="z opposite to gravity; empty = no regularizer"/>
  <arg name="publish_child_frame" default="" doc="empty = the cloud frame; else the root of its tf tree"/>
  <arg name="odom_frame" default="" doc="empty = no odometry hint; else the cloud's motion in this frame is one"/>
  <arg name="name" default="ll3d_aligner" doc="nodelet name (namespace of its outputs and parameters)"/>
  <arg name="output" default="screen"/>

  <arg name="own_manager" value="$(eval manager == '')"/>
  <arg name="manager_name" value="$(arg name)_manager" if="$(arg own_manager)"/>
  <arg name="manager_name" value="$(arg manager)" unless="$(arg own_manager)"/>

  <node if="$(arg own_manager)" pkg="nodelet" type="nodelet" name="$(arg manager_name)"
        args="manager" output="$(arg output)"/>

  <node pkg="nodelet" type="nodelet" name="$(arg name)"
        args="load ll3d_aligner/AlignerNodelet $(arg manager_name)" output="$(arg output)"
        required="true">
    <rosparam command="load" file="$(arg config)"/>
    <param name="grid_frame" value="$(arg grid_frame)"/>
    <param name="gravity_frame" value="$(arg gravity_frame)"/>
    <param name="publish_child_frame" value="$(arg publish_child_frame)"/>
    <param name="odom_frame" value="$(arg odom_frame)"/>
    <remap from="metaspin" to="$(arg input)"/>
  </node>
</launch>
