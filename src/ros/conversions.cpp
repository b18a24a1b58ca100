#include "ll3d_aligner/ros/conversions.hpp"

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

}  // namespace

std::string readPointCloud2(const sensor_msgs::PointCloud2& msg, PointVector* out,
                            std::size_t* skipped_non_finite) {
  out->clear();
  if (skipped_non_finite) *skipped_non_finite = 0;
  std::ostringstream e;
  std::uint64_t num_points = 0;
  if (!multiplyChecked(msg.width, msg.height, &num_points) ||
      num_points > std::numeric_limits<std::size_t>::max() / sizeof(Eigen::Vector3f)) {
    e << "width*height overflows (width " << msg.width << ", height " << msg.height << ")";
    return e.str();
  }
  if (num_points == 0) return "";  // no point: nothing can be misread
  if (msg.is_bigendian) return "is_bigendian is set: big-endian clouds are not supported";
  if (msg.point_step == 0) {
    e << "point_step is 0 with width*height = " << num_points << " points";
    return e.str();
  }
  CoordField fx, fy, fz;
  for (const auto& [name, field] :
       {std::make_pair("x", &fx), std::make_pair("y", &fy), std::make_pair("z", &fz)}) {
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

  out->reserve(static_cast<std::size_t>(num_points));
  std::size_t skipped = 0;
  for (std::uint64_t r = 0; r < msg.height; ++r) {
    std::uint64_t pos = r * msg.row_step;
    for (std::uint64_t c = 0; c < msg.width; ++c, pos += msg.point_step) {
      Eigen::Vector3f p;
      if (!readCoord(msg.data, pos + fx.offset, fx, &p.x()) ||
          !readCoord(msg.data, pos + fy.offset, fy, &p.y()) ||
          !readCoord(msg.data, pos + fz.offset, fz, &p.z())) {
        out->clear();
        return "internal: a read fell outside the data (layout check missed it)";
      }
      if (p.allFinite()) {
        out->push_back(p);
      } else {
        ++skipped;
      }
    }
  }
  if (skipped_non_finite) *skipped_non_finite = skipped;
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

}  // namespace ll3d_aligner
