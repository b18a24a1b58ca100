// rostest: a map that survives restarts (issue 6). Nodelets are loaded into the managers by this
// test (nodelet's load_nodelet service) after it has set their parameters, so that every file
// lives in a directory of this run:
//  - a nodelet tracks a drive, ~save_map writes the map (checked with the core loader), unloading
//    it saves again (save_map_on_shutdown), and a second nodelet loads the map and continues the
//    drive in the same grid frame (tf values against the truth);
//  - a corrupt map and a map of another grid_frame are refused with a clear message in
//    /diagnostics, the nodelet starts with an empty map and its shutdown save leaves the refused
//    file alone;
//  - a nodelet manager process holding a large map is SIGKILLed in the middle of ~save_map calls
//    (while the temporary exists): the map file is still the intact previous map, byte for byte,
//    and the stray temporary is neither loaded nor kept by the next save.
#include <gtest/gtest.h>

#include <dirent.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <random>
#include <thread>

#include <nodelet/NodeletLoad.h>
#include <nodelet/NodeletUnload.h>
#include <std_srvs/Trigger.h>
#include <tf2_msgs/TFMessage.h>
#include <tf2_ros/transform_listener.h>

#include "ll3d_aligner/core/map_io.hpp"
#include "ll3d_aligner/ros/aligner_ros.hpp"
#include "ros_test_helpers.hpp"

using namespace ll3d_aligner;
using namespace ll3d_aligner::test;

