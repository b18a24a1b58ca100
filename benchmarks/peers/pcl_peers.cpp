// ll3d_pcl_peers: PCL's registration run as a scan-to-scan LiDAR odometry, the way PCL users
// build one, over the sweeps that dump_bag.py wrote (NNNNNN.npy, float32 N×3, and stamps.npy):
// each sweep is voxel-grid downsampled, then registered to the previous sweep (downsampled; for
// NDT at full resolution) by point-to-plane ICP, GICP or NDT from a constant-velocity guess (the
// previous step). Part of the
// peer comparison (benchmarks/peers/run_peers.py); not linked to ll3d_aligner.
//
// Writes the poses (TUM 'stamp tx ty tz qx qy qz qw', world_from_cloud with the first sweep at the
// origin) and one line per sweep with the milliseconds of downsample + (normals) + registration +
// the target update, timed around exactly that (file reading and the copy into a pcl::PointCloud
// are outside, as readPointCloud2 is outside the timing of ll3d_align_bag).
#include <pcl/common/io.h>
#include <pcl/features/normal_3d.h>
#include <pcl/filters/voxel_grid.h>
#include <pcl/point_types.h>
#include <pcl/registration/gicp.h>
#include <pcl/registration/icp.h>
#include <pcl/registration/ndt.h>
#include <pcl/search/kdtree.h>

#include <Eigen/Geometry>
#include <cctype>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>
#include <utility>
#include <vector>

using Clock = std::chrono::steady_clock;

namespace {

void usage() {
  std::fprintf(
      stderr,
      "usage: ll3d_pcl_peers {icp_pt2pl|gicp|ndt} SWEEPS_DIR OUT.tum TIMES.txt\n"
      "                      [--leaf 0.5] [--max-sweeps N] [--max-seconds S]\n"
      "  SWEEPS_DIR: NNNNNN.npy (float32 or float64, N x 3) and stamps.npy (dump_bag.py)\n"
      "  --leaf: voxel-grid leaf [m]; --max-sweeps / --max-seconds: stop after that many\n"
      "  sweeps or once the timed total exceeds S seconds (the poses written so far stay)\n");
}

/// The array of a .npy file (format 1.0/2.0/3.0, little-endian float32 or float64, C order) as
/// doubles; `cols` is the second dimension (1 for a vector). Empty string on success.
std::string readNpy(const std::string& path, std::vector<double>* out, std::size_t* rows,
                    std::size_t* cols) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return "cannot open " + path;
  char magic[8];
  if (!f.read(magic, 8) || std::memcmp(magic, "\x93NUMPY", 6) != 0) return path + ": not a .npy";
  std::uint32_t header_len = 0;
  if (magic[6] == 1) {
    unsigned char b[2];
    if (!f.read(reinterpret_cast<char*>(b), 2)) return path + ": truncated";
    header_len = b[0] | (b[1] << 8);
  } else {
    unsigned char b[4];
    if (!f.read(reinterpret_cast<char*>(b), 4)) return path + ": truncated";
    header_len = b[0] | (b[1] << 8) | (b[2] << 16) | (static_cast<std::uint32_t>(b[3]) << 24);
  }
  std::string header(header_len, '\0');
  if (!f.read(header.data(), header_len)) return path + ": truncated header";
  const bool f4 = header.find("'<f4'") != std::string::npos;
  const bool f8 = header.find("'<f8'") != std::string::npos;
  if (!f4 && !f8) return path + ": expected dtype <f4 or <f8: " + header;
  if (header.find("'fortran_order': False") == std::string::npos)
    return path + ": Fortran order not supported";
  const auto s = header.find("'shape': (");
  if (s == std::string::npos) return path + ": no shape";
  char* end = nullptr;
  *rows = std::strtoull(header.c_str() + s + 10, &end, 10);
  *cols = 1;
  if (*end == ',' && end[1] == ' ' && std::isdigit(static_cast<unsigned char>(end[2])))
    *cols = std::strtoull(end + 2, &end, 10);
  const std::size_t n = *rows * *cols;
  out->resize(n);
  if (f8) {
    if (!f.read(reinterpret_cast<char*>(out->data()), static_cast<std::streamsize>(8 * n)))
      return path + ": truncated data";
  } else {
    std::vector<float> tmp(n);
    if (!f.read(reinterpret_cast<char*>(tmp.data()), static_cast<std::streamsize>(4 * n)))
      return path + ": truncated data";
    for (std::size_t i = 0; i < n; ++i) (*out)[i] = tmp[i];
  }
  return "";
}

using Cloud = pcl::PointCloud<pcl::PointXYZ>;
using NormalCloud = pcl::PointCloud<pcl::PointNormal>;

