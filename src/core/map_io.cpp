// Map file format, version 1. Every number is little-endian; offsets in bytes.
//
//     0    8  magic "LL3DMAP\0"
//     8    4  u32 format version (1)
//    12    4  u32 voxel record size (68)
//    16   40  grid parameters, f64: voxel_size, half_extent_xy, z_min, z_max, max_planarity_ratio
//    56    8  grid parameters, i32: min_points, max_points_per_voxel
//    64   12  i32 key of the box's minimum corner (x, y, z): the ring buffer's window
//    76    4  u32 flags: bit 0 = the pose below is valid; other bits 0
//    80   96  f64 grid_from_sensor: rotation row-major (9), translation (3)
//   176    4  u32 length of frame_id (1..1024)
//   180    4  u32 length of sensor_frame (0..1024)
//   184    8  u64 voxel count N
//   192       frame_id, sensor_frame (bytes, no terminator)
//             N voxel records of 68 bytes: i32 key[3]; f32 count; f32 mean[3] (relative to the
//             voxel centre); f32 covariance xx xy xz yy yz zz; f32 surfel normal[3] and offset
//             (local coordinates, normal NaN = no surfel): the grid's own floats, so a loaded
//             grid is bit-identical to the saved one (VoxelGrid::StoredVoxel)
//   end-4  4  u32 CRC-32 of every byte before it
//
// Loading trusts nothing before it has been checked: the file size against the largest map of
// the running parameters before the read buffer is allocated, the announced sizes against the
// bytes there, the checksum, then every field; only a grid that passed all of it replaces the
// caller's.
#include "ll3d_aligner/core/map_io.hpp"

#include <Eigen/SVD>

#include <dirent.h>
#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <iomanip>
#include <sstream>
#include <type_traits>

namespace ll3d_aligner {
namespace {

constexpr char kMagic[8] = {'L', 'L', '3', 'D', 'M', 'A', 'P', '\0'};
constexpr std::size_t kFixedHeader = 192;
constexpr std::size_t kRecordSize = 68;
constexpr std::size_t kChecksumSize = 4;
constexpr std::uint32_t kMaxFrameLength = 1024;
constexpr std::uint32_t kFlagPose = 1u;

// ---- little-endian encoding, independent of the host's byte order ----
// memcpy of the value, byte-swapped on a big-endian host (a no-op on x86/ARM).
template <typename T>
void putLE(std::uint8_t* p, T v) {
  static_assert(std::is_trivially_copyable<T>::value, "plain values only");
  std::memcpy(p, &v, sizeof(T));
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
  std::reverse(p, p + sizeof(T));
#endif
}
template <typename T>
T getLE(const std::uint8_t* p) {
  std::uint8_t b[sizeof(T)];
  std::memcpy(b, p, sizeof(T));
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
  std::reverse(b, b + sizeof(T));
#endif
  T v;
  std::memcpy(&v, b, sizeof(T));
  return v;
}

// Appends to a buffer sized beforehand (no reallocation, no per-byte push_back).
class Writer {
 public:
  explicit Writer(std::uint8_t* p) : p_(p) {}
  void bytes(const void* b, std::size_t n) {
    std::memcpy(p_, b, n);
    p_ += n;
  }
  template <typename T>
  void put(T v) {
    putLE(p_, v);
    p_ += sizeof(T);
  }

