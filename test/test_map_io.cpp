// Map save/load (core/map_io): a round trip is bit-identical and aligns identically; every
// truncation, flipped byte, wrong header and hostile count is refused with a message and leaves
// the caller's grid untouched; a failed save keeps the old file; a process SIGKILLed while saving
// in a loop never leaves a broken map; the PCD export reads back with PCL.
#include <gtest/gtest.h>

#include <dirent.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iterator>
#include <limits>
#include <random>
#include <string>
#include <vector>

#include <pcl/io/pcd_io.h>
#include <pcl/point_types.h>

#include "ll3d_aligner/core/map_io.hpp"
#include "ll3d_aligner/core/tracker.hpp"
#include "ll3d_aligner/sim/scene.hpp"
#include "test_geometry.hpp"

using namespace ll3d_aligner;
using namespace ll3d_aligner::test;

namespace {

using Clock = std::chrono::steady_clock;

// Bytes this process has read through read(2) and the like so far (/proc/self/io "rchar");
// -1 where the kernel does not say.
long long bytesRead() {
  std::ifstream io("/proc/self/io");
  std::string key;
  long long v = -1;
  while (io >> key >> v)
    if (key == "rchar:") return v;
  return -1;
}

double msSince(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// Every stored float of both grids, bit for bit, in storage order (the order coarsened() sums).
::testing::AssertionResult bitIdentical(const VoxelGrid& a, const VoxelGrid& b) {
  const auto va = a.storedVoxels(), vb = b.storedVoxels();
  if (va.size() != vb.size()) {
    return ::testing::AssertionFailure() << va.size() << " vs " << vb.size() << " voxels";
  }
  for (std::size_t i = 0; i < va.size(); ++i) {
    const VoxelGrid::StoredVoxel &x = va[i], &y = vb[i];
    if (x.key != y.key || std::memcmp(&x.count, &y.count, 4) != 0 ||
        std::memcmp(x.mean.data(), y.mean.data(), 12) != 0 ||
        std::memcmp(x.cov, y.cov, sizeof(x.cov)) != 0 ||
        std::memcmp(x.surfel.normal.data(), y.surfel.normal.data(), 12) != 0 ||
        std::memcmp(&x.surfel.offset, &y.surfel.offset, 4) != 0) {
      return ::testing::AssertionFailure()
             << "voxel " << i << " (key " << x.key.transpose() << ") differs";
    }
  }
  // (A map holds the confirmed voxels: tentative ones, seen by one sweep only, are not saved.)
  if (a.numSurfels() != b.numSurfels() ||
      a.numVoxels() - a.numTentative() != b.numVoxels() - b.numTentative() ||
      a.localOrigin() != b.localOrigin() || a.centre() != b.centre()) {
    return ::testing::AssertionFailure() << "counts or box differ";
  }
  return ::testing::AssertionSuccess();
}

std::vector<std::uint8_t> encoded(const VoxelGrid& g, const MapInfo& info) {
  std::vector<std::uint8_t> bytes;
  EXPECT_TRUE(encodeMap(g, info, &bytes).ok);
  return bytes;
}

// A fingerprint of a grid's whole content (the encoder is deterministic; the round-trip test
// checks it field by field).
std::vector<std::uint8_t> fingerprint(const VoxelGrid& g) {
  MapInfo info;
  info.frame_id = "fingerprint";
  return encoded(g, info);
}

// Recomputes the trailing CRC, so that a test reaches the checks behind the checksum.
void reseal(std::vector<std::uint8_t>* b) {
  const std::uint32_t crc = crc32(b->data(), b->size() - 4);
  for (int i = 0; i < 4; ++i) (*b)[b->size() - 4 + i] = static_cast<std::uint8_t>(crc >> (8 * i));
}

void putU32(std::vector<std::uint8_t>* b, std::size_t at, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) (*b)[at + i] = static_cast<std::uint8_t>(v >> (8 * i));
}
void putU64(std::vector<std::uint8_t>* b, std::size_t at, std::uint64_t v) {
  for (int i = 0; i < 8; ++i) (*b)[at + i] = static_cast<std::uint8_t>(v >> (8 * i));
}
void putF32(std::vector<std::uint8_t>* b, std::size_t at, float f) {
  std::uint32_t u;
  std::memcpy(&u, &f, 4);
  putU32(b, at, u);
}

std::vector<std::uint8_t> readFile(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::vector<std::uint8_t>(std::istreambuf_iterator<char>(f), {});
}

// A grid unlike the others, to check that a refused load leaves the caller's grid as it was.
VoxelGrid otherGrid() {
  VoxelGrid g;
  PointVector p;
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(-5.f, 5.f);
  for (int i = 0; i < 3000; ++i) p.emplace_back(u(rng), u(rng), 0.02f * u(rng));
  g.insert(p, Eigen::Isometry3d::Identity());
  return g;
}

// A large synthetic grid: `n` random points spread over the whole box (mostly one or two points
// a voxel, so about as many voxels as points), centred far from the grid origin.
VoxelGrid largeGrid(int n, std::uint32_t seed, const Eigen::Vector3d& centre) {
  VoxelGrid g;
  g.recenter(centre);
  PointVector p;
  p.reserve(static_cast<std::size_t>(n));
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> xy(-49.f, 49.f), z(-3.f, 12.f);
  for (int i = 0; i < n; ++i) p.emplace_back(xy(rng), xy(rng), z(rng));
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.translation() = centre;
  g.insert(p, T);
  return g;
}

// A directory of its own under /tmp, removed at the end.
class TempDir {
 public:
  TempDir() {
    char tmpl[] = "/tmp/ll3d_map_io_XXXXXX";
    const char* d = mkdtemp(tmpl);
    path_ = d != nullptr ? d : "/tmp";
  }
  ~TempDir() {
    chmod(path_.c_str(), 0755);
    std::system(("rm -rf '" + path_ + "'").c_str());
  }
  const std::string& path() const { return path_; }
  std::string file(const std::string& name) const { return path_ + "/" + name; }
  // Names in the directory other than those given.
  std::vector<std::string> others(const std::vector<std::string>& known) const {
    std::vector<std::string> out;
    if (DIR* d = opendir(path_.c_str())) {
      while (const dirent* e = readdir(d)) {
        const std::string n = e->d_name;
        if (n == "." || n == ".." || std::find(known.begin(), known.end(), n) != known.end()) {
          continue;
        }
        out.push_back(n);
      }
      closedir(d);
    }
    return out;
  }