Cloud::Ptr downsample(const Cloud::ConstPtr& in, float leaf) {
  Cloud::Ptr out(new Cloud);
  pcl::VoxelGrid<pcl::PointXYZ> vg;
  vg.setLeafSize(leaf, leaf, leaf);
  vg.setInputCloud(in);
  vg.filter(*out);
  return out;
}

/// The downsampled sweep with normals from its 20 nearest neighbours (the target of the next
/// point-to-plane step needs them; the source's are carried along by the PointNormal type).
NormalCloud::Ptr withNormals(const Cloud::ConstPtr& pts) {
  pcl::PointCloud<pcl::Normal> normals;
  pcl::NormalEstimation<pcl::PointXYZ, pcl::Normal> ne;
  ne.setInputCloud(pts);
  ne.setSearchMethod(
      pcl::search::KdTree<pcl::PointXYZ>::Ptr(new pcl::search::KdTree<pcl::PointXYZ>));
  ne.setKSearch(20);
  ne.compute(normals);
  NormalCloud::Ptr out(new NormalCloud);
  pcl::concatenateFields(*pts, normals, *out);
  // Points whose neighbourhood gave no normal (NaN) would poison the least-squares step.
  NormalCloud::Ptr finite(new NormalCloud);
  finite->reserve(out->size());
  for (const pcl::PointNormal& p : *out)
    if (std::isfinite(p.normal_x)) finite->push_back(p);
  return finite;
}

/// One registration method behind a common interface: register `raw` (the sweep) against the
/// previous sweep from `guess` (previous_from_current) and keep it as the next target.
class ScanToScan {
 public:
  ScanToScan(std::string method, float leaf) : method_(std::move(method)), leaf_(leaf) {
    // Settings as PCL's tutorials and typical LiDAR odometry code use them: correspondences up
    // to 1 m (the constant-velocity guess is within a few cm), at most 50 iterations; NDT with
    // the tutorial's resolution 1 m, step 0.1 and 35 iterations. The tutorial's epsilon 0.01
    // is compared with the squared translation of a step in PCL 1.13 and so ends NDT after its
    // first 0.1 m step; 1e-4 is the tutorial's 1 cm.
    icp_.setMaxCorrespondenceDistance(1.0);
    icp_.setMaximumIterations(50);
    icp_.setTransformationEpsilon(1e-8);
    icp_.setEuclideanFitnessEpsilon(1e-6);
    gicp_.setMaxCorrespondenceDistance(1.0);
    gicp_.setMaximumIterations(50);
    ndt_.setResolution(1.0f);
    ndt_.setStepSize(0.1);
    ndt_.setTransformationEpsilon(1e-4);
    ndt_.setMaximumIterations(35);
  }

  bool valid() const { return method_ == "icp_pt2pl" || method_ == "gicp" || method_ == "ndt"; }

  /// Returns previous_from_current (identity for the first sweep); `points` = downsampled size.
  Eigen::Matrix4f step(const Cloud::ConstPtr& raw, const Eigen::Matrix4f& guess, bool* converged,
                       std::size_t* points) {
    const Cloud::Ptr ds = downsample(raw, leaf_);
    *points = ds->size();
    *converged = true;
    Eigen::Matrix4f T = Eigen::Matrix4f::Identity();
    if (method_ == "icp_pt2pl") {
      const NormalCloud::Ptr src = withNormals(ds);
      if (prev_n_) {
        NormalCloud aligned;
        icp_.setInputSource(src);
        icp_.setInputTarget(prev_n_);
        icp_.align(aligned, guess);
        *converged = icp_.hasConverged();
        T = icp_.getFinalTransformation();
      }
      prev_n_ = src;
    } else if (method_ == "gicp") {
      if (prev_) {
        Cloud aligned;
        gicp_.setInputSource(ds);
        gicp_.setInputTarget(prev_);
        gicp_.align(aligned, guess);
        *converged = gicp_.hasConverged();
        T = gicp_.getFinalTransformation();
      }
    } else {
      // NDT's target is the previous sweep at full resolution, as in PCL's NDT tutorial: a
      // downsampled target leaves most 1 m cells below the 6 points a cell needs for its normal
      // distribution. Only the source is downsampled.
      if (prev_raw_) {
        Cloud aligned;
        ndt_.setInputSource(ds);
        ndt_.setInputTarget(prev_raw_);
        ndt_.align(aligned, guess);
        *converged = ndt_.hasConverged();
        T = ndt_.getFinalTransformation();
      }
      prev_raw_ = raw;
    }
    prev_ = ds;
    return T;
  }

