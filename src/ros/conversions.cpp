#include "ll3d_aligner/ros/conversions.hpp"

#include "ll3d_aligner/core/deskew.hpp"
#include "ll3d_aligner/core/voxel_grid.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <sstream>

#include <sensor_msgs/PointField.h>
#include <tf2_eigen/tf2_eigen.h>

namespace ll3d_aligner {

namespace {

// Where one coordinate lives inside a point, and how to decode it.
struct CoordField {
  std::uint32_t offset = 0;
  std::uint8_t datatype = 0;
  std::uint32_t size = 0;
};

bool multiplyChecked(std::uint64_t a, std::uint64_t b, std::uint64_t* out) {
  return !__builtin_mul_overflow(a, b, out);
}

std::string findField(const sensor_msgs::PointCloud2& msg, const char* name, CoordField* out) {
  // Two fields of the same name: which one the publisher meant is unknowable.
  const std::size_t same = static_cast<std::size_t>(
      std::count_if(msg.fields.begin(), msg.fields.end(),
                    [name](const sensor_msgs::PointField& f) { return f.name == name; }));
  if (same > 1) {
    return "field '" + std::string(name) + "' appears " + std::to_string(same) + " times";
  }
  for (const sensor_msgs::PointField& f : msg.fields) {
    if (f.name != name) continue;
    std::ostringstream e;
    if (f.datatype == sensor_msgs::PointField::FLOAT32) {
      out->size = 4;
    } else if (f.datatype == sensor_msgs::PointField::FLOAT64) {
      out->size = 8;
    } else {
      e << "field '" << name << "' has datatype " << static_cast<int>(f.datatype)
        << "; only FLOAT32 (7) and FLOAT64 (8) are supported";
      return e.str();
    }
    if (f.count != 1) {
      e << "field '" << name << "' has count " << f.count << "; expected 1";
      return e.str();
    }
    if (static_cast<std::uint64_t>(f.offset) + out->size > msg.point_step) {
      e << "field '" << name << "' (offset " << f.offset << ", " << out->size
        << " bytes) extends beyond point_step " << msg.point_step;
      return e.str();
    }
    out->offset = f.offset;
    out->datatype = f.datatype;
    return "";
  }
  return std::string("missing field '") + name + "'";
}

// Bounds-checked read of one coordinate at byte `pos` of `data` (pos is already the point's
// start plus the field's offset). The layout checks make the bound hold; it is checked anyway.
inline bool readCoord(const std::vector<std::uint8_t>& data, std::uint64_t pos, const CoordField& f,
                      float* value) {
  if (pos > data.size() || data.size() - pos < f.size) return false;
  if (f.datatype == sensor_msgs::PointField::FLOAT32) {
    std::memcpy(value, data.data() + pos, sizeof(float));
  } else {
    double d;
    std::memcpy(&d, data.data() + pos, sizeof(double));
    // Out of float range becomes ±inf (and is skipped as non-finite), never UB.
    *value = std::isfinite(d) && std::fabs(d) <= 3.0e38 ? static_cast<float>(d)
                                                        : std::numeric_limits<float>::infinity();
  }
  return true;
}

// The layout checks of readPointCloud2 and readPointTimes, before any byte is read: "" with the
// x/y/z fields and the number of points, else the error. A cloud without points passes with
// *num_points = 0 (whatever its fields).
std::string checkXyzLayout(const sensor_msgs::PointCloud2& msg, CoordField* fx, CoordField* fy,
                           CoordField* fz, std::uint64_t* num_points) {
  std::ostringstream e;
  *num_points = 0;
  std::uint64_t n = 0;
  if (!multiplyChecked(msg.width, msg.height, &n) ||
      n > std::numeric_limits<std::size_t>::max() / sizeof(Eigen::Vector3f)) {
    e << "width*height overflows (width " << msg.width << ", height " << msg.height << ")";
    return e.str();
  }
  if (n == 0) return "";
  if (msg.is_bigendian) return "is_bigendian is set: big-endian clouds are not supported";
  if (msg.point_step == 0) {
    e << "point_step is 0 with width*height = " << n << " points";
    return e.str();
  }
  for (const auto& [name, field] :
       {std::make_pair("x", fx), std::make_pair("y", fy), std::make_pair("z", fz)}) {
    const std::string err = findField(msg, name, field);
    if (!err.empty()) return err;
  }
  std::uint64_t min_row_step = 0, needed = 0;
  if (!multiplyChecked(msg.width, msg.point_step, &min_row_step) || msg.row_step < min_row_step) {
    e << "row_step " << msg.row_step << " < width*point_step (" << msg.width << "*"
      << msg.point_step << ")";
    return e.str();
  }
  if (!multiplyChecked(msg.row_step, msg.height, &needed) || msg.data.size() < needed) {
    e << "data holds " << msg.data.size() << " bytes, less than row_step*height (" << msg.row_step
      << "*" << msg.height << ")";
    return e.str();
  }
  *num_points = n;
  return "";
}

// Calls visit(p, pos, r, c) for every point of a cloud that passed checkXyzLayout, row by row:
// p its x/y/z as read (non-finite ones included), pos the byte offset of its start in msg.data.
// Stops with false when visit returns false, or when a read falls outside the data (the layout
// check missed it). With three FLOAT32 coordinates (what drivers publish) the reads are plain
// copies: the checks bound them (offset + 4 <= point_step, width * point_step <= row_step,
// row_step * height <= data.size()).
template <typename Visit>
bool forEachPoint(const sensor_msgs::PointCloud2& msg, const CoordField& fx, const CoordField& fy,
                  const CoordField& fz, Visit&& visit) {
  const std::uint8_t* data = msg.data.data();
  if (fx.datatype == sensor_msgs::PointField::FLOAT32 &&
      fy.datatype == sensor_msgs::PointField::FLOAT32 &&
      fz.datatype == sensor_msgs::PointField::FLOAT32) {
    const std::uint8_t *x = data + fx.offset, *y = data + fy.offset, *z = data + fz.offset;
    for (std::uint64_t r = 0; r < msg.height; ++r) {
      std::uint64_t pos = r * msg.row_step;
      for (std::uint64_t c = 0; c < msg.width; ++c, pos += msg.point_step) {
        float px, py, pz;
        std::memcpy(&px, x + pos, sizeof(float));
        std::memcpy(&py, y + pos, sizeof(float));
        std::memcpy(&pz, z + pos, sizeof(float));
        if (!visit(Eigen::Vector3f(px, py, pz), pos, r, c)) return false;
      }
    }
    return true;
  }
  for (std::uint64_t r = 0; r < msg.height; ++r) {
    std::uint64_t pos = r * msg.row_step;
    for (std::uint64_t c = 0; c < msg.width; ++c, pos += msg.point_step) {
      Eigen::Vector3f p;
      if (!readCoord(msg.data, pos + fx.offset, fx, &p.x()) ||
          !readCoord(msg.data, pos + fy.offset, fy, &p.y()) ||
          !readCoord(msg.data, pos + fz.offset, fz, &p.z()) || !visit(p, pos, r, c)) {
        return false;
      }
    }
  }
  return true;
}

}  // namespace

std::string readPointCloud2(const sensor_msgs::PointCloud2& msg, PointVector* out,
                            std::size_t* skipped_non_finite) {
  out->clear();
  if (skipped_non_finite) *skipped_non_finite = 0;
  CoordField fx, fy, fz;
  std::uint64_t num_points = 0;
  const std::string layout = checkXyzLayout(msg, &fx, &fy, &fz, &num_points);
  if (!layout.empty() || num_points == 0) return layout;
  // Each point is written at the next free place and the place kept only when it is finite (no
  // branch).
  out->resize(static_cast<std::size_t>(num_points));
  Eigen::Vector3f* dst = out->data();
  std::size_t kept = 0;
  const bool read = forEachPoint(
      msg, fx, fy, fz, [&](const Eigen::Vector3f& p, std::uint64_t, std::uint64_t, std::uint64_t) {
        dst[kept] = p;
        kept += finitePoint(p) ? 1 : 0;
        return true;
      });
  if (!read) {
    out->clear();
    return "internal: a read fell outside the data (layout check missed it)";
  }
  out->resize(kept);
  if (skipped_non_finite) *skipped_non_finite = static_cast<std::size_t>(num_points) - kept;
  return "";
}

namespace {

// The time fields the drivers publish, in the order they are looked for.
struct TimeFieldKind {
  const char* name;
  const char* driver;
  std::uint8_t datatypes[2];  // accepted (0 = none)
};
constexpr TimeFieldKind kTimeFields[] = {
    {"t", "ouster", {sensor_msgs::PointField::UINT32, 0}},
    {"offset_time", "livox (CustomMsg)", {sensor_msgs::PointField::UINT32, 0}},
    {"time", "velodyne", {sensor_msgs::PointField::FLOAT32, sensor_msgs::PointField::FLOAT64}},
    {"timestamp", "", {sensor_msgs::PointField::FLOAT64, 0}},
};

const char* datatypeName(std::uint8_t d) {
  switch (d) {
    case sensor_msgs::PointField::INT8:
      return "INT8";
    case sensor_msgs::PointField::UINT8:
      return "UINT8";
    case sensor_msgs::PointField::INT16:
      return "INT16";
    case sensor_msgs::PointField::UINT16:
      return "UINT16";
    case sensor_msgs::PointField::INT32:
      return "INT32";
    case sensor_msgs::PointField::UINT32:
      return "UINT32";
    case sensor_msgs::PointField::FLOAT32:
      return "FLOAT32";
    case sensor_msgs::PointField::FLOAT64:
      return "FLOAT64";
    default:
      return "unknown";
  }
}

std::uint32_t datatypeSize(std::uint8_t d) {
  switch (d) {
    case sensor_msgs::PointField::UINT32:
    case sensor_msgs::PointField::FLOAT32:
      return 4;
    case sensor_msgs::PointField::FLOAT64:
      return 8;
    default:
      return 0;
  }
}

// The first field named `name` (as findField), checked against the accepted datatypes: "" with
// *found false when absent, "" with the field when valid, else the error.
std::string findTimeField(const sensor_msgs::PointCloud2& msg, const std::string& name,
                          const std::uint8_t* accepted, std::size_t n_accepted, bool* found,
                          CoordField* out) {
  *found = false;
  for (const sensor_msgs::PointField& f : msg.fields) {
    if (f.name != name) continue;
    std::ostringstream e;
    bool ok = false;
    for (std::size_t i = 0; i < n_accepted; ++i)
      ok = ok || (accepted[i] != 0 && f.datatype == accepted[i]);
    if (!ok) {
      e << "time field '" << name << "' has datatype " << static_cast<int>(f.datatype) << " ("
        << datatypeName(f.datatype) << "); expected ";
      bool first = true;
      for (std::size_t i = 0; i < n_accepted; ++i) {
        if (accepted[i] == 0) continue;
        e << (first ? "" : " or ") << datatypeName(accepted[i]) << " ("
          << static_cast<int>(accepted[i]) << ")";
        first = false;
      }
      return e.str();
    }
    if (f.count != 1) {
      e << "time field '" << name << "' has count " << f.count << "; expected 1";
      return e.str();
    }
    const std::uint32_t size = datatypeSize(f.datatype);
    if (static_cast<std::uint64_t>(f.offset) + size > msg.point_step) {
      e << "time field '" << name << "' (offset " << f.offset << ", " << size
        << " bytes) extends beyond point_step " << msg.point_step;
      return e.str();
    }
    out->offset = f.offset;
    out->datatype = f.datatype;
    out->size = size;
    *found = true;
    return "";
  }
  return "";
}

// Bounds-checked read of a time value as a double (integers exactly).
inline bool readTime(const std::vector<std::uint8_t>& data, std::uint64_t pos, const CoordField& f,
                     double* value) {
  if (pos > data.size() || data.size() - pos < f.size) return false;
  if (f.datatype == sensor_msgs::PointField::FLOAT32) {
    float v;
    std::memcpy(&v, data.data() + pos, sizeof(float));
    *value = v;
  } else if (f.datatype == sensor_msgs::PointField::FLOAT64) {
    std::memcpy(value, data.data() + pos, sizeof(double));
  } else {
    std::uint32_t v;
    std::memcpy(&v, data.data() + pos, sizeof(std::uint32_t));
    *value = static_cast<double>(v);
  }
  return true;
}

std::string formatSeconds(double t) {
  std::ostringstream o;
  o.precision(6);
  o << t;
  return o.str();
}

}  // namespace

bool parseStampAt(const std::string& s, StampAt* out) {
  if (s == "auto") {
    *out = StampAt::kAuto;
  } else if (s == "start") {
    *out = StampAt::kStart;
  } else if (s == "end") {
    *out = StampAt::kEnd;
  } else {
    return false;
  }
  return true;
}

std::string describe(const PointTimeInfo& info) {
  if (info.field.empty()) return "no per-point time field";
  std::ostringstream o;
  o << "field '" << info.field << "' (" << info.driver << ", " << datatypeName(info.datatype) << " "
    << (info.unit == PointTimeInfo::Unit::kNanoseconds ? "ns" : "s") << " "
    << (info.origin == PointTimeInfo::Origin::kAbsolute ? "absolute" : "relative") << ")";
  switch (info.stamp) {
    case PointTimeInfo::Instant::kStart:
      o << ", stamp at the start";
      break;
    case PointTimeInfo::Instant::kEnd:
      o << ", stamp at the end";
      break;
    case PointTimeInfo::Instant::kWithin:
      o << ", stamp within the sweep";
      break;
    case PointTimeInfo::Instant::kUnknown:
      break;
  }
  if (info.shift != 0.0) o << ", shifted by " << formatSeconds(info.shift) << " s";
  o << ", times " << formatSeconds(info.min) << ".." << formatSeconds(info.max) << " s";
  if (!info.warning.empty()) o << " (" << info.warning << ")";
  return o.str();
}

std::string readPointTimes(const sensor_msgs::PointCloud2& msg, const PointTimeOptions& options,
                           std::vector<float>* times, PointTimeInfo* info) {
  times->clear();
  *info = PointTimeInfo();
  info->driver = "none";
  if (!(options.max_sweep_duration > 0.0) || !std::isfinite(options.max_sweep_duration) ||
      !(options.absolute_window > 0.0) || !std::isfinite(options.absolute_window) ||
      !(options.stamp_tolerance >= 0.0) || !std::isfinite(options.stamp_tolerance)) {
    return "invalid point time options (max_sweep_duration and absolute_window must be > 0, "
           "stamp_tolerance ≥ 0, all finite)";
  }
  CoordField fx, fy, fz;
  std::uint64_t num_points = 0;
  const std::string layout = checkXyzLayout(msg, &fx, &fy, &fz, &num_points);
  if (!layout.empty()) return layout;
  if (num_points == 0) return "";  // no point: no time to read (as readPointCloud2)

  // The time field.
  CoordField ft;
  bool found = false;
  const char* driver = "";
  if (!options.field.empty()) {
    const std::uint8_t any[3] = {sensor_msgs::PointField::FLOAT32, sensor_msgs::PointField::FLOAT64,
                                 sensor_msgs::PointField::UINT32};
    const std::string err = findTimeField(msg, options.field, any, 3, &found, &ft);
    if (!err.empty()) return err;
    if (!found) return "time field '" + options.field + "' (set by the options) is missing";
    info->field = options.field;
    driver = "custom";
  } else {
    // Every field named like a time field is checked, the first valid one in the order used.
    for (const TimeFieldKind& kind : kTimeFields) {
      CoordField f;
      bool here = false;
      const std::string err = findTimeField(msg, kind.name, kind.datatypes, 2, &here, &f);
      if (!err.empty()) return err;
      if (here && !found) {
        found = true;
        ft = f;
        info->field = kind.name;
        driver = kind.driver;
      }
    }
    if (!found) return "";  // no time field: not an error
  }
  info->datatype = ft.datatype;
  info->driver = driver;

  // The raw values of the points readPointCloud2 keeps, in its order.
  // Each time is written at the next free place and the place kept when its point is finite (no
  // branch, as readPointCloud2).
  std::vector<double> raw(static_cast<std::size_t>(num_points));
  double* dst = raw.data();
  std::size_t kept = 0;
  struct {
    bool found = false;
    double value = 0.0;
    std::uint64_t index = 0, row = 0, column = 0;
  } bad;  // the first non-finite time (the message is written outside the per-point loop)
  const bool read = forEachPoint(
      msg, fx, fy, fz,
      [&](const Eigen::Vector3f& p, std::uint64_t pos, std::uint64_t r, std::uint64_t c) {
        double t = 0.0;
        if (!readTime(msg.data, pos + ft.offset, ft, &t)) return false;
        const bool keep = finitePoint(p);  // else skipped by readPointCloud2: t is not used
        if (keep && !std::isfinite(t)) {
          bad = {true, t, kept, r, c};
          return false;
        }
        dst[kept] = t;
        kept += keep ? 1 : 0;
        return true;
      });
  raw.resize(kept);
  if (bad.found) {
    std::ostringstream e;
    e << "time field '" << info->field << "' holds a non-finite value (" << bad.value
      << ") at point " << bad.index << " (row " << bad.row << ", column " << bad.column << ")";
    return e.str();
  }
  if (!read) return "internal: a read fell outside the data (layout check missed it)";
  if (raw.empty()) return "";  // every point skipped
  const auto [lo_it, hi_it] = std::minmax_element(raw.begin(), raw.end());
  const double lo = *lo_it, hi = *hi_it, mid = 0.5 * (lo + hi);

  // The values' unit and origin.
  const std::int64_t stamp_sec = static_cast<std::int64_t>(msg.header.stamp.sec);
  const std::int64_t stamp_nsec = static_cast<std::int64_t>(msg.header.stamp.nsec);
  const double stamp = static_cast<double>(stamp_sec) + 1e-9 * static_cast<double>(stamp_nsec);
  enum class Reading { kRelSeconds, kRelNanoseconds, kAbsSeconds, kAbsNanoseconds };
  Reading reading = Reading::kRelSeconds;
  if (ft.datatype == sensor_msgs::PointField::UINT32) {
    reading = Reading::kRelNanoseconds;
  } else if (ft.datatype == sensor_msgs::PointField::FLOAT64) {
    // The candidate whose mid-range lies nearest its reference instant, within the window.
    const double w = options.absolute_window;
    struct Candidate {
      Reading reading;
      double offset;  // of the mid-range from the candidate's reference [s]
    };
    const Candidate candidates[] = {
        {Reading::kAbsSeconds, mid - stamp},
        {Reading::kAbsNanoseconds, 1e-9 * mid - stamp},
        {Reading::kRelSeconds, mid},
    };
    bool chosen = false;
    double best = 0.0;
    for (const Candidate& cand : candidates) {
      const double off = std::fabs(cand.offset);
      if (off <= w && (!chosen || off < best)) {
        chosen = true;
        best = off;
        reading = cand.reading;
      }
    }
    if (!chosen) {
      std::ostringstream e;
      e.precision(17);
      e << "time field '" << info->field << "' (FLOAT64) holds values around " << mid
        << ", near neither the header stamp " << stamp << " s (as s or ns) nor 0 s (within " << w
        << " s)";
      return e.str();
    }
  }
  const bool absolute = reading == Reading::kAbsSeconds || reading == Reading::kAbsNanoseconds;
  const bool nanoseconds =
      reading == Reading::kRelNanoseconds || reading == Reading::kAbsNanoseconds;
  info->unit = nanoseconds ? PointTimeInfo::Unit::kNanoseconds : PointTimeInfo::Unit::kSeconds;
  info->origin = absolute ? PointTimeInfo::Origin::kAbsolute : PointTimeInfo::Origin::kRelative;
  if (info->field == "timestamp" && ft.datatype == sensor_msgs::PointField::FLOAT64) {
    driver = reading == Reading::kAbsSeconds       ? "hesai/robosense"
             : reading == Reading::kAbsNanoseconds ? "livox_ros_driver2"
                                                   : "relative float64";
  } else if (info->field == "time" && ft.datatype == sensor_msgs::PointField::FLOAT64) {
    driver = "float64 time";
  }
  info->driver = driver;

  // Seconds relative to the stamp (before any shift). Absolute seconds: (v − sec) − nsec, exact
  // for v near the stamp; absolute nanoseconds: in integers when they fit.
  const std::int64_t stamp_ns = stamp_sec * 1000000000LL + stamp_nsec;  // < 2^63 for uint32 sec
  auto relative = [&](double v) -> double {
    switch (reading) {
      case Reading::kRelSeconds:
        return v;
      case Reading::kRelNanoseconds:
        return 1e-9 * v;
      case Reading::kAbsSeconds:
        return (v - static_cast<double>(stamp_sec)) - 1e-9 * static_cast<double>(stamp_nsec);
      case Reading::kAbsNanoseconds:
        if (std::fabs(v) < 9.0e18) {
          return 1e-9 * static_cast<double>(static_cast<std::int64_t>(std::llround(v)) - stamp_ns);
        }
        return 1e-9 * v - stamp;
    }
    return v;
  };
  double rel_lo = relative(lo), rel_hi = relative(hi);

  // The stamp's instant: shift relative values measured from the other end of the sweep.
  const double tol = options.stamp_tolerance;
  const bool before = rel_lo < -tol;  // (a point clearly before the stamp)
  const bool after = rel_hi > tol;    // (a point clearly after it)
  double shift = 0.0;
  if (options.stamp_at == StampAt::kStart && before) {
    if (!absolute && !after) {
      shift = -rel_lo;
    } else {
      info->warning = std::string("stamp_at start, but ") +
                      (absolute ? "the absolute times start " : "the times start ") +
                      formatSeconds(-rel_lo) + " s before the stamp" +
                      (absolute ? "" : " and end after it: kept");
    }
  } else if (options.stamp_at == StampAt::kEnd && after) {
    if (!absolute && !before) {
      shift = -rel_hi;
    } else {
      info->warning = std::string("stamp_at end, but ") +
                      (absolute ? "the absolute times end " : "the times end ") +
                      formatSeconds(rel_hi) + " s after the stamp" +
                      (absolute ? "" : " and start before it: kept");
    }
  }
  rel_lo += shift;
  rel_hi += shift;
  info->shift = shift;
  info->min = rel_lo;
  info->max = rel_hi;
  info->span = rel_hi - rel_lo;
  const bool now_before = rel_lo < -tol;
  const bool now_after = rel_hi > tol;
  info->stamp = now_before && now_after ? PointTimeInfo::Instant::kWithin
                : now_before            ? PointTimeInfo::Instant::kEnd
                                        : PointTimeInfo::Instant::kStart;

  // Validation.
  const double max_d = options.max_sweep_duration;
  if (!(info->span <= max_d)) {
    std::ostringstream e;
    e << "time field '" << info->field << "' spans " << info->span << " s (" << rel_lo << ".."
      << rel_hi << " s from the stamp), more than max_sweep_duration " << max_d << " s";
    return e.str();
  }
  if (!(std::fabs(rel_lo) <= max_d && std::fabs(rel_hi) <= max_d)) {
    std::ostringstream e;
    e << "time field '" << info->field << "' holds times " << rel_lo << ".." << rel_hi
      << " s from the header stamp, farther than max_sweep_duration " << max_d << " s"
      << (absolute ? " (absolute times of another clock?)" : "");
    return e.str();
  }
  if (info->span == 0.0 && raw.size() > 1) {
    info->warning = "all " + std::to_string(raw.size()) +
                    " times are equal: the field carries no per-point timing";
  }
  times->resize(raw.size());
  for (std::size_t i = 0; i < raw.size(); ++i) {
    (*times)[i] = static_cast<float>(relative(raw[i]) + shift);
  }
  return "";
}

void writePointCloud2(const PointVector& points, const Eigen::Isometry3d& transform,
                      const std_msgs::Header& header, sensor_msgs::PointCloud2* msg) {
  msg->header = header;
  msg->height = 1;
  msg->width = static_cast<std::uint32_t>(points.size());
  msg->is_bigendian = false;
  msg->is_dense = true;
  msg->point_step = 3 * sizeof(float);
  msg->row_step = msg->width * msg->point_step;
  msg->fields.resize(3);
  const char* names[3] = {"x", "y", "z"};
  for (int i = 0; i < 3; ++i) {
    msg->fields[i].name = names[i];
    msg->fields[i].offset = static_cast<std::uint32_t>(i * sizeof(float));
    msg->fields[i].datatype = sensor_msgs::PointField::FLOAT32;
    msg->fields[i].count = 1;
  }
  msg->data.resize(static_cast<std::size_t>(msg->row_step));
  const Eigen::Matrix3f R = transform.linear().cast<float>();
  const Eigen::Vector3f t = transform.translation().cast<float>();
  std::uint8_t* dst = msg->data.data();
  for (const Eigen::Vector3f& p : points) {
    const Eigen::Vector3f q = R * p + t;
    std::memcpy(dst, q.data(), 3 * sizeof(float));
    dst += 3 * sizeof(float);
  }
}

namespace {
// The rotation of a message quaternion, normalized first. Eigen's normalized() divides by the
// norm computed from the squared norm, which underflows for components below ~1e-154: such a
// quaternion came out up to 1e-7 off unit and gave a sheared, non-rigid matrix (found by
// fuzz_sweep, fuzz/regressions/fuzz_sweep/tiny_quaternion_not_normalized). Scaling by the largest
// component first makes the norm exact. A zero quaternion is the identity (as before); a
// non-finite one stays non-finite, which the callers test for.
Eigen::Matrix3d rotationOf(double w, double x, double y, double z) {
  Eigen::Quaterniond q(w, x, y, z);
  const double m = q.coeffs().cwiseAbs().maxCoeff();
  if (m == 0.0) return Eigen::Matrix3d::Identity();
  if (std::isfinite(m)) q.coeffs() /= m;
  return q.normalized().toRotationMatrix();
}
}  // namespace

Eigen::Isometry3d toEigen(const geometry_msgs::Transform& msg) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = rotationOf(msg.rotation.w, msg.rotation.x, msg.rotation.y, msg.rotation.z);
  T.translation() = Eigen::Vector3d(msg.translation.x, msg.translation.y, msg.translation.z);
  return T;
}