 private:
  std::string path_;
};

// A map built by the Tracker on a short drive (recenters included, so that surfel offsets carry
// the recenter rounding), the next sweep, and the map's info. Built once for all tests.
class MapIo : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const sim::Scene scene = sim::makeStructuredScene(1);
    const sim::LidarModel lidar;
    tracker_ = new Tracker(GridParams(), AlignerParams(), TrackerParams());
    for (int k = 0; k <= kSweeps; ++k) {
      sweeps_.push_back(
          sim::sweepPoints(sim::simulateSweep(scene, streetDrivePose(k), lidar, 10 + k)));
      truth_.push_back(streetDrivePose(k));
    }
    for (int k = 0; k < kSweeps; ++k) tracker_->process(sweeps_[k], 0.1 * k, upInCloud(truth_[k]));
    info_.frame_id = "grid";
    info_.sensor_frame = "velodyne";
    info_.has_pose = true;
    info_.grid_from_sensor = tracker_->lastPose();
  }
  static void TearDownTestSuite() {
    delete tracker_;
    tracker_ = nullptr;
    sweeps_.clear();
    truth_.clear();
  }
  static const VoxelGrid& grid() { return tracker_->grid(); }

  static constexpr int kSweeps = 8;
  static Tracker* tracker_;
  static std::vector<PointVector> sweeps_;
  static std::vector<Eigen::Isometry3d> truth_;
  static MapInfo info_;
  TempDir dir_;
};
Tracker* MapIo::tracker_ = nullptr;
std::vector<PointVector> MapIo::sweeps_;
std::vector<Eigen::Isometry3d> MapIo::truth_;
MapInfo MapIo::info_;

}  // namespace

TEST(MapIoBasics, Crc32OfTheCheckString) {
  const std::string s = "123456789";
  const auto* p = reinterpret_cast<const std::uint8_t*>(s.data());
  EXPECT_EQ(crc32(p, s.size()), 0xCBF43926u);
  // Incremental equals one pass (the slicing-by-8 path and the byte tail agree).
  EXPECT_EQ(crc32(p + 5, 4, crc32(p, 5)), 0xCBF43926u);
  EXPECT_EQ(crc32(p, 0), 0u);
}

TEST_F(MapIo, RoundTripIsBitIdentical) {
  ASSERT_GT(grid().numVoxels(), 5000u);
  ASSERT_GT(grid().numSurfels(), 3000u);
  const std::string path = dir_.file("map.ll3dmap");
  const MapStatus saved = saveMap(path, grid(), info_);
  ASSERT_TRUE(saved.ok) << saved.message;
  EXPECT_EQ(saved.voxels, grid().numVoxels() - grid().numTentative());
  EXPECT_EQ(saved.bytes, readFile(path).size());

  VoxelGrid loaded = otherGrid();
  MapInfo info;
  const MapStatus st = loadMap(path, GridParams(), &loaded, &info);
  ASSERT_TRUE(st.ok) << st.message;
  EXPECT_EQ(st.message, "");
  EXPECT_EQ(st.voxels, grid().numVoxels() - grid().numTentative());
  EXPECT_TRUE(bitIdentical(grid(), loaded));
  // Through the public accessors too: moments and surfel planes exactly equal.
  const auto va = grid().allVoxels();
  std::size_t planes = 0;
  for (const VoxelMoments& m : va) {
    if (!m.confirmed) continue;
    const auto o = loaded.moments(m.key);
    ASSERT_TRUE(o);
    EXPECT_EQ(o->count, m.count);
    EXPECT_EQ(o->mean, m.mean);
    EXPECT_EQ(o->covariance, m.covariance);
    EXPECT_EQ(o->has_surfel, m.has_surfel);
    const auto pa = grid().surfelPlaneAt(m.mean), pb = loaded.surfelPlaneAt(m.mean);
    ASSERT_EQ(pa.has_value(), pb.has_value());
    if (pa) {
      EXPECT_EQ(*pa, *pb);
      ++planes;
    }
  }
  EXPECT_GT(planes, 3000u);
  // Coarsening sums in storage order: the same order, the same coarse moments.
  EXPECT_TRUE(bitIdentical(grid().coarsened(4), loaded.coarsened(4)));
  EXPECT_EQ(loaded.params().voxel_size, grid().params().voxel_size);
  EXPECT_EQ(info.frame_id, "grid");
  EXPECT_EQ(info.sensor_frame, "velodyne");
  EXPECT_TRUE(info.has_pose);
  EXPECT_EQ(info.grid_from_sensor.matrix(), info_.grid_from_sensor.matrix());
  // Saving the loaded grid gives the same bytes.
  EXPECT_EQ(encoded(loaded, info), readFile(path));
}