namespace {

std::string makeTempDir() {
  char tmpl[] = "/tmp/ll3d_map_persistence_XXXXXX";
  const char* d = mkdtemp(tmpl);
  return d != nullptr ? d : "/tmp";
}

std::vector<std::uint8_t> readFile(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::vector<std::uint8_t>(std::istreambuf_iterator<char>(f), {});
}

void writeFile(const std::string& path, const std::vector<std::uint8_t>& b) {
  std::ofstream(path, std::ios::binary | std::ios::trunc)
      .write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

ino_t inodeOf(const std::string& path) {
  struct stat sb;
  return stat(path.c_str(), &sb) == 0 ? sb.st_ino : 0;
}

// Names in `dir` that start with `prefix`.
std::vector<std::string> filesStartingWith(const std::string& dir, const std::string& prefix) {
  std::vector<std::string> out;
  if (DIR* d = opendir(dir.c_str())) {
    while (const dirent* e = readdir(d)) {
      const std::string n = e->d_name;
      if (n.compare(0, prefix.size(), prefix) == 0) out.push_back(n);
    }
    closedir(d);
  }
  return out;
}

bool loadNodelet(ros::NodeHandle& nh, const std::string& manager, const std::string& name) {
  ros::ServiceClient load = nh.serviceClient<nodelet::NodeletLoad>(manager + "/load_nodelet");
  if (!load.waitForExistence(ros::Duration(30.0))) return false;
  nodelet::NodeletLoad srv;
  srv.request.name = name;
  srv.request.type = "ll3d_aligner/AlignerNodelet";
  return load.call(srv) && srv.response.success;
}

bool unloadNodelet(ros::NodeHandle& nh, const std::string& manager, const std::string& name) {
  ros::ServiceClient unload = nh.serviceClient<nodelet::NodeletUnload>(manager + "/unload_nodelet");
  nodelet::NodeletUnload srv;
  srv.request.name = name;
  return unload.call(srv) && srv.response.success;
}

bool callTrigger(ros::NodeHandle& nh, const std::string& service, std::string* message,
                 double wait = 30.0) {
  ros::ServiceClient c = nh.serviceClient<std_srvs::Trigger>(service);
  if (!c.waitForExistence(ros::Duration(wait))) {
    *message = service + " does not exist";
    return false;
  }
  std_srvs::Trigger srv;
  if (!c.call(srv)) {
    *message = service + ": call failed";
    return false;
  }
  *message = srv.response.message;
  return srv.response.success;
}

// The private parameters of a nodelet this test loads (the launch-file defaults of the other
// rostests: gravity from local_utm, the one-parent rule through publish_child_frame).
void setAlignerParams(const std::string& name, const std::string& map_file, bool save_on_shutdown,
                      const std::string& pcd = "", const std::string& grid_frame = "grid") {
  ros::NodeHandle p(name);
  p.deleteParam("");
  p.setParam("publish_child_frame", "local_utm");
  p.setParam("tf_timeout", 0.5);
  p.setParam("diagnostic_period", 0.2);
  p.setParam("grid_frame", grid_frame);
  if (!map_file.empty()) p.setParam("map_file", map_file);
  p.setParam("save_map_on_shutdown", save_on_shutdown);
  if (!pcd.empty()) p.setParam("map_pcd_file", pcd);
}

// The drive of test_nodelet: 1 m a sweep along x, yawing 0.6°/sweep, sensor tilted.
Eigen::Isometry3d worldFromSensor(int k) {
  return pose(1.0 * k, 0.0, 1.8, 1.0 * kDeg, -1.5 * kDeg, 0.6 * kDeg * k);
}

// The grid starts at the first cloud's origin, levelled.
Eigen::Isometry3d gridFromWorld() {
  const Eigen::Isometry3d W = worldFromSensor(0);
  Eigen::Isometry3d level = Eigen::Isometry3d::Identity();
  level.linear() =
      levellingRotation(W.linear().transpose() * Eigen::Vector3d::UnitZ()).toRotationMatrix();
  return level * W.inverse();
}

class MapPersistence : public ::testing::Test {
 protected:
  MapPersistence() : listener_(buffer_), diag_(nh_), dir_(makeTempDir()) {
    pub_ = nh_.advertise<sensor_msgs::PointCloud2>("/metaspin", 2);
    tf_pub_ = nh_.advertise<tf2_msgs::TFMessage>("/tf", 100);
  }
  ~MapPersistence() override { std::system(("rm -rf '" + dir_ + "'").c_str()); }

  // Publishes the gravity tf and sweep k at `stamp`; returns the published grid -> velodyne.
  ::testing::AssertionResult sweep(int k, const ros::Time& stamp, Eigen::Isometry3d* T) {
    const Eigen::Isometry3d W = worldFromSensor(k);
    tf2_msgs::TFMessage tf;
    tf.transforms.push_back(stampedTf(W, "local_utm", "velodyne", stamp));
    tf_pub_.publish(tf);
    Eigen::Isometry3d ignored;
    if (!waitForTransform(buffer_, "local_utm", "velodyne", stamp, 5.0, &ignored)) {
      return ::testing::AssertionFailure() << "our own tf never arrived";
    }
    pub_.publish(drive_.sweep(W, stamp, static_cast<std::uint32_t>(100 + k)));
    if (!waitForTransform(buffer_, "grid", "velodyne", stamp, 30.0, T)) {
      return ::testing::AssertionFailure() << "no grid -> velodyne for sweep " << k;
    }
    return ::testing::AssertionSuccess();
  }
  ::testing::AssertionResult nearTruth(int k, const Eigen::Isometry3d& T) {
    const Eigen::Isometry3d truth = gridFromWorld() * worldFromSensor(k);
    const double et = (T.translation() - truth.translation()).norm();
    const double er = rotationErrorDeg(T, truth);
    if (et < 0.02 && er < 0.1) return ::testing::AssertionSuccess();
    return ::testing::AssertionFailure() << "sweep " << k << ": " << et << " m, " << er << " deg";
  }
  // Waits until the diagnostics' `key` satisfies `pred` (a string predicate).
  template <typename Pred>
  bool waitForDiag(const std::string& key, Pred pred, double seconds) {
    return waitUntil([&] { return pred(diag_.get(key)); }, seconds, 0.02);
  }

  ros::NodeHandle nh_;
  tf2_ros::Buffer buffer_;
  tf2_ros::TransformListener listener_;
  DiagnosticsReader diag_;
  ros::Publisher pub_, tf_pub_;
  Drive drive_;
  std::string dir_;
};

bool startsWith(const std::string& s, const std::string& p) {
  return s.compare(0, p.size(), p) == 0;
}

}  // namespace

TEST_F(MapPersistence, SavedMapIsLoadedByTheNextNodeletWhichContinuesTheDrive) {
  const std::string map = dir_ + "/drive.ll3dmap", pcd = dir_ + "/surfels.pcd";
  setAlignerParams("/aligner_a", map, true, pcd);
  ASSERT_TRUE(loadNodelet(nh_, "/manager", "/aligner_a"));
  ASSERT_TRUE(waitForNodeletConnections(nh_, pub_, tf_pub_));
  EXPECT_TRUE(waitForDiag(
      "map status", [](const std::string& v) { return startsWith(v, "no map file yet"); }, 10.0))
      << diag_.get("map status");

  // Before any sweep there is nothing to save, and nothing is written.
  std::string message;
  EXPECT_FALSE(callTrigger(nh_, "/aligner_a/save_map", &message));
  EXPECT_NE(message.find("no map to save yet"), std::string::npos) << message;
  EXPECT_EQ(inodeOf(map), 0u);

  const int kFirst = 10;
  const ros::Time t0 = ros::Time::now();
  for (int k = 0; k < kFirst; ++k) {
    Eigen::Isometry3d T;
    ASSERT_TRUE(sweep(k, t0 + ros::Duration(0.1 * k), &T));
    EXPECT_TRUE(nearTruth(k, T));
  }
  ASSERT_TRUE(callTrigger(nh_, "/aligner_a/save_map", &message)) << message;
  std::printf("[test_map_persistence] ~save_map: %s\n", message.c_str());
  EXPECT_NE(message.find("saved "), std::string::npos);
  EXPECT_NE(message.find(map), std::string::npos);
  EXPECT_NE(message.find("tracker lock held"), std::string::npos);
  EXPECT_NE(message.find("exported to " + pcd), std::string::npos);

  // The file, with the core loader: the grid frame, the sensor frame, the last pose.
  VoxelGrid grid;
  MapInfo info;
  const MapStatus st = loadMap(map, GridParams(), &grid, &info);
  ASSERT_TRUE(st.ok) << st.message;
  EXPECT_GT(grid.numSurfels(), 1000u);
  EXPECT_NE(message.find("saved " + std::to_string(grid.numVoxels()) + " voxels"),
            std::string::npos)
      << message;
  EXPECT_EQ(info.frame_id, "grid");
  EXPECT_EQ(info.sensor_frame, "velodyne");
  ASSERT_TRUE(info.has_pose);
  EXPECT_TRUE(nearTruth(kFirst - 1, info.grid_from_sensor));
  const std::vector<std::uint8_t> pcd_bytes = readFile(pcd);
  ASSERT_GT(pcd_bytes.size(), 100u);
  EXPECT_EQ(std::string(pcd_bytes.begin(), pcd_bytes.begin() + 11), "# .PCD v0.7");
  EXPECT_TRUE(waitForDiag(
      "map status", [](const std::string& v) { return startsWith(v, "saved "); }, 5.0));

  // Unloading saves again (save_map_on_shutdown): same content, a new file (atomic rename).
  const std::vector<std::uint8_t> saved = readFile(map);
  const ino_t before = inodeOf(map);
  ASSERT_TRUE(unloadNodelet(nh_, "/manager", "/aligner_a"));
  EXPECT_NE(inodeOf(map), before) << "no save on shutdown";
  EXPECT_EQ(readFile(map), saved);

  // A second nodelet loads the map and continues the drive in the same grid frame.
  setAlignerParams("/aligner_b", map, false);
  ASSERT_TRUE(loadNodelet(nh_, "/manager", "/aligner_b"));
  ASSERT_TRUE(waitForNodeletConnections(nh_, pub_, tf_pub_));
  const std::string loaded = "loaded " + std::to_string(grid.numVoxels()) + " voxels";
  EXPECT_TRUE(waitForDiag(
      "map status", [&](const std::string& v) { return startsWith(v, loaded); }, 10.0))
      << diag_.get("map status");
  for (int k = kFirst; k < kFirst + 5; ++k) {
    Eigen::Isometry3d T;
    ASSERT_TRUE(sweep(k, t0 + ros::Duration(0.1 * k), &T));
    EXPECT_TRUE(nearTruth(k, T));
  }
  double aligned = 0.0;
  EXPECT_TRUE(diag_.waitFor(
      "sweeps aligned", [](double x) { return x >= 5.0; }, 5.0, &aligned))
      << aligned;
  EXPECT_EQ(diag_.get("resets"), "0");
  ASSERT_TRUE(unloadNodelet(nh_, "/manager", "/aligner_b"));
  // save_map_on_shutdown is false for this one.
  EXPECT_EQ(readFile(map), saved);
}

TEST_F(MapPersistence, CorruptOrForeignMapsAreRefusedAndKept) {
  // A valid map to spoil: a small grid saved with the core.
  VoxelGrid g;
  PointVector p;
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(-8.f, 8.f);
  for (int i = 0; i < 20000; ++i) p.emplace_back(u(rng), u(rng), -1.8f + 0.01f * u(rng));
  g.insert(p, Eigen::Isometry3d::Identity());
  MapInfo info;
  info.frame_id = "grid";
  info.sensor_frame = "velodyne";
  info.has_pose = true;
  const std::string good = dir_ + "/good.ll3dmap", corrupt = dir_ + "/corrupt.ll3dmap";
  ASSERT_TRUE(saveMap(good, g, info).ok);
  std::vector<std::uint8_t> bytes = readFile(good);
  bytes[bytes.size() / 2] ^= 0x04;
  writeFile(corrupt, bytes);

  // Corrupt: refused, said in /diagnostics, an empty map; the shutdown save keeps the file.
  setAlignerParams("/aligner_c", corrupt, true);
  ASSERT_TRUE(loadNodelet(nh_, "/manager", "/aligner_c"));
  ASSERT_TRUE(waitForNodeletConnections(nh_, pub_, tf_pub_));
  EXPECT_TRUE(waitForDiag(
      "map status",
      [](const std::string& v) { return v.find("checksum mismatch") != std::string::npos; }, 10.0))
      << diag_.get("map status");
  EXPECT_NE(diag_.get("map status").find("started with an empty map"), std::string::npos);
  EXPECT_TRUE(startsWith(diag_.get("__message"), "map file: refused")) << diag_.get("__message");
  EXPECT_EQ(diag_.get("map file"), corrupt);
  // The nodelet works: the first sweep starts a new grid at its own origin.
  const ros::Time stamp = ros::Time::now();
  Eigen::Isometry3d T;
  ASSERT_TRUE(sweep(0, stamp, &T));
  EXPECT_LT(T.translation().norm(), 1e-6);
  ASSERT_TRUE(unloadNodelet(nh_, "/manager", "/aligner_c"));
  EXPECT_EQ(readFile(corrupt), bytes) << "the refused map was overwritten on shutdown";

  // A valid map in another frame than grid_frame: refused, naming both frames.
  setAlignerParams("/aligner_d", good, false, "", "other_grid");
  ASSERT_TRUE(loadNodelet(nh_, "/manager", "/aligner_d"));
  EXPECT_TRUE(waitForDiag(
      "map status",
      [](const std::string& v) {
        return v.find("the map is in frame 'grid' but grid_frame is 'other_grid'") !=
               std::string::npos;
      },
      20.0))
      << diag_.get("map status");
  ASSERT_TRUE(unloadNodelet(nh_, "/manager", "/aligner_d"));

  // Without map_file, ~save_map says so.
  setAlignerParams("/aligner_e", "", false);
  ASSERT_TRUE(loadNodelet(nh_, "/manager", "/aligner_e"));
  std::string message;
  EXPECT_FALSE(callTrigger(nh_, "/aligner_e/save_map", &message));
  EXPECT_NE(message.find("map_file is not set"), std::string::npos) << message;
  ASSERT_TRUE(unloadNodelet(nh_, "/manager", "/aligner_e"));
}

TEST(MapParams, BadMapParametersAreRefusedNamingThem) {
  ros::NodeHandle nh("/bad_map");
  auto refused = [&](const std::string& name, const std::string& also) {
    try {
      loadParams(nh);
      ADD_FAILURE() << name << " accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("/bad_map/" + name), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find(also), std::string::npos) << e.what();
    }
    nh.deleteParam("");
  };
  nh.deleteParam("");
  nh.setParam("map_file", "/no/such/directory/map.ll3dmap");
  refused("map_file", "existing directory");
  nh.setParam("map_file", "/tmp/");
  refused("map_file", "existing directory");
  nh.setParam("map_file", 3);
  refused("map_file", "a string");
  nh.setParam("save_map_on_shutdown", true);
  refused("save_map_on_shutdown", "map_file");
  nh.setParam("map_pcd_file", "/tmp/surfels.pcd");
  refused("map_pcd_file", "map_file");
  nh.setParam("map_file", "/tmp/x.ll3dmap");
  nh.setParam("map_pcd_file", "/tmp/x.ll3dmap");
  refused("map_pcd_file", "another file");
  nh.setParam("map_file", "/tmp/x.ll3dmap");
  nh.setParam("save_map_on_shutdown", true);
  nh.setParam("map_pcd_file", "/tmp/x.pcd");
  const AlignerRosParams p = loadParams(nh);
  EXPECT_EQ(p.node.map_file, "/tmp/x.ll3dmap");
  EXPECT_TRUE(p.node.save_map_on_shutdown);
  EXPECT_EQ(p.node.map_pcd_file, "/tmp/x.pcd");
  nh.deleteParam("");
  const RosSettings defaults;
  EXPECT_EQ(defaults.map_file, "");
  EXPECT_FALSE(defaults.save_map_on_shutdown);
  EXPECT_EQ(defaults.map_pcd_file, "");
}

namespace {
// A nodelet manager process of its own, so that it can be SIGKILLed; killed on destruction.
class ManagerProcess {
 public:
  explicit ManagerProcess(const std::string& name) {
    // Built before fork(): the child of a multi-threaded process may only exec.
    const std::string rename = "__name:=" + name;
    pid_ = fork();
    if (pid_ == 0) {
      // rosrun execs the manager binary: pid_ is the manager itself.
      execlp("rosrun", "rosrun", "nodelet", "nodelet", "manager", rename.c_str(),
             static_cast<char*>(nullptr));
      _exit(127);
    }
  }
  ~ManagerProcess() { kill9(); }
  pid_t pid() const { return pid_; }
  bool kill9() {
    if (pid_ <= 0) return false;
    const bool ok = kill(pid_, SIGKILL) == 0;
    int status = 0;
    waitpid(pid_, &status, 0);
    pid_ = -1;
    return ok;
  }