 private:
  std::string method_;
  float leaf_;
  Cloud::Ptr prev_;
  Cloud::ConstPtr prev_raw_;
  NormalCloud::Ptr prev_n_;
  pcl::IterativeClosestPointWithNormals<pcl::PointNormal, pcl::PointNormal> icp_;
  pcl::GeneralizedIterativeClosestPoint<pcl::PointXYZ, pcl::PointXYZ> gicp_;
  pcl::NormalDistributionsTransform<pcl::PointXYZ, pcl::PointXYZ> ndt_;
};

}  // namespace

int main(int argc, char** argv) {
  if (argc < 5) {
    usage();
    return 2;
  }
  const std::string method = argv[1], dir = argv[2], out_tum = argv[3], out_times = argv[4];
  float leaf = 0.5f;
  long max_sweeps = -1;
  double max_seconds = -1.0;
  for (int i = 5; i < argc; ++i) {
    const std::string a = argv[i];
    if (i + 1 >= argc) {
      usage();
      return 2;
    }
    if (a == "--leaf")
      leaf = std::strtof(argv[++i], nullptr);
    else if (a == "--max-sweeps")
      max_sweeps = std::strtol(argv[++i], nullptr, 10);
    else if (a == "--max-seconds")
      max_seconds = std::strtod(argv[++i], nullptr);
    else {
      usage();
      return 2;
    }
  }
  ScanToScan odom(method, leaf);
  if (!odom.valid() || !(leaf > 0.f)) {
    usage();
    return 2;
  }
  std::vector<double> stamps;
  std::size_t n = 0, cols = 0;
  if (const std::string e = readNpy(dir + "/stamps.npy", &stamps, &n, &cols); !e.empty()) {
    std::fprintf(stderr, "ll3d_pcl_peers: %s\n", e.c_str());
    return 1;
  }
  if (max_sweeps >= 0 && static_cast<std::size_t>(max_sweeps) < n) n = max_sweeps;
  std::ofstream tum(out_tum), times(out_times);
  if (!tum || !times) {
    std::fprintf(stderr, "ll3d_pcl_peers: cannot write %s or %s\n", out_tum.c_str(),
                 out_times.c_str());
    return 1;
  }
  tum.precision(9);
  times.precision(6);
  Eigen::Matrix4f world = Eigen::Matrix4f::Identity(), delta = Eigen::Matrix4f::Identity();
  std::vector<double> xyz;
  double timed = 0.0;
  std::size_t done = 0, not_converged = 0, points_sum = 0;
  const auto t_start = Clock::now();
  for (std::size_t k = 0; k < n; ++k) {
    char name[32];
    std::snprintf(name, sizeof(name), "/%06zu.npy", k);
    std::size_t rows = 0;
    if (const std::string e = readNpy(dir + name, &xyz, &rows, &cols); !e.empty() || cols != 3) {
      std::fprintf(stderr, "ll3d_pcl_peers: %s\n", e.empty() ? "expected N x 3" : e.c_str());
      return 1;
    }
    Cloud::Ptr raw(new Cloud);
    raw->reserve(rows);
    for (std::size_t i = 0; i < rows; ++i)
      raw->push_back(pcl::PointXYZ(static_cast<float>(xyz[3 * i]),
                                   static_cast<float>(xyz[3 * i + 1]),
                                   static_cast<float>(xyz[3 * i + 2])));
    bool converged = true;
    std::size_t points = 0;
    const auto t0 = Clock::now();
    const Eigen::Matrix4f step = odom.step(raw, delta, &converged, &points);
    const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    if (k > 0) delta = step;  // constant velocity: the next guess is this step
    world = world * step;
    not_converged += converged ? 0 : 1;
    points_sum += points;
    timed += ms / 1e3;
    ++done;
    const Eigen::Quaternionf q(world.block<3, 3>(0, 0));
    tum << stamps[k] << ' ' << world(0, 3) << ' ' << world(1, 3) << ' ' << world(2, 3) << ' '
        << q.x() << ' ' << q.y() << ' ' << q.z() << ' ' << q.w() << '\n';
    times << ms << '\n';
    if (max_seconds > 0.0 && timed > max_seconds) break;
  }
  const double wall = std::chrono::duration<double>(Clock::now() - t_start).count();
  // One JSON line on stdout for run_peers.py.
  std::printf(
      "{\"method\": \"%s\", \"leaf\": %.3f, \"sweeps\": %zu, \"of\": %zu, \"not_converged\": %zu, "
      "\"points_after_downsample_mean\": %.0f, \"timed_s\": %.3f, \"loop_wall_s\": %.3f, "
      "\"threads\": 1}\n",
      method.c_str(), leaf, done, static_cast<std::size_t>(stamps.size()), not_converged,
      done ? static_cast<double>(points_sum) / done : 0.0, timed, wall);
  return 0;
}