TEST_F(MapIo, LoadedMapAlignsTheNextSweepIdentically) {
  const std::string path = dir_.file("map.ll3dmap");
  ASSERT_TRUE(saveMap(path, grid(), info_).ok);
  VoxelGrid loaded;
  MapInfo info;
  ASSERT_TRUE(loadMap(path, GridParams(), &loaded, &info).ok);
  const PointVector& next = sweeps_[kSweeps];
  const Eigen::Vector3d up = upInCloud(truth_[kSweeps]);
  // From the constant-velocity prediction, as the Tracker would start.
  const Eigen::Isometry3d step = truth_[kSweeps - 1].inverse() * truth_[kSweeps];
  Aligner a, b;
  const AlignResult ra = a.align(grid(), next, info_.grid_from_sensor * step, up);
  const AlignResult rb = b.align(loaded, next, info.grid_from_sensor * step, up);
  EXPECT_EQ(ra.grid_from_cloud.matrix(), rb.grid_from_cloud.matrix());
  EXPECT_EQ(ra.iterations, rb.iterations);
  EXPECT_EQ(ra.cost, rb.cost);
  EXPECT_EQ(ra.num_associated, rb.num_associated);
  EXPECT_TRUE(ra.converged);

  // A Tracker resumed on the loaded map continues the drive (coarse-to-fine from the saved pose)
  // instead of starting a new grid at the identity.
  Tracker resumed{GridParams(), AlignerParams(), TrackerParams()};
  resumed.resume(std::move(loaded), info.grid_from_sensor);
  EXPECT_TRUE(resumed.started());
  EXPECT_EQ(resumed.resets(), 0u);
  const SweepResult r = resumed.process(next, 100.0, up);
  ASSERT_EQ(r.status, SweepResult::Status::kAligned) << r.message;
  Eigen::Isometry3d G = Eigen::Isometry3d::Identity();
  G.linear() = levellingRotation(upInCloud(truth_[0])).toRotationMatrix();
  const Eigen::Isometry3d expected = G * truth_[0].inverse() * truth_[kSweeps];
  EXPECT_LT((r.grid_from_cloud.translation() - expected.translation()).norm(), 0.03);
  EXPECT_LT(Eigen::AngleAxisd(r.grid_from_cloud.linear() * expected.linear().transpose()).angle(),
            0.1 * kDeg);
}

TEST_F(MapIo, FarFromTheGridOriginStillBitIdentical) {
  // 5 km out the absolute double mean of moments() cannot hold every float bit of a mean
  // relative to its voxel centre; the file stores the grid's own floats.
  const VoxelGrid far = largeGrid(50000, 3, Eigen::Vector3d(5123.3, -4321.7, 0.0));
  ASSERT_GT(far.numVoxels(), 40000u);
  const std::string path = dir_.file("far.ll3dmap");
  MapInfo info;
  info.frame_id = "grid";
  ASSERT_TRUE(saveMap(path, far, info).ok);
  VoxelGrid loaded;
  MapInfo li;
  const MapStatus st = loadMap(path, GridParams(), &loaded, &li);
  ASSERT_TRUE(st.ok) << st.message;
  EXPECT_TRUE(bitIdentical(far, loaded));
  EXPECT_FALSE(li.has_pose);
  EXPECT_EQ(li.sensor_frame, "");
}

TEST_F(MapIo, EmptyGridRoundTrips) {
  const std::string path = dir_.file("empty.ll3dmap");
  VoxelGrid empty;
  empty.recenter(Eigen::Vector3d(-37.2, 81.9, 0.0));
  ASSERT_TRUE(saveMap(path, empty, info_).ok);
  VoxelGrid loaded = otherGrid();
  MapInfo info;
  const MapStatus st = loadMap(path, GridParams(), &loaded, &info);
  ASSERT_TRUE(st.ok) << st.message;
  EXPECT_EQ(loaded.numVoxels(), 0u);
  EXPECT_EQ(loaded.localOrigin(), empty.localOrigin());
}