 private:
  std::uint8_t* p_;
};

// Reads at fixed offsets; the caller has checked that [offset, offset + width) is inside.
std::uint32_t getU32(const std::uint8_t* p) { return getLE<std::uint32_t>(p); }
std::uint64_t getU64(const std::uint8_t* p) { return getLE<std::uint64_t>(p); }
std::int32_t getI32(const std::uint8_t* p) { return getLE<std::int32_t>(p); }
float getF32(const std::uint8_t* p) { return getLE<float>(p); }
double getF64(const std::uint8_t* p) { return getLE<double>(p); }

// Key of the box's minimum corner (the origin is an exact multiple of the voxel size).
Eigen::Vector3i boxKey(const VoxelGrid& g) {
  const Eigen::Vector3d k = g.localOrigin() / g.voxelSize();
  return Eigen::Vector3i(static_cast<int>(std::lround(k.x())), static_cast<int>(std::lround(k.y())),
                         static_cast<int>(std::lround(k.z())));
}

// Voxel slots of the box of `p` (as VoxelGrid's constructor sizes it), as a double: no overflow.
double boxSlots(const GridParams& p) {
  const double n = 2.0 * std::ceil(p.half_extent_xy / p.voxel_size);
  const double nz = std::ceil(p.z_max / p.voxel_size) - std::floor(p.z_min / p.voxel_size);
  return n * n * nz;
}

std::string checkFrameId(const std::string& f, bool may_be_empty, const char* what) {
  if (f.empty() && !may_be_empty) return std::string(what) + " is empty";
  if (f.size() > kMaxFrameLength) {
    return std::string(what) + " is longer than " + std::to_string(kMaxFrameLength) + " bytes";
  }
  for (const char c : f) {
    if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) {
      return std::string(what) + " holds a control character";
    }
  }
  return "";
}

// "a" and "b" printed so that different values never print the same.
std::string differing(double a, double b) {
  for (int digits = 6; digits <= 17; ++digits) {
    std::ostringstream sa, sb;
    sa << std::setprecision(digits) << a;
    sb << std::setprecision(digits) << b;
    if (sa.str() != sb.str() || digits == 17)
      return "the map's " + sa.str() + ", running " + sb.str();
  }
  return "";
}

// The map's grid parameters against the running ones; "" when equal. The running parameters win
// by refusal, not by adoption: the nodelet's parameters are its configuration, and a map made at
// another voxel size, box or surfel rule would silently change it.
std::string compareParams(const GridParams& file, const GridParams& run) {
  const struct {
    const char* name;
    double file, run;
  } fields[] = {
      {"voxel_size", file.voxel_size, run.voxel_size},
      {"half_extent_xy", file.half_extent_xy, run.half_extent_xy},
      {"z_min", file.z_min, run.z_min},
      {"z_max", file.z_max, run.z_max},
      {"max_planarity_ratio", file.max_planarity_ratio, run.max_planarity_ratio},
      {"min_points", static_cast<double>(file.min_points), static_cast<double>(run.min_points)},
      {"max_points_per_voxel", static_cast<double>(file.max_points_per_voxel),
       static_cast<double>(run.max_points_per_voxel)},
  };
  for (const auto& f : fields) {
    // Bitwise equality of the doubles: NaN in a file is a difference too.
    if (std::memcmp(&f.file, &f.run, sizeof(double)) != 0) {
      return std::string("the map was made with another ") + f.name + " (" +
             differing(f.file, f.run) + "): refusing it; run with the map's value or move the " +
             "file away";
    }
  }
  return "";
}

// Why a stored voxel cannot come from VoxelGrid::insert/setVoxel under `p`; "" when it can.
std::string checkVoxel(const VoxelGrid::StoredVoxel& v, const GridParams& p) {
  if (!std::isfinite(v.count) || !(v.count > 0.f) ||
      v.count > static_cast<float>(p.max_points_per_voxel)) {
    return "count " + std::to_string(v.count) + " is not in (0, max_points_per_voxel]";
  }
  // The mean of points inside a voxel lies within ±s/2 of its centre; ±s leaves room for float
  // rounding and still refuses garbage.
  const float s = static_cast<float>(p.voxel_size);
  if (!v.mean.allFinite() || v.mean.cwiseAbs().maxCoeff() > s) return "mean outside its voxel";
  for (const float c : v.cov) {
    if (!std::isfinite(c)) return "non-finite covariance";
  }
  if (v.cov[0] < 0.f || v.cov[3] < 0.f || v.cov[5] < 0.f) return "negative variance";
  if (std::isnan(v.surfel.normal.x())) return "";
  if (!v.surfel.normal.allFinite() || !std::isfinite(v.surfel.offset) ||
      std::fabs(v.surfel.normal.norm() - 1.f) > 1e-3f) {
    return "invalid surfel (normal not unit or offset not finite)";
  }
  if (v.count < static_cast<float>(p.min_points)) return "surfel with fewer than min_points";
  return "";
}

const std::array<std::array<std::uint32_t, 256>, 8>& crcTables() {
  // Slicing-by-8 tables of the reflected polynomial 0xEDB88320 (built once, thread-safe static).
  static const auto tables = [] {
    std::array<std::array<std::uint32_t, 256>, 8> t{};
    for (std::uint32_t i = 0; i < 256; ++i) {
      std::uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      t[0][i] = c;
    }
    for (std::uint32_t i = 0; i < 256; ++i) {
      for (int s = 1; s < 8; ++s) t[s][i] = (t[s - 1][i] >> 8) ^ t[0][t[s - 1][i] & 0xffu];
    }
    return t;
  }();
  return tables;
}

std::string errnoText(int e) { return std::strerror(e); }

std::string dirOf(const std::string& path) {
  const std::size_t slash = path.rfind('/');
  if (slash == std::string::npos) return ".";
  return slash == 0 ? "/" : path.substr(0, slash);
}

std::string baseOf(const std::string& path) {
  const std::size_t slash = path.rfind('/');
  return slash == std::string::npos ? path : path.substr(slash + 1);
}

std::string tempPrefix(const std::string& base) { return "." + base + ".tmp-"; }

// A save killed between creating its temporary and renaming it leaves the temporary behind; its
// name holds the writer's pid, so one whose writer no longer exists is garbage. (Never the map:
// loading opens the map's own name only.)
void removeStaleTemporaries(const std::string& dir, const std::string& base) {
  DIR* d = opendir(dir.c_str());
  if (d == nullptr) return;
  const std::string prefix = tempPrefix(base);
  while (const dirent* e = readdir(d)) {
    const std::string name = e->d_name;
    if (name.compare(0, prefix.size(), prefix) != 0) continue;
    const std::size_t dash = name.find('-', prefix.size());
    if (dash == std::string::npos || dash == prefix.size() || dash - prefix.size() > 9) continue;
    const std::string digits = name.substr(prefix.size(), dash - prefix.size());
    if (digits.find_first_not_of("0123456789") != std::string::npos) continue;
    const pid_t pid = static_cast<pid_t>(std::stol(digits));
    if (pid <= 0 || pid == getpid()) continue;
    if (kill(pid, 0) == -1 && errno == ESRCH) unlink((dir + "/" + name).c_str());
  }
  closedir(d);
}

bool writeAll(int fd, const std::uint8_t* p, std::size_t n) {
  while (n > 0) {
    const ssize_t w = write(fd, p, n);
    if (w < 0) {
      if (errno == EINTR) continue;
      return false;
    }
    p += w;
    n -= static_cast<std::size_t>(w);
  }
  return true;
}

}  // namespace

