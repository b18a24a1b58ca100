#include "ll3d_aligner/core/range_image.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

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

void RangeImage::addOneAtATime(const PointVector& points, std::size_t from) {
  int face, u, v;
  for (std::size_t i = from; i < points.size(); ++i) {
    const Eigen::Vector3f& p = points[i];
    const int b = binOf(p.x(), p.y(), p.z(), &face, &u, &v);
    if (b < 0) continue;
    float& r = r2_[static_cast<std::size_t>(b)];
    r = std::min(r, p.squaredNorm());
  }
}

void RangeImage::buildPortable(const PointVector& points) {
  std::fill(r2_.begin(), r2_.end(), std::numeric_limits<float>::infinity());
  addOneAtATime(points, 0);
}

void RangeImage::build(const PointVector& points) {
#if defined(__SSE2__)
  std::fill(r2_.begin(), r2_.end(), std::numeric_limits<float>::infinity());
  const std::size_t n = points.size();
  std::size_t i = 0;
  // binOf's steps on four points, in its order: the finiteness of x + y + z, the major axis by
  // the same comparisons, a and b and the sign by its selects, h/m, and the truncation of a·hm + h
  // clamped to [0, kSide − 1] (the clamp before the truncation: the same integer for any non-NaN
  // value, and SSE2 has no integer min/max).
  const __m128 abs_mask = _mm_castsi128_ps(_mm_set1_epi32(0x7fffffff));
  const __m128 zero = _mm_setzero_ps(), tiny = _mm_set1_ps(1e-6f);
  const __m128 h = _mm_set1_ps(0.5f * static_cast<float>(kSide));
  const __m128 top = _mm_set1_ps(static_cast<float>(kSide - 1));
  const __m128i two = _mm_set1_epi32(2), four = _mm_set1_epi32(4), one = _mm_set1_epi32(1);
  alignas(16) std::int32_t bins[4];
  alignas(16) float r2s[4];  // squaredNorm(), in its order: x² + (y² + z²)
  for (; i + 4 <= n; i += 4) {
    const Eigen::Vector3f &p0 = points[i], &p1 = points[i + 1], &p2 = points[i + 2],
                          &p3 = points[i + 3];
    const __m128 x = _mm_setr_ps(p0.x(), p1.x(), p2.x(), p3.x());
    const __m128 y = _mm_setr_ps(p0.y(), p1.y(), p2.y(), p3.y());
    const __m128 z = _mm_setr_ps(p0.z(), p1.z(), p2.z(), p3.z());
    const __m128 sum = _mm_add_ps(_mm_add_ps(x, y), z);
    const __m128 finite = _mm_cmpeq_ps(_mm_sub_ps(sum, sum), zero);  // isfinite(x + y + z)
    const __m128 ax = _mm_and_ps(x, abs_mask), ay = _mm_and_ps(y, abs_mask),
                 az = _mm_and_ps(z, abs_mask);
    const __m128 is_x = _mm_and_ps(_mm_cmpge_ps(ax, ay), _mm_cmpge_ps(ax, az));
    const __m128 is_y = _mm_andnot_ps(is_x, _mm_cmpge_ps(ay, az));
    const __m128 is_xy = _mm_or_ps(is_x, is_y);
    const auto select = [](__m128 mask, __m128 a, __m128 b) {  // mask ? a : b
      return _mm_or_ps(_mm_and_ps(mask, a), _mm_andnot_ps(mask, b));
    };
    const __m128 m = select(is_x, ax, select(is_y, ay, az));
    const __m128 a = select(is_x, y, x), b = select(is_xy, z, y);
    const __m128 sign = select(is_x, x, select(is_y, y, z));
    __m128i face = _mm_or_si128(_mm_and_si128(_mm_castps_si128(is_y), two),
                                _mm_andnot_si128(_mm_castps_si128(is_xy), four));
    face = _mm_add_epi32(face, _mm_andnot_si128(_mm_castps_si128(_mm_cmpge_ps(sign, zero)), one));
    const __m128 valid = _mm_and_ps(finite, _mm_cmpgt_ps(m, tiny));
    const __m128 hm = _mm_div_ps(h, m);
    const __m128i u =
        _mm_cvttps_epi32(_mm_min_ps(_mm_max_ps(_mm_add_ps(_mm_mul_ps(a, hm), h), zero), top));
    const __m128i v =
        _mm_cvttps_epi32(_mm_min_ps(_mm_max_ps(_mm_add_ps(_mm_mul_ps(b, hm), h), zero), top));
    const int shift = kSideBits;
    const __m128i bin =
        _mm_add_epi32(_mm_slli_epi32(_mm_add_epi32(_mm_slli_epi32(face, shift), v), shift), u);
    const __m128i vi = _mm_castps_si128(valid);
    _mm_store_si128(reinterpret_cast<__m128i*>(bins),
                    _mm_or_si128(_mm_and_si128(vi, bin), _mm_andnot_si128(vi, _mm_set1_epi32(-1))));
    _mm_store_ps(r2s, _mm_add_ps(_mm_mul_ps(x, x), _mm_add_ps(_mm_mul_ps(y, y), _mm_mul_ps(z, z))));
    for (int k = 0; k < 4; ++k) {
      if (bins[k] < 0) continue;
      float& r = r2_[static_cast<std::size_t>(bins[k])];
      r = std::min(r, r2s[k]);
    }
  }
  addOneAtATime(points, i);  // the last n mod 4
#else
  buildPortable(points);
#endif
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