TEST_F(MapIo, EveryTruncationIsRefusedAndTheGridIsUntouched) {
  // A small map, so that every length from 0 to its size can be tried.
  const VoxelGrid small = otherGrid();
  ASSERT_GT(small.numVoxels(), 100u);
  const std::vector<std::uint8_t> bytes = encoded(small, info_);
  VoxelGrid target = largeGrid(2000, 9, Eigen::Vector3d::Zero());
  const std::vector<std::uint8_t> before = fingerprint(target);
  MapInfo info;
  info.frame_id = "untouched";
  for (std::size_t len = 0; len < bytes.size(); ++len) {
    const MapStatus st = decodeMap(bytes.data(), len, GridParams(), &target, &info);
    ASSERT_FALSE(st.ok) << "a map truncated to " << len << " of " << bytes.size()
                        << " bytes was accepted";
    ASSERT_NE(st.message.find("truncated"), std::string::npos) << len << ": " << st.message;
    if (len % 97 == 0) {
      ASSERT_EQ(fingerprint(target), before) << len;
    }
  }
  EXPECT_EQ(fingerprint(target), before);
  EXPECT_EQ(info.frame_id, "untouched");

  // The large map, sampled lengths, through the file path.
  const std::vector<std::uint8_t> big = encoded(grid(), info_);
  const std::string path = dir_.file("cut.ll3dmap");
  for (std::size_t len : {std::size_t(0), std::size_t(1), std::size_t(195), std::size_t(196),
                          big.size() / 2, big.size() - 68, big.size() - 5, big.size() - 1}) {
    std::ofstream(path, std::ios::binary | std::ios::trunc)
        .write(reinterpret_cast<const char*>(big.data()), static_cast<std::streamsize>(len));
    const MapStatus st = loadMap(path, GridParams(), &target, &info);
    EXPECT_FALSE(st.ok) << len;
    EXPECT_NE(st.message.find(path), std::string::npos) << st.message;
    EXPECT_NE(st.message.find("truncated"), std::string::npos) << len << ": " << st.message;
  }
  EXPECT_EQ(fingerprint(target), before);
}

TEST_F(MapIo, AFlippedByteAnywhereIsRefusedAndTheGridIsUntouched) {
  const VoxelGrid small = otherGrid();
  const std::vector<std::uint8_t> bytes = encoded(small, info_);
  VoxelGrid target = largeGrid(2000, 9, Eigen::Vector3d::Zero());
  const std::vector<std::uint8_t> before = fingerprint(target);
  MapInfo info;
  // Every position of the header, the frames, the first records and the checksum with a low-bit,
  // a high-bit and a whole-byte flip; every 7th position of the other records with one of them.
  std::vector<std::uint8_t> b = bytes;
  int refused = 0;
  const std::size_t records = 192 + info_.frame_id.size() + info_.sensor_frame.size();
  const std::uint8_t masks[3] = {0x01, 0x80, 0xff};
  for (std::size_t pos = 0; pos < bytes.size(); ++pos) {
    const bool every = pos < records + 3 * 68 || pos + 4 >= bytes.size();
    if (!every && pos % 7 != 0) continue;
    for (int m = 0; m < 3; ++m) {
      if (!every && m != static_cast<int>(pos % 3)) continue;
      const std::uint8_t mask = masks[m];
      b[pos] ^= mask;
      const MapStatus st = decodeMap(b.data(), b.size(), GridParams(), &target, &info);
      b[pos] ^= mask;
      ASSERT_FALSE(st.ok) << "byte " << pos << " ^ " << int(mask) << " accepted";
      ASSERT_FALSE(st.message.empty());
      ++refused;
    }
  }
  EXPECT_EQ(fingerprint(target), before);
  // The large map: 2000 random positions.
  std::vector<std::uint8_t> big = encoded(grid(), info_);
  std::mt19937 rng(5);
  std::uniform_int_distribution<std::size_t> at(0, big.size() - 1);
  for (int i = 0; i < 2000; ++i) {
    const std::size_t pos = at(rng);
    const std::uint8_t mask = static_cast<std::uint8_t>(1u << (i % 8));
    big[pos] ^= mask;
    const MapStatus st = decodeMap(big.data(), big.size(), GridParams(), &target, &info);
    big[pos] ^= mask;
    ASSERT_FALSE(st.ok) << "byte " << pos << " accepted";
    ASSERT_FALSE(st.message.empty());
  }
  EXPECT_EQ(fingerprint(target), before);
  // A flip inside the voxel records is caught by the checksum, and says so.
  big[big.size() / 2] ^= 0x10;
  const MapStatus st = decodeMap(big.data(), big.size(), GridParams(), &target, &info);
  EXPECT_NE(st.message.find("checksum mismatch"), std::string::npos) << st.message;
  std::printf("[test_map_io] %d flips of a %zu-byte map and 2000 of a %zu-byte map refused\n",
              refused, bytes.size(), big.size());
}