std::uint32_t crc32(const std::uint8_t* d, std::size_t n, std::uint32_t crc) {
  const auto& t = crcTables();
  crc = ~crc;
  while (n >= 8) {
    const std::uint32_t a = crc ^ getU32(d), b = getU32(d + 4);
    crc = t[7][a & 0xffu] ^ t[6][(a >> 8) & 0xffu] ^ t[5][(a >> 16) & 0xffu] ^ t[4][a >> 24] ^
          t[3][b & 0xffu] ^ t[2][(b >> 8) & 0xffu] ^ t[1][(b >> 16) & 0xffu] ^ t[0][b >> 24];
    d += 8;
    n -= 8;
  }
  while (n-- > 0) crc = t[0][(crc ^ *d++) & 0xffu] ^ (crc >> 8);
  return ~crc;
}

MapSnapshot snapshotOf(const VoxelGrid& grid) {
  MapSnapshot s;
  s.params = grid.params();
  s.box_key = boxKey(grid);
  s.voxels = grid.storedVoxels();
  s.surfels = grid.numSurfels();
  return s;
}

MapStatus encodeMap(const VoxelGrid& grid, const MapInfo& info, std::vector<std::uint8_t>* out) {
  return encodeMap(snapshotOf(grid), info, out);
}

MapStatus encodeMap(const MapSnapshot& snap, const MapInfo& info, std::vector<std::uint8_t>* out) {
  MapStatus st;
  out->clear();
  for (const std::string& err : {checkFrameId(info.frame_id, false, "frame_id"),
                                 checkFrameId(info.sensor_frame, true, "sensor_frame")}) {
    if (!err.empty()) {
      st.message = "cannot save the map: " + err;
      return st;
    }
  }
  const std::vector<VoxelGrid::StoredVoxel>& voxels = snap.voxels;
  out->resize(kFixedHeader + info.frame_id.size() + info.sensor_frame.size() +
              voxels.size() * kRecordSize + kChecksumSize);
  Writer w(out->data());
  w.bytes(kMagic, sizeof(kMagic));
  w.put(kMapFormatVersion);
  w.put(static_cast<std::uint32_t>(kRecordSize));
  const GridParams& p = snap.params;
  w.put(p.voxel_size);
  w.put(p.half_extent_xy);
  w.put(p.z_min);
  w.put(p.z_max);
  w.put(p.max_planarity_ratio);
  w.put(static_cast<std::int32_t>(p.min_points));
  w.put(static_cast<std::int32_t>(p.max_points_per_voxel));
  for (int i = 0; i < 3; ++i) w.put(static_cast<std::int32_t>(snap.box_key[i]));
  w.put(info.has_pose ? kFlagPose : 0u);
  const Eigen::Matrix3d R = info.grid_from_sensor.linear();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) w.put(R(r, c));
  }
  for (int i = 0; i < 3; ++i) w.put(info.grid_from_sensor.translation()[i]);
  w.put(static_cast<std::uint32_t>(info.frame_id.size()));
  w.put(static_cast<std::uint32_t>(info.sensor_frame.size()));
  w.put(static_cast<std::uint64_t>(voxels.size()));
  w.bytes(info.frame_id.data(), info.frame_id.size());
  w.bytes(info.sensor_frame.data(), info.sensor_frame.size());
  for (const VoxelGrid::StoredVoxel& v : voxels) {
    for (int i = 0; i < 3; ++i) w.put(static_cast<std::int32_t>(v.key[i]));
    w.put(v.count);
    for (int i = 0; i < 3; ++i) w.put(v.mean[i]);
    for (const float c : v.cov) w.put(c);
    for (int i = 0; i < 3; ++i) w.put(v.surfel.normal[i]);
    w.put(v.surfel.offset);
  }
  w.put(crc32(out->data(), out->size() - kChecksumSize));
  st.ok = true;
  st.voxels = voxels.size();
  st.bytes = out->size();
  return st;
}

