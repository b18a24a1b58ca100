#include "ll3d_aligner/core/range_image.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace ll3d_aligner {

RangeImage::RangeImage()
    : r2_(static_cast<std::size_t>(6) * kSide * kSide, std::numeric_limits<float>::infinity()) {}

int RangeImage::binOf(float x, float y, float z, int* face, int* u, int* v) {
  if (!std::isfinite(x + y + z)) return -1;  // also NaN
  const float ax = std::fabs(x), ay = std::fabs(y), az = std::fabs(z);
  // The major axis and the two others, by selects (a sweep's points change face often: branches
  // would mispredict).
  const bool is_x = ax >= ay && ax >= az, is_y = !is_x && ay >= az;
  const float m = is_x ? ax : is_y ? ay : az;
  const float a = is_x ? y : x, b = is_x || is_y ? z : y;
  const float sign = is_x ? x : is_y ? y : z;
  *face = (is_x ? 0 : is_y ? 2 : 4) + (sign >= 0.f ? 0 : 1);
  // (Nearer than a micrometre is no direction: h/m would overflow to inf, and 0·inf is NaN.)
  if (!(m > 1e-6f)) return -1;
  // a/m, b/m ∈ [−1, 1]: the bin index in [0, kSide) (1 maps to the last bin; the rounding of
  // h/m may put a value a hair outside, hence the clamps).
  const float h = 0.5f * static_cast<float>(kSide), hm = h / m;
  *u = std::clamp(static_cast<int>(a * hm + h), 0, kSide - 1);
  *v = std::clamp(static_cast<int>(b * hm + h), 0, kSide - 1);
  return (*face * kSide + *v) * kSide + *u;
}

void RangeImage::build(const PointVector& points) {
  std::fill(r2_.begin(), r2_.end(), std::numeric_limits<float>::infinity());
  int face, u, v;
  for (const Eigen::Vector3f& p : points) {
    const int b = binOf(p.x(), p.y(), p.z(), &face, &u, &v);
    if (b < 0) continue;
    float& r = r2_[static_cast<std::size_t>(b)];
    r = std::min(r, p.squaredNorm());
  }
}

int RangeImage::look(const Eigen::Vector3d& p, double margin) const {
  int face, u, v;
  const Eigen::Vector3f q = p.cast<float>();
  const int b = binOf(q.x(), q.y(), q.z(), &face, &u, &v);
  if (b < 0 || !std::isfinite(r2_[static_cast<std::size_t>(b)])) return -1;
  const double beyond = p.norm() + margin;
  const float limit = static_cast<float>(beyond * beyond);
  // p's own bin first: where the sweep hit a surface, its returns are there (the common case).
  if (!(r2_[static_cast<std::size_t>(b)] > limit)) return 0;
  for (int j = std::max(0, v - 1); j <= std::min(kSide - 1, v + 1); ++j) {
    for (int i = std::max(0, u - 1); i <= std::min(kSide - 1, u + 1); ++i) {
      // +inf (no return) passes: only a return nearer than the limit is evidence of a surface.
      if (!(r2_[static_cast<std::size_t>((face * kSide + j) * kSide + i)] > limit)) return 0;
    }
  }
  return 1;
}

}  // namespace ll3d_aligner