TEST_F(MapIo, WrongMagicVersionOrHeaderIsRefused) {
  const std::vector<std::uint8_t> good = encoded(grid(), info_);
  VoxelGrid target = otherGrid();
  const std::vector<std::uint8_t> before = fingerprint(target);
  MapInfo info;
  auto refused = [&](std::vector<std::uint8_t> b, const std::string& why) {
    const MapStatus st = decodeMap(b.data(), b.size(), GridParams(), &target, &info);
    EXPECT_FALSE(st.ok) << why;
    EXPECT_NE(st.message.find(why), std::string::npos) << "'" << st.message << "' lacks " << why;
  };
  std::vector<std::uint8_t> b = good;
  std::memcpy(b.data(), "PCDMAP\0\0", 8);
  reseal(&b);
  refused(b, "bad magic");
  b = good;
  putU32(&b, 8, 2);
  reseal(&b);
  refused(b, "map format version 2; this build reads version 1 only");
  b = good;
  putU32(&b, 8, 0);
  reseal(&b);
  refused(b, "version 0");
  b = good;
  putU32(&b, 12, 72);
  reseal(&b);
  refused(b, "record size");
  b = good;
  putU32(&b, 176, 100000);
  reseal(&b);
  refused(b, "frame id lengths");
  b = good;
  putU32(&b, 76, 6);
  reseal(&b);
  refused(b, "unknown flags");
  b = good;
  putU64(&b, 80, 0x7ff8000000000000ull);  // a NaN in the pose's rotation
  reseal(&b);
  refused(b, "not a rigid transform");
  b = good;
  putU32(&b, 64, 2000000000u);  // the box far beyond any key
  reseal(&b);
  refused(b, "box");
  EXPECT_EQ(fingerprint(target), before);
}

TEST_F(MapIo, HugeCountsAreRefusedBeforeAnyAllocation) {
  const std::vector<std::uint8_t> good = encoded(grid(), info_);
  VoxelGrid target = otherGrid();
  const std::vector<std::uint8_t> before = fingerprint(target);
  MapInfo info;
  for (const std::uint64_t count : {std::uint64_t(1) << 62, ~std::uint64_t(0),
                                    std::uint64_t(grid().numVoxels()) + 1, std::uint64_t(0)}) {
    std::vector<std::uint8_t> b = good;
    putU64(&b, 184, count);
    reseal(&b);
    const MapStatus st = decodeMap(b.data(), b.size(), GridParams(), &target, &info);
    EXPECT_FALSE(st.ok) << count;
    EXPECT_NE(st.message.find("header announces " + std::to_string(count) + " voxels"),
              std::string::npos)
        << st.message;
  }
  // A file of 64 GiB (sparse: nothing is written) is refused by its size, unread.
  const std::string path = dir_.file("huge.ll3dmap");
  {
    const int fd = open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    ASSERT_GE(fd, 0);
    ASSERT_EQ(write(fd, good.data(), 256), 256);
    ASSERT_EQ(ftruncate(fd, off_t(64) << 30), 0);
    close(fd);
  }
  const long long read_before = bytesRead();
  ASSERT_GE(read_before, 0) << "/proc/self/io has no rchar";
  const MapStatus st = loadMap(path, GridParams(), &target, &info);
  const long long read = bytesRead() - read_before;
  EXPECT_FALSE(st.ok);
  EXPECT_NE(st.message.find("more than the largest map"), std::string::npos) << st.message;
  EXPECT_LT(read, 1 << 20) << "bytes read by the refused load";  // unread: its header at most
  EXPECT_EQ(fingerprint(target), before);
}

TEST_F(MapIo, ImplausibleVoxelRecordsAreRefused) {
  // With the checksum resealed: the checks behind it, one record field at a time.
  VoxelGrid small = otherGrid();
  const std::vector<std::uint8_t> good = encoded(small, info_);
  const std::size_t rec = 192 + info_.frame_id.size() + info_.sensor_frame.size();
  VoxelGrid target = largeGrid(1000, 2, Eigen::Vector3d::Zero());
  const std::vector<std::uint8_t> before = fingerprint(target);
  MapInfo info;
  auto refused = [&](std::vector<std::uint8_t> b, const std::string& why) {
    reseal(&b);
    const MapStatus st = decodeMap(b.data(), b.size(), GridParams(), &target, &info);
    EXPECT_FALSE(st.ok) << why;
    EXPECT_NE(st.message.find(why), std::string::npos) << "'" << st.message << "' lacks " << why;
  };
  const std::size_t r3 = rec + 3 * 68;  // the fourth record
  std::vector<std::uint8_t> b = good;
  putF32(&b, r3 + 12, std::nanf(""));
  refused(b, "voxel record 3");
  b = good;
  putF32(&b, r3 + 12, 1e6f);
  refused(b, "max_points_per_voxel");
  b = good;
  putF32(&b, r3 + 16, 3.0f);
  refused(b, "mean outside its voxel");
  b = good;
  putF32(&b, r3 + 28, -1.0f);
  refused(b, "negative variance");
  b = good;
  putF32(&b, r3 + 40, std::numeric_limits<float>::infinity());
  refused(b, "non-finite covariance");
  b = good;
  putF32(&b, r3 + 52, 0.5f);  // a surfel normal no longer of unit length
  putF32(&b, r3 + 56, 0.5f);
  putF32(&b, r3 + 60, 0.5f);
  refused(b, "invalid surfel");
  b = good;
  putU32(&b, r3, 1000000u);  // key x far outside the box
  refused(b, "outside the map's box");
  b = good;
  std::memcpy(b.data() + r3, b.data() + rec, 12);  // the first record's key again
  refused(b, "stored twice");
  EXPECT_EQ(fingerprint(target), before);
}

