<?xml version="1.0"?>
<!-- The one-command demo (./run demo): the sample drive's bag through the nodelet under
     simulated time, the published tf recorded for the accuracy report. The drive's INS-like
     local_utm is the root of the sensor's tf tree, so the aligner publishes grid -> local_utm
     (frames.md) and uses local_utm's motion as its odometry hint. -->
<launch>
  <arg name="bag" doc="the sample drive's bag (ll3d_simulate_drive)"/>
  <arg name="out" doc="TUM file for the recorded grid_from_cloud"/>
  <arg name="rate" default="1.0"/>
  <arg name="rviz" default="false"/>
  <arg name="deskew" default="off" doc="off | auto | on (raw sweeps)"/>

  <param name="use_sim_time" value="true"/>
  <!-- The demo ends when the bag does; it starts once the aligner has subscribed
       (ll3d_record_tf subscribes only after it). -->
  <node pkg="rosbag" type="play" name="player" required="true"
        args="--clock --quiet --wait-for-subscribers --delay 2 --rate $(arg rate) $(arg bag)"/>
  <include file="$(find ll3d_aligner)/launch/aligner.launch">
    <arg name="input" value="/metaspin"/>
    <arg name="publish_child_frame" value="local_utm"/>
    <arg name="output" value="log"/>
    <arg name="odom_frame" value="local_utm"/>
  </include>
  <param name="ll3d_aligner/deskew" value="$(arg deskew)"/>
  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz"
        args="-d $(find ll3d_aligner)/rviz/ll3d_aligner.rviz"/>

  <node pkg="ll3d_aligner" type="ll3d_record_tf" name="recorder" output="screen">
    <param name="out" value="$(arg out)"/>
    <param name="target_frame" value="grid"/>
    <remap from="metaspin" to="/metaspin"/>
  </node>
</launch>