 private:
  pid_t pid_ = -1;
};
}  // namespace

TEST_F(MapPersistence, SigkillOfTheManagerDuringSaveLeavesThePreviousMapIntact) {
  // A large map (about 260k voxels, 18 MB) that the nodelet loads at start and saves again and
  // again: each of its saves writes exactly these bytes (same grid, frame, sensor frame, pose).
  VoxelGrid big;
  {
    PointVector p;
    std::mt19937 rng(21);
    std::uniform_real_distribution<float> xy(-49.f, 49.f), z(-3.f, 12.f);
    for (int i = 0; i < 300000; ++i) p.emplace_back(xy(rng), xy(rng), z(rng));
    big.insert(p, Eigen::Isometry3d::Identity());
  }
  MapInfo info;
  info.frame_id = "grid";
  info.sensor_frame = "velodyne";
  info.has_pose = true;
  const std::string map = dir_ + "/big.ll3dmap";
  ASSERT_TRUE(saveMap(map, big, info).ok);
  const std::vector<std::uint8_t> original = readFile(map);
  std::printf("[test_map_persistence] large map: %zu voxels, %zu bytes\n", big.numVoxels(),
              original.size());

  const std::string temp_prefix = ".big.ll3dmap.tmp-";
  int mid_save = 0;
  const int kKills = 3;
  for (int k = 0; k < kKills; ++k) {
    ManagerProcess manager("kill_manager");
    ASSERT_GT(manager.pid(), 0);
    setAlignerParams("/big_aligner", map, false);
    ASSERT_TRUE(loadNodelet(nh_, "/kill_manager", "/big_aligner")) << "kill " << k;
    // One complete save first: its figures for a full map (it answers before the next starts).
    std::string message;
    ASSERT_TRUE(callTrigger(nh_, "/big_aligner/save_map", &message)) << message;
    std::printf("[test_map_persistence] ~save_map of the large map: %s\n", message.c_str());
    ASSERT_EQ(readFile(map), original) << "the nodelet's save differs from the loaded map";

    // Saves in a loop from another thread; SIGKILL as soon as a temporary of the manager exists.
    std::atomic<bool> stop{false};
    std::thread saver([&] {
      ros::NodeHandle nh;
      std::string m;
      while (!stop && callTrigger(nh, "/big_aligner/save_map", &m, 1.0)) {
      }
    });
    const std::string mine = temp_prefix + std::to_string(manager.pid()) + "-";
    const ros::WallTime end = ros::WallTime::now() + ros::WallDuration(30.0);
    bool seen = false;
    while (!seen && ros::WallTime::now() < end) {
      seen = !filesStartingWith(dir_, mine).empty();
      if (!seen) usleep(200);
    }
    const pid_t pid = manager.pid();
    ASSERT_TRUE(manager.kill9());
    stop = true;
    saver.join();
    EXPECT_TRUE(seen) << "no save was seen in progress";
    if (seen && !filesStartingWith(dir_, temp_prefix + std::to_string(pid) + "-").empty()) {
      ++mid_save;
    }

    // The map is the previous map, byte for byte, and loads; the stray temporary is not it.
    ASSERT_EQ(readFile(map), original) << "kill " << k;
    VoxelGrid loaded;
    MapInfo li;
    const MapStatus st = loadMap(map, GridParams(), &loaded, &li);
    ASSERT_TRUE(st.ok) << st.message;
    EXPECT_EQ(loaded.numVoxels(), big.numVoxels());
  }
  std::printf(
      "[test_map_persistence] %d of %d manager SIGKILLs left a temporary (killed inside "
      "a save); the map stayed intact\n",
      mid_save, kKills);
  EXPECT_GE(mid_save, 1);
  // The next save (here the core's) removes the temporaries of the dead managers.
  ASSERT_TRUE(writeFileAtomically(map, original).ok);
  EXPECT_TRUE(filesStartingWith(dir_, temp_prefix).empty());
}

int main(int argc, char** argv) { return runRosTests(argc, argv, "test_map_persistence"); }