TEST_F(MapIo, OtherGridParametersAreRefusedNamingTheParameter) {
  const std::string path = dir_.file("map.ll3dmap");
  ASSERT_TRUE(saveMap(path, grid(), info_).ok);
  VoxelGrid target = otherGrid();
  const std::vector<std::uint8_t> before = fingerprint(target);
  MapInfo info;
  GridParams p;
  p.voxel_size = 0.3;
  VoxelGrid target03(p);
  MapStatus st = loadMap(path, p, &target03, &info);
  EXPECT_FALSE(st.ok);
  EXPECT_NE(st.message.find("voxel_size (the map's 0.5, running 0.3)"), std::string::npos)
      << st.message;
  p = GridParams();
  p.max_planarity_ratio = 0.1 + 1e-12;  // differs beyond 6 digits: printed with enough of them
  st = loadMap(path, p, &target, &info);
  EXPECT_FALSE(st.ok);
  EXPECT_NE(st.message.find("max_planarity_ratio (the map's 0.1, running 0.100000000001)"),
            std::string::npos)
      << st.message;
  p = GridParams();
  p.max_points_per_voxel = 200;
  st = loadMap(path, p, &target, &info);
  EXPECT_NE(st.message.find("max_points_per_voxel"), std::string::npos) << st.message;
  p = GridParams();
  p.half_extent_xy = 60.0;
  st = loadMap(path, p, &target, &info);
  EXPECT_NE(st.message.find("half_extent_xy"), std::string::npos) << st.message;
  EXPECT_EQ(fingerprint(target), before);
  // Not a map at all, and no file.
  std::ofstream(dir_.file("text")) << "hello\n";
  st = loadMap(dir_.file("text"), GridParams(), &target, &info);
  EXPECT_NE(st.message.find("truncated"), std::string::npos) << st.message;
  st = loadMap(dir_.file("missing"), GridParams(), &target, &info);
  EXPECT_NE(st.message.find("cannot open"), std::string::npos) << st.message;
  st = loadMap(dir_.path(), GridParams(), &target, &info);
  EXPECT_NE(st.message.find("not a regular file"), std::string::npos) << st.message;
  EXPECT_EQ(fingerprint(target), before);
}

TEST_F(MapIo, AFailedSaveKeepsTheOldFile) {
  const std::string path = dir_.file("map.ll3dmap");
  ASSERT_TRUE(saveMap(path, grid(), info_).ok);
  const std::vector<std::uint8_t> old = readFile(path);
  const VoxelGrid other = otherGrid();

  // 1. The directory is not writable. Root ignores permissions, so then a child process drops
  // to nobody to try.
  ASSERT_EQ(chmod(dir_.path().c_str(), 0555), 0);
  std::string message;
  if (geteuid() != 0) {
    const MapStatus st = saveMap(path, other, info_);
    EXPECT_FALSE(st.ok);
    message = st.message;
  } else {
    int fds[2];
    ASSERT_EQ(pipe(fds), 0);
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      close(fds[0]);
      if (setgid(65534) != 0 || setuid(65534) != 0) _exit(3);
      const MapStatus st = saveMap(path, other, info_);
      const ssize_t w = write(fds[1], st.message.data(), st.message.size());
      _exit(st.ok ? 1 : (w >= 0 ? 0 : 2));
    }
    close(fds[1]);
    char buf[512];
    ssize_t n;
    while ((n = read(fds[0], buf, sizeof(buf))) > 0) message.append(buf, static_cast<size_t>(n));
    close(fds[0]);
    int status = 0;
    ASSERT_EQ(waitpid(pid, &status, 0), pid);
    ASSERT_TRUE(WIFEXITED(status));
    EXPECT_EQ(WEXITSTATUS(status), 0) << "the unprivileged save did not fail as expected";
  }
  EXPECT_NE(message.find("cannot create a temporary file in " + dir_.path()), std::string::npos)
      << message;
  EXPECT_NE(message.find("left as it was"), std::string::npos) << message;
  ASSERT_EQ(chmod(dir_.path().c_str(), 0755), 0);
  EXPECT_EQ(readFile(path), old);

  // 2. The write fails half-way (as on a full disk): a file size limit below the map's size.
  struct rlimit saved;
  ASSERT_EQ(getrlimit(RLIMIT_FSIZE, &saved), 0);
  void (*previous)(int) = signal(SIGXFSZ, SIG_IGN);
  struct rlimit small = saved;
  small.rlim_cur = old.size() / 3;
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &small), 0);
  const MapStatus st = saveMap(path, largeGrid(20000, 4, Eigen::Vector3d::Zero()), info_);
  setrlimit(RLIMIT_FSIZE, &saved);
  signal(SIGXFSZ, previous);
  EXPECT_FALSE(st.ok);
  EXPECT_NE(st.message.find("cannot write"), std::string::npos) << st.message;
  EXPECT_EQ(readFile(path), old);
  // No temporary left behind by either failure.
  EXPECT_TRUE(dir_.others({"map.ll3dmap"}).empty()) << dir_.others({"map.ll3dmap"}).front();
  VoxelGrid loaded;
  MapInfo info;
  EXPECT_TRUE(loadMap(path, GridParams(), &loaded, &info).ok);
  EXPECT_TRUE(bitIdentical(grid(), loaded));

  // 3. No such directory.
  const MapStatus missing = saveMap(dir_.file("no/such/dir/map"), grid(), info_);
  EXPECT_FALSE(missing.ok);
  EXPECT_NE(missing.message.find("cannot create a temporary file"), std::string::npos);
  // 4. An empty frame id is refused before anything is written.
  MapInfo bad = info_;
  bad.frame_id = "";
  const MapStatus no_frame = saveMap(path, grid(), bad);
  EXPECT_FALSE(no_frame.ok);
  EXPECT_NE(no_frame.message.find("frame_id is empty"), std::string::npos) << no_frame.message;
  EXPECT_EQ(readFile(path), old);
}