MapStatus decodeMap(const std::uint8_t* data, std::size_t size, const GridParams& params,
                    VoxelGrid* grid, MapInfo* info) {
  MapStatus st;
  st.bytes = size;
  auto fail = [&st](const std::string& m) {
    st.message = m;
    return st;
  };
  const std::string running = validate(params);
  if (!running.empty()) return fail("the running grid parameters are invalid: " + running);
  if (data == nullptr || size < kFixedHeader + kChecksumSize) {
    return fail("truncated: " + std::to_string(size) + " bytes, less than the " +
                std::to_string(kFixedHeader + kChecksumSize) + " of an empty map");
  }
  if (std::memcmp(data, kMagic, sizeof(kMagic)) != 0) {
    return fail("not an ll3d_aligner map file (bad magic)");
  }
  const std::uint32_t version = getU32(data + 8);
  if (version != kMapFormatVersion) {
    return fail("map format version " + std::to_string(version) + "; this build reads version " +
                std::to_string(kMapFormatVersion) + " only");
  }
  if (getU32(data + 12) != kRecordSize) {
    return fail("voxel record size " + std::to_string(getU32(data + 12)) + " instead of " +
                std::to_string(kRecordSize) + ": corrupt header");
  }
  const std::uint32_t frame_len = getU32(data + 176), sensor_len = getU32(data + 180);
  if (frame_len == 0 || frame_len > kMaxFrameLength || sensor_len > kMaxFrameLength) {
    return fail("frame id lengths " + std::to_string(frame_len) + "/" + std::to_string(sensor_len) +
                " out of range: corrupt header");
  }
  // The voxel count against the bytes that are there, before anything is sized from it.
  const std::uint64_t count = getU64(data + 184);
  const std::size_t fixed = kFixedHeader + frame_len + sensor_len + kChecksumSize;
  if (size < fixed || (size - fixed) % kRecordSize != 0 || (size - fixed) / kRecordSize != count) {
    std::ostringstream m;
    m << "the file is " << size << " bytes but its header announces " << count
      << " voxels: truncated or corrupt";
    return fail(m.str());
  }
  const std::uint32_t stored_crc = getU32(data + size - kChecksumSize);
  const std::uint32_t crc = crc32(data, size - kChecksumSize);
  if (crc != stored_crc) {
    std::ostringstream m;
    m << "checksum mismatch (stored 0x" << std::hex << std::setw(8) << std::setfill('0')
      << stored_crc << ", computed 0x" << std::setw(8) << crc << "): the file is corrupt";
    return fail(m.str());
  }

  GridParams fp;
  fp.voxel_size = getF64(data + 16);
  fp.half_extent_xy = getF64(data + 24);
  fp.z_min = getF64(data + 32);
  fp.z_max = getF64(data + 40);
  fp.max_planarity_ratio = getF64(data + 48);
  fp.min_points = getI32(data + 56);
  fp.max_points_per_voxel = getI32(data + 60);
  const std::string params_error = compareParams(fp, params);
  if (!params_error.empty()) return fail(params_error);
  if (static_cast<double>(count) > boxSlots(params)) {
    return fail("the map holds " + std::to_string(count) + " voxels, more than its box has");
  }

  MapInfo in;
  const std::uint32_t flags = getU32(data + 76);
  if ((flags & ~kFlagPose) != 0) return fail("unknown flags: corrupt header");
  in.has_pose = (flags & kFlagPose) != 0;
  Eigen::Matrix3d R;
  Eigen::Vector3d t;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) R(r, c) = getF64(data + 80 + 8 * (3 * r + c));
  }
  for (int i = 0; i < 3; ++i) t[i] = getF64(data + 152 + 8 * i);
  const double off_orthonormal =
      (R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
  if (!R.allFinite() || !t.allFinite() || !(off_orthonormal <= 1e-6) || R.determinant() < 0.0) {
    return fail("the stored pose is not a rigid transform: corrupt header");
  }
  // Within the tolerance above but not a rotation to double precision (a pose written by another
  // tool, or rounded): the nearest rotation (polar decomposition, U Vᵀ), so that every pose
  // derived from it is rigid. A pose this package wrote (orthonormal to ~1e-16) is kept as it is.
  if (off_orthonormal > 1e-12) {
    const Eigen::JacobiSVD<Eigen::Matrix3d> svd(R, Eigen::ComputeFullU | Eigen::ComputeFullV);
    R = svd.matrixU() * svd.matrixV().transpose();
  }
  in.grid_from_sensor.linear() = R;
  in.grid_from_sensor.translation() = t;
  in.frame_id.assign(reinterpret_cast<const char*>(data + kFixedHeader), frame_len);
  in.sensor_frame.assign(reinterpret_cast<const char*>(data + kFixedHeader + frame_len),
                         sensor_len);
  for (const std::string& err : {checkFrameId(in.frame_id, false, "frame_id"),
                                 checkFrameId(in.sensor_frame, true, "sensor_frame")}) {
    if (!err.empty()) return fail("the map's " + err);
  }

  // The box: a fresh grid moved to the stored window (recentering on the middle of a voxel makes
  // floor() exact), then checked.
  VoxelGrid g(params);
  const double s = params.voxel_size;
  const Eigen::Vector3i box(getI32(data + 64), getI32(data + 68), getI32(data + 72));
  if (std::abs(static_cast<long>(box.x())) > 1000000000L ||
      std::abs(static_cast<long>(box.y())) > 1000000000L) {
    return fail("the map's box is out of range: corrupt header");
  }
  const long half = std::lround((g.centre().x() - g.localOrigin().x()) / s);
  g.recenter(Eigen::Vector3d((static_cast<double>(box.x()) + half + 0.5) * s,
                             (static_cast<double>(box.y()) + half + 0.5) * s, 0.0));
  if (boxKey(g) != box) return fail("the map's box does not fit its grid parameters: corrupt");

  const std::uint8_t* r = data + kFixedHeader + frame_len + sensor_len;
  for (std::uint64_t i = 0; i < count; ++i, r += kRecordSize) {
    VoxelGrid::StoredVoxel v;
    v.key = Eigen::Vector3i(getI32(r), getI32(r + 4), getI32(r + 8));
    v.count = getF32(r + 12);
    for (int k = 0; k < 3; ++k) v.mean[k] = getF32(r + 16 + 4 * k);
    for (int k = 0; k < 6; ++k) v.cov[k] = getF32(r + 28 + 4 * k);
    for (int k = 0; k < 3; ++k) v.surfel.normal[k] = getF32(r + 52 + 4 * k);
    v.surfel.offset = getF32(r + 64);
    std::string err = checkVoxel(v, params);
    if (err.empty() && !g.contains(v.key)) err = "key outside the map's box";
    if (err.empty() && !g.addStoredVoxel(v)) err = "key stored twice";
    if (!err.empty()) {
      std::ostringstream m;
      m << "voxel record " << i << " (key " << v.key.x() << " " << v.key.y() << " " << v.key.z()
        << "): " << err << ": corrupt";
      return fail(m.str());
    }
  }
  *grid = std::move(g);
  *info = std::move(in);
  st.ok = true;
  st.voxels = static_cast<std::size_t>(count);
  return st;
}

