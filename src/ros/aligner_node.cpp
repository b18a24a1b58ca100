// ll3d_aligner_node: runs AlignerNodelet in its own process through nodelet::Loader, so that the
// node and the nodelet share one code path. The nodelet takes the node's name, remappings and
// private parameters.
#include <nodelet/loader.h>
#include <ros/ros.h>

int main(int argc, char** argv) {
  ros::init(argc, argv, "ll3d_aligner");
  nodelet::Loader loader;
  const nodelet::M_string remappings(ros::names::getRemappings());
  const nodelet::V_string my_argv;
  if (!loader.load(ros::this_node::getName(), "ll3d_aligner/AlignerNodelet", remappings, my_argv)) {
    ROS_FATAL("%s: could not load ll3d_aligner/AlignerNodelet", ros::this_node::getName().c_str());
    return 1;
  }
  ros::spin();
  return 0;
}