TEST_F(MapIo, SigkillDuringSavesLeavesAnIntactMap) {
  // A child process saves two large maps alternately, as fast as it can; it is SIGKILLed at
  // random moments. After each kill the file must be exactly one of the two maps, byte for byte.
  const VoxelGrid a = largeGrid(150000, 11, Eigen::Vector3d(12.0, -7.0, 0.0));
  const VoxelGrid b = largeGrid(150000, 12, Eigen::Vector3d(-3.0, 40.0, 0.0));
  const std::vector<std::uint8_t> bytes_a = encoded(a, info_), bytes_b = encoded(b, info_);
  ASSERT_NE(bytes_a, bytes_b);
  const std::string path = dir_.file("map.ll3dmap");
  ASSERT_TRUE(writeFileAtomically(path, bytes_a).ok);

  // Measure one save so that the kills spread over a few saves.
  auto t0 = Clock::now();
  ASSERT_TRUE(writeFileAtomically(path, bytes_b).ok);
  const double save_ms = msSince(t0);
  std::printf("[test_map_io] one save of %zu voxels, %zu bytes: %.1f ms (write + 2 fsyncs)\n",
              b.numVoxels(), bytes_b.size(), save_ms);

  std::mt19937 rng(17);
  int mid_save = 0;
  // At least 12 kills, and on until two of them landed inside a save (the writer spends most of
  // its time saving; a slow machine only changes how many kills that takes, up to kMaxKills).
  const int kKills = 12, kMaxKills = 200;
  std::vector<std::string> children;  // "<pid>-" of every killed writer
  int kills = 0;
  for (int k = 0; k < kMaxKills && (k < kKills || mid_save < 2); ++k, ++kills) {
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    children.push_back(std::to_string(pid) + "-");
    if (pid == 0) {
      // Bounded, in case the parent dies first.
      const auto end = Clock::now() + std::chrono::seconds(60);
      for (int i = 0; Clock::now() < end; ++i) writeFileAtomically(path, i % 2 ? bytes_a : bytes_b);
      _exit(0);
    }
    const double wait_ms =
        std::uniform_real_distribution<double>(0.5, 3.0)(rng) * std::max(save_ms, 5.0);
    usleep(static_cast<useconds_t>(wait_ms * 1000.0));
    ASSERT_EQ(kill(pid, SIGKILL), 0);
    int status = 0;
    ASSERT_EQ(waitpid(pid, &status, 0), pid);
    ASSERT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGKILL);
    // A temporary of this child means the kill landed inside a save. (A stray of an earlier
    // child may remain if this one was killed before its first save cleaned it up.)
    const std::string prefix = ".map.ll3dmap.tmp-";
    for (const std::string& s : dir_.others({"map.ll3dmap"})) {
      ASSERT_EQ(s.rfind(prefix, 0), 0u) << s;
      const std::string rest = s.substr(prefix.size());
      EXPECT_TRUE(std::any_of(children.begin(), children.end(), [&](const std::string& c) {
        return rest.rfind(c, 0) == 0;
      })) << s;
      if (rest.rfind(children.back(), 0) == 0) ++mid_save;
    }
    const std::vector<std::uint8_t> now = readFile(path);
    ASSERT_TRUE(now == bytes_a || now == bytes_b) << "kill " << k << ": the map is neither";
    VoxelGrid loaded;
    MapInfo info;
    const MapStatus st = loadMap(path, GridParams(), &loaded, &info);
    ASSERT_TRUE(st.ok) << st.message;
  }
  std::printf("[test_map_io] %d of %d SIGKILLs landed inside a save; the map stayed intact\n",
              mid_save, kills);
  EXPECT_GE(mid_save, 2) << "in " << kills << " kills";
  // The next save removes the temporaries of the dead writers.
  ASSERT_TRUE(writeFileAtomically(path, bytes_a).ok);
  EXPECT_TRUE(dir_.others({"map.ll3dmap"}).empty());
}