MapStatus writeFileAtomically(const std::string& path, const std::vector<std::uint8_t>& bytes) {
  MapStatus st;
  const std::string dir = dirOf(path), base = baseOf(path);
  if (base.empty() || base == "." || base == "..") {
    st.message = "'" + path + "' does not name a file";
    return st;
  }
  removeStaleTemporaries(dir, base);
  std::string tmpl =
      (dir == "/" ? "" : dir) + "/" + tempPrefix(base) + std::to_string(getpid()) + "-XXXXXX";
  const int fd = mkostemp(&tmpl[0], O_CLOEXEC);
  if (fd < 0) {
    st.message = "cannot create a temporary file in " + dir + ": " + errnoText(errno) + "; " +
                 path + " left as it was";
    return st;
  }
  auto abandon = [&](const std::string& what, int e, bool close_fd) {
    if (close_fd) close(fd);
    unlink(tmpl.c_str());
    st.message = what + " " + tmpl + ": " + errnoText(e) + "; " + path + " left as it was";
    return st;
  };
  // mkostemp creates 0600; a map is no secret and other tools read it.
  if (fchmod(fd, 0644) != 0) return abandon("cannot chmod", errno, true);
  if (!writeAll(fd, bytes.data(), bytes.size())) return abandon("cannot write", errno, true);
  // The data must be on disk before the rename makes it the map: otherwise a crash after the
  // rename can leave an empty or partial file under the map's name. (Plain write(2), so there is
  // no user-space buffer to fflush.)
  if (fsync(fd) != 0) return abandon("cannot fsync", errno, true);
  if (close(fd) != 0) return abandon("cannot close", errno, false);
  if (rename(tmpl.c_str(), path.c_str()) != 0) return abandon("cannot rename", errno, false);
  // The rename itself is durable once the directory is.
  const int dfd = open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd < 0 || fsync(dfd) != 0) {
    const int e = errno;
    if (dfd >= 0) close(dfd);
    st.message = "wrote " + path + " but cannot fsync its directory " + dir + ": " + errnoText(e) +
                 " (the new file may not survive a power loss)";
    return st;
  }
  close(dfd);
  st.ok = true;
  st.bytes = bytes.size();
  return st;
}

