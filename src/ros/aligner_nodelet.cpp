// The nodelet: a thin shell around AlignerRos. Callbacks go to the multi-threaded queue: the
// metaspin callback only fills AlignerRos's one-slot mailbox and must never wait behind the reset
// service or the diagnostics timer.
#include <memory>

#include <nodelet/nodelet.h>
#include <pluginlib/class_list_macros.hpp>

#include "ll3d_aligner/ros/aligner_ros.hpp"

namespace ll3d_aligner {

class AlignerNodelet : public nodelet::Nodelet {
 private:
  // Throws on a bad parameter: nodelet::Loader then reports and unloads the nodelet.
  void onInit() override {
    aligner_ = std::make_unique<AlignerRos>(getMTNodeHandle(), getMTPrivateNodeHandle());
  }
  std::unique_ptr<AlignerRos> aligner_;
};

}  // namespace ll3d_aligner

PLUGINLIB_EXPORT_CLASS(ll3d_aligner::AlignerNodelet, nodelet::Nodelet)