TEST_F(MapIo, StaleTemporariesOfLiveWritersAreKept) {
  const std::string path = dir_.file("map.ll3dmap");
  // pid 1 exists (init); "x" is no pid: both are left alone. Our own pid is ours: kept too.
  for (const std::string& n :
       {std::string(".map.ll3dmap.tmp-1-abcdef"), std::string(".map.ll3dmap.tmp-x-abcdef"),
        ".map.ll3dmap.tmp-" + std::to_string(getpid()) + "-abcdef"}) {
    std::ofstream(dir_.file(n)) << "partial";
  }
  ASSERT_TRUE(saveMap(path, otherGrid(), info_).ok);
  EXPECT_EQ(dir_.others({"map.ll3dmap"}).size(), 3u);
}

TEST_F(MapIo, SurfelPcdReadsBackWithPcl) {
  const std::string path = dir_.file("surfels.pcd");
  const MapStatus st = exportSurfelsPcd(path, grid(), "grid");
  ASSERT_TRUE(st.ok) << st.message;
  pcl::PointCloud<pcl::PointNormal> cloud;
  ASSERT_EQ(pcl::io::loadPCDFile(path, cloud), 0);
  ASSERT_EQ(cloud.size(), grid().numSurfels());
  EXPECT_EQ(cloud.width, grid().numSurfels());
  EXPECT_EQ(cloud.height, 1u);
  // In storage order: each point is its voxel's mean projected onto its surfel, normal as stored.
  std::size_t i = 0;
  for (const VoxelMoments& m : grid().allVoxels()) {
    if (!m.has_surfel) continue;
    const pcl::PointNormal& p = cloud[i++];
    const auto plane = grid().surfelPlaneAt(m.mean);
    ASSERT_TRUE(plane);
    const Eigen::Vector3d n = plane->head<3>();
    const Eigen::Vector3d expected = m.mean - (n.dot(m.mean) - (*plane)[3]) * n;
    ASSERT_LT((Eigen::Vector3d(p.x, p.y, p.z) - expected).norm(), 1e-4) << i;
    ASSERT_EQ(Eigen::Vector3f(p.normal_x, p.normal_y, p.normal_z), n.cast<float>()) << i;
  }
  EXPECT_EQ(i, cloud.size());
  // The comment with the frame does not bother PCL; an empty grid exports an empty cloud.
  const std::string empty_path = dir_.file("empty.pcd");
  ASSERT_TRUE(exportSurfelsPcd(empty_path, VoxelGrid(), "grid").ok);
  pcl::PCLPointCloud2 blob;
  EXPECT_EQ(pcl::io::loadPCDFile(empty_path, blob), 0);
  EXPECT_EQ(blob.width * blob.height, 0u);
}

TEST_F(MapIo, Figures) {
  // Save/load times of the drive's map and of a large synthetic one (printed, not asserted).
  for (const bool large : {false, true}) {
    const VoxelGrid big = large ? largeGrid(300000, 21, Eigen::Vector3d::Zero()) : VoxelGrid();
    const VoxelGrid& g = large ? big : grid();
    const std::string path = dir_.file("figures.ll3dmap");
    auto t0 = Clock::now();
    const MapSnapshot snap = snapshotOf(g);
    const double snapshot_ms = msSince(t0);
    t0 = Clock::now();
    std::vector<std::uint8_t> bytes;
    ASSERT_TRUE(encodeMap(snap, info_, &bytes).ok);
    const double encode_ms = msSince(t0);
    t0 = Clock::now();
    ASSERT_TRUE(writeFileAtomically(path, bytes).ok);
    const double write_ms = msSince(t0);
    VoxelGrid loaded;
    MapInfo info;
    t0 = Clock::now();
    ASSERT_TRUE(loadMap(path, GridParams(), &loaded, &info).ok);
    const double load_ms = msSince(t0);
    std::printf(
        "[test_map_io] %s map: %zu voxels, %zu surfels, %zu bytes; snapshot %.1f ms, "
        "encode %.1f ms, write+fsync %.1f ms, load %.1f ms\n",
        large ? "synthetic" : "drive", g.numVoxels(), g.numSurfels(), bytes.size(), snapshot_ms,
        encode_ms, write_ms, load_ms);
    EXPECT_EQ(bytes, encoded(g, info_));
  }
}