MapStatus saveMap(const std::string& path, const VoxelGrid& grid, const MapInfo& info) {
  std::vector<std::uint8_t> bytes;
  MapStatus st = encodeMap(grid, info, &bytes);
  if (!st.ok) return st;
  const std::size_t voxels = st.voxels;
  st = writeFileAtomically(path, bytes);
  st.voxels = voxels;
  return st;
}

MapStatus loadMap(const std::string& path, const GridParams& params, VoxelGrid* grid,
                  MapInfo* info) {
  MapStatus st;
  const std::string running = validate(params);
  if (!running.empty()) {
    st.message = "the running grid parameters are invalid: " + running;
    return st;
  }
  const int fd = open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    st.message = "cannot open " + path + ": " + errnoText(errno);
    return st;
  }
  struct stat sb;
  if (fstat(fd, &sb) != 0) {
    st.message = "cannot stat " + path + ": " + errnoText(errno);
    close(fd);
    return st;
  }
  if (!S_ISREG(sb.st_mode)) {
    close(fd);
    st.message = path + " is not a regular file";
    return st;
  }
  // The largest map these parameters allow (every slot of the box a voxel): anything larger is not
  // read, so that a wrong or hostile file cannot make us allocate its size.
  const double max_bytes = static_cast<double>(kFixedHeader + 2 * kMaxFrameLength + kChecksumSize) +
                           boxSlots(params) * static_cast<double>(kRecordSize);
  if (sb.st_size < 0 || static_cast<double>(sb.st_size) > max_bytes) {
    close(fd);
    st.message = path + ": " + std::to_string(sb.st_size) + " bytes, more than the largest map " +
                 "of the running grid parameters (" + std::to_string(max_bytes) +
                 "): not a map of this configuration";
    return st;
  }
  std::vector<std::uint8_t> buf(static_cast<std::size_t>(sb.st_size));
  std::size_t got = 0;
  while (got < buf.size()) {
    const ssize_t n = read(fd, buf.data() + got, buf.size() - got);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    got += static_cast<std::size_t>(n);
  }
  const int read_errno = errno;
  close(fd);
  if (got != buf.size()) {
    st.message =
        "cannot read " + path + ": " +
        (got < buf.size() ? std::string("it shrank while being read") : errnoText(read_errno));
    return st;
  }
  st = decodeMap(buf.data(), buf.size(), params, grid, info);
  if (!st.ok) st.message = path + ": " + st.message;
  return st;
}

