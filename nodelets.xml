<library path="lib/libll3d_aligner_nodelet">
  <class name="ll3d_aligner/AlignerNodelet" type="ll3d_aligner::AlignerNodelet"
         base_class_type="nodelet::Nodelet">
    <description>
      Aligns each metaspin (sensor_msgs/PointCloud2 on "metaspin") to a bounded local surfel grid
      with closed-form ICP and the pitch/roll gravity regularizer; broadcasts grid_from_cloud on
      tf2 and publishes ~pose, ~aligned_cloud, ~surfels, ~path and /diagnostics.
    </description>
  </class>
</library>