Eigen::Isometry3d toEigen(const geometry_msgs::Pose& msg) {
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() =
      rotationOf(msg.orientation.w, msg.orientation.x, msg.orientation.y, msg.orientation.z);
  T.translation() = Eigen::Vector3d(msg.position.x, msg.position.y, msg.position.z);
  return T;
}

geometry_msgs::Transform toTransformMsg(const Eigen::Isometry3d& T) {
  return tf2::eigenToTransform(T).transform;
}

geometry_msgs::Pose toPoseMsg(const Eigen::Isometry3d& T) { return tf2::toMsg(T); }

void surfelMarker(const VoxelGrid& grid, const std_msgs::Header& header,
                  visualization_msgs::Marker* m) {
  *m = visualization_msgs::Marker();
  m->header = header;
  m->ns = "surfels";
  m->id = 0;
  m->type = visualization_msgs::Marker::TRIANGLE_LIST;
  m->pose.orientation.w = 1.0;
  m->scale.x = m->scale.y = m->scale.z = 1.0;
  m->color.r = m->color.g = m->color.b = m->color.a = 1.0;
  const double half = 0.4 * grid.voxelSize();
  m->points.reserve(6 * grid.numSurfels());
  m->colors.reserve(6 * grid.numSurfels());
  for (const VoxelMoments& v : grid.allVoxels()) {
    if (!v.has_surfel) continue;
    const std::optional<Eigen::Vector4d> plane = grid.surfelPlaneAt(v.mean);
    if (!plane) continue;
    const Eigen::Vector3d n = plane->head<3>();
    const Eigen::Vector3d c = v.mean - (n.dot(v.mean) - (*plane)[3]) * n;
    const Eigen::Vector3d a = n.unitOrthogonal() * half;
    const Eigen::Vector3d b = n.cross(a);
    const Eigen::Vector3d corners[6] = {c - a - b, c + a - b, c + a + b,
                                        c - a - b, c + a + b, c - a + b};
    std_msgs::ColorRGBA color;
    color.r = static_cast<float>(std::fabs(n.x()));
    color.g = static_cast<float>(std::fabs(n.y()));
    color.b = static_cast<float>(std::fabs(n.z()));
    color.a = 1.0f;
    for (const Eigen::Vector3d& q : corners) {
      geometry_msgs::Point p;
      p.x = q.x();
      p.y = q.y();
      p.z = q.z();
      m->points.push_back(p);
      m->colors.push_back(color);
    }
  }
  m->action =
      m->points.empty() ? visualization_msgs::Marker::DELETE : visualization_msgs::Marker::ADD;
}