std::vector<std::uint8_t> encodeSurfelsPcd(const VoxelGrid& grid, const std::string& frame_id) {
  return encodeSurfelsPcd(snapshotOf(grid), frame_id);
}

std::vector<std::uint8_t> encodeSurfelsPcd(const MapSnapshot& snap, const std::string& frame_id) {
  const double s = snap.params.voxel_size;
  // As VoxelGrid computes its local origin (key times voxel size).
  const Eigen::Vector3d origin = snap.box_key.cast<double>() * s;
  std::vector<float> data;
  data.reserve(6 * snap.surfels);
  for (const VoxelGrid::StoredVoxel& v : snap.voxels) {
    if (std::isnan(v.surfel.normal.x())) continue;
    // The plane n·x = d in grid coordinates (d = local offset + n·origin); the mean onto it.
    const Eigen::Vector3d mean =
        (v.key.cast<double>() + Eigen::Vector3d::Constant(0.5)) * s + v.mean.cast<double>();
    const Eigen::Vector3d n = v.surfel.normal.cast<double>();
    const double d = static_cast<double>(v.surfel.offset) + n.dot(origin);
    const Eigen::Vector3d p = mean - (n.dot(mean) - d) * n;
    for (const double x : {p.x(), p.y(), p.z(), n.x(), n.y(), n.z()}) {
      data.push_back(static_cast<float>(x));
    }
  }
  const std::size_t points = data.size() / 6;
  std::ostringstream h;
  // The frame id goes into a comment; control characters would break the header's lines.
  std::string frame = frame_id;
  for (char& c : frame) {
    if (static_cast<unsigned char>(c) < 0x20 || c == 0x7f) c = '_';
  }
  h << "# .PCD v0.7 - Point Cloud Data file format\n"
    << "# ll3d_aligner surfels, frame " << frame << "\n"
    << "VERSION 0.7\nFIELDS x y z normal_x normal_y normal_z\nSIZE 4 4 4 4 4 4\n"
    << "TYPE F F F F F F\nCOUNT 1 1 1 1 1 1\nWIDTH " << points << "\nHEIGHT 1\n"
    << "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS " << points << "\nDATA binary\n";
  const std::string header = h.str();
  std::vector<std::uint8_t> out(header.size() + 4 * data.size());
  Writer w(out.data());
  w.bytes(header.data(), header.size());
  // PCL reads binary data in the host's byte order; this writes little-endian (x86, ARM).
  for (const float x : data) w.put(x);
  return out;
}

MapStatus exportSurfelsPcd(const std::string& path, const VoxelGrid& grid,
                           const std::string& frame_id) {
  MapStatus st = writeFileAtomically(path, encodeSurfelsPcd(grid, frame_id));
  st.voxels = grid.numSurfels();
  return st;
}

}  // namespace ll3d_aligner