void sweepTimes(const sensor_msgs::PointCloud2& msg, const PointVector& points,
                const NodeSettings& settings, std::vector<float>* times, std::string* source,
                std::string* problem) {
  times->clear();
  source->clear();
  problem->clear();
  if (settings.deskew == "off") return;
  PointTimeOptions options;
  if (!parseStampAt(settings.stamp_at, &options.stamp_at)) {
    *problem = "stamp_at '" + settings.stamp_at + "' is not auto, start or end";
    return;
  }
  options.max_sweep_duration = settings.max_sweep_duration;
  PointTimeInfo info;
  const std::string error = readPointTimes(msg, options, times, &info);
  if (!error.empty()) {
    times->clear();
    *problem = error;
    return;
  }
  if (!times->empty()) {
    *source = describe(info);
    return;
  }
  if (settings.deskew != "on") return;  // auto: no field, no deskew
  timesFromAzimuth(points, settings.sweep_period,
                   settings.spin_direction == "counter_clockwise" ? SpinDirection::kCounterClockwise
                                                                  : SpinDirection::kClockwise,
                   times);
  if (settings.stamp_at == "end") {
    for (float& t : *times) t -= static_cast<float>(settings.sweep_period);
  }
  *source = "the azimuth (no time field)";
}

}  // namespace ll3d_aligner
