#include "ll3d_aligner/core/deskew.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

namespace ll3d_aligner {

namespace {

constexpr std::size_t kMaxBins = std::size_t{1} << 20;  // the table's size cap (~50 MB)

// T(τ) in single precision, for moving points (evaluated in double).
struct MotionF {
  Eigen::Matrix3f R;
  Eigen::Vector3f t;
};

// T(τ) = (Exp(ωτ), Exp(ωτ/2)·vτ), with Exp(ωτ) = Exp(ωτ/2)² (one Exp).
MotionF motionAt(const Eigen::Vector3d& w, const Eigen::Vector3d& v, double tau) {
  const Eigen::Matrix3d half = expSO3(0.5 * tau * w);
  MotionF m;
  m.R = (half * half).cast<float>();
  m.t = (half * (v * tau)).cast<float>();
  return m;
}

constexpr float kBig = std::numeric_limits<float>::max();

// The range and number of the finite times (NaN fails every comparison, ±inf the bounds).
struct TimeRange {
  float lo = kBig, hi = -kBig;
  std::size_t count = 0;
};
// (Not inlined, and four running minima and maxima: inlined in the caller's body GCC kept lo and
// hi in memory, and a single pair is a chain of dependent min/max a time.)
[[gnu::noinline]] TimeRange finiteRange(const float* t, std::size_t n) {
  float lo0 = kBig, lo1 = kBig, lo2 = kBig, lo3 = kBig;
  float hi0 = -kBig, hi1 = -kBig, hi2 = -kBig, hi3 = -kBig;
  std::size_t count = 0;
  auto take = [&count](float x, float* lo, float* hi) {
    if (x >= -kBig && x <= kBig) {
      ++count;
      *lo = x < *lo ? x : *lo;
      *hi = x > *hi ? x : *hi;
    }
  };
  std::size_t i = 0;
  for (; i + 4 <= n; i += 4) {
    take(t[i], &lo0, &hi0);
    take(t[i + 1], &lo1, &hi1);
    take(t[i + 2], &lo2, &hi2);
    take(t[i + 3], &lo3, &hi3);
  }
  for (; i < n; ++i) take(t[i], &lo0, &hi0);
  return {std::min(std::min(lo0, lo1), std::min(lo2, lo3)),
          std::max(std::max(hi0, hi1), std::max(hi2, hi3)), count};
}

// What moving the points found: the largest finite squared norm among the points moved, how many
// of them were not finite, and how many times T was evaluated.
struct MoveResult {
  float max_sq = 0.0f;
  std::size_t non_finite = 0;
  std::size_t evaluations = 0;
};

// p ← m·p, keeping the largest finite squared norm and counting non-finite points. (Written out:
// at -O2 GCC called Eigen's assignment loop out of line for each point.)
inline void movePoint(const MotionF& m, float* p, float* max_sq, std::size_t* non_finite) {
  const float x = p[0], y = p[1], z = p[2];
  const float sq = x * x + y * y + z * z;
  if (!(sq <= kBig)) {
    ++*non_finite;
  } else {
    *max_sq = sq > *max_sq ? sq : *max_sq;
  }
  const float* R = m.R.data();  // column-major
  const float* t = m.t.data();
  p[0] = R[0] * x + R[3] * y + R[6] * z + t[0];
  p[1] = R[1] * x + R[4] * y + R[7] * z + t[1];
  p[2] = R[2] * x + R[5] * y + R[8] * z + t[2];
}

// T at the bin centres τ_k = lo + (k + ½)q for k in [0, bins): Exp(ωτ_k/2) is stepped by
// Exp(ωq/2) (rotations about one axis commute, so the product is exact up to rounding) and
// evaluated afresh every kReseed bins, so rounding cannot accumulate over a long table.
constexpr std::size_t kReseed = 64;
void fillTable(MotionF* tab, std::size_t bins, double lo, double q, const Eigen::Vector3d& w,
               const Eigen::Vector3d& v) {
  const Eigen::Matrix3d step = expSO3(0.5 * q * w);
  Eigen::Matrix3d half;
  for (std::size_t k = 0; k < bins; ++k) {
    const double tau = lo + (static_cast<double>(k) + 0.5) * q;
    if (k % kReseed == 0) {
      half = expSO3(0.5 * tau * w);
    } else {
      half = (half * step).eval();
    }
    tab[k].R = (half * half).cast<float>();
    tab[k].t = (half * (v * tau)).cast<float>();
  }
}

// Each point's bin of width q from lo, or −1 when its time is not in [lo, hi] (not finite).
// Branch-free (the value is selected before the conversion, so a NaN is never converted):
// 0 ≤ (tau − lo)·inv_q ≤ span/q + rounding < 2^21, and the min keeps it below `bins`.
[[gnu::noinline]] void binIndices(const float* __restrict times, std::size_t n, float lo, float hi,
                                  float inv_q, std::int32_t last_bin,
                                  std::int32_t* __restrict bin) {
  for (std::size_t i = 0; i < n; ++i) {
    const float tau = times[i];
    const bool in_range = tau >= lo && tau <= hi;
    const float f = in_range ? (tau - lo) * inv_q : -1.0f;
    const std::int32_t k = static_cast<std::int32_t>(f);
    bin[i] = k < last_bin ? k : last_bin;
  }
}

// p ← tab[bin[i]]·p for every point with a bin ≥ 0 (binIndices). The arguments do not alias:
// the points are written, the table and the bins only read.
[[gnu::noinline]] MoveResult moveIndexed(float* __restrict pts, const std::int32_t* __restrict bin,
                                         std::size_t n, const MotionF* __restrict tab) {
  float max_sq = 0.0f;
  std::size_t non_finite = 0;
  for (std::size_t i = 0; i < n; ++i) {
    const std::int32_t k = bin[i];
    if (k < 0) continue;
    movePoint(tab[k], pts + 3 * i, &max_sq, &non_finite);
  }
  return {max_sq, non_finite, 0};
}

// Moves every point whose time is in [lo, hi] (finite) by T at the centre of its bin of width q
// (bins from lo). With no more bins than points the whole table is filled first (fillTable), the
// bins are found in one pass and the points moved in another (each a loop without a dependent
// branch); otherwise a bin is evaluated on its first use, so that a wide, sparse time range costs
// what its times need. (Not inlined, state in locals: inlined in deskew's body, or reading it
// through a reference, GCC kept it in memory: the stores to the points may alias any float.)
[[gnu::noinline]] MoveResult moveBinned(Eigen::Vector3f* pts, const float* times, std::size_t n,
                                        float lo, float hi, double q, std::size_t bins,
                                        const Eigen::Vector3d& w, const Eigen::Vector3d& v) {
  std::vector<MotionF> table(bins);
  MotionF* const tab = table.data();
  const float inv_q = static_cast<float>(1.0 / q);
  const std::int32_t last_bin = static_cast<std::int32_t>(bins) - 1;
  static_assert(sizeof(Eigen::Vector3f) == 3 * sizeof(float), "points are packed xyz");
  if (bins <= n) {
    fillTable(tab, bins, static_cast<double>(lo), q, w, v);
    // In blocks whose bins stay in L1.
    constexpr std::size_t kBlock = 2048;
    std::int32_t bin[kBlock];
    MoveResult moved;
    for (std::size_t i0 = 0; i0 < n; i0 += kBlock) {
      const std::size_t m = std::min(kBlock, n - i0);
      binIndices(times + i0, m, lo, hi, inv_q, last_bin, bin);
      const MoveResult b = moveIndexed(pts[i0].data(), bin, m, tab);
      moved.max_sq = std::max(moved.max_sq, b.max_sq);
      moved.non_finite += b.non_finite;
    }
    moved.evaluations = bins;
    return moved;
  }
  std::vector<std::uint8_t> ready(bins, 0);
  std::uint8_t* const rdy = ready.data();
  float max_sq = 0.0f;
  std::size_t non_finite = 0, evaluations = 0;
  // A run of equal times (a spinning LiDAR's column) reuses its bin without looking it up.
  float last = std::numeric_limits<float>::quiet_NaN();
  const MotionF* m = tab;
  for (std::size_t i = 0; i < n; ++i) {
    const float tau = times[i];
    if (!(tau >= lo && tau <= hi)) continue;  // not finite
    if (tau != last) {
      // In [0, bins] before the min (as in binIndices).
      const std::int32_t k = std::min(static_cast<std::int32_t>((tau - lo) * inv_q), last_bin);
      if (!rdy[k]) {
        tab[k] = motionAt(w, v, static_cast<double>(lo) + (static_cast<double>(k) + 0.5) * q);
        rdy[k] = 1;
        ++evaluations;
      }
      m = tab + k;
      last = tau;
    }
    movePoint(*m, pts[i].data(), &max_sq, &non_finite);
  }
  return {max_sq, non_finite, evaluations};
}

// The same with T at every point's own time, evaluated again only when the time changes.
[[gnu::noinline]] MoveResult moveExact(Eigen::Vector3f* pts, const float* times, std::size_t n,
                                       float lo, float hi, const Eigen::Vector3d& w,
                                       const Eigen::Vector3d& v) {
  float last = lo;
  MotionF m = motionAt(w, v, lo);
  float max_sq = 0.0f;
  std::size_t non_finite = 0, evaluations = 1;
  for (std::size_t i = 0; i < n; ++i) {
    const float tau = times[i];
    if (!(tau >= lo && tau <= hi)) continue;  // not finite
    if (tau != last) {
      m = motionAt(w, v, tau);
      last = tau;
      ++evaluations;
    }
    movePoint(m, pts[i].data(), &max_sq, &non_finite);
  }
  return {max_sq, non_finite, evaluations};
}

}  // namespace

Eigen::Isometry3d constantTwistMotion(const Vector6d& twist, double tau) {
  const Eigen::Vector3d w = twist.head<3>(), v = twist.tail<3>();
  Eigen::Isometry3d T = Eigen::Isometry3d::Identity();
  T.linear() = expSO3(tau * w);
  T.translation() = expSO3(0.5 * tau * w) * (v * tau);
  return T;
}

bool deskew(PointVector* points, const std::vector<float>& times, const Vector6d& twist,
            const DeskewOptions& options, DeskewStats* stats) {
  if (stats) *stats = DeskewStats();
  if (points == nullptr || times.size() != points->size() || !twist.allFinite() ||
      !std::isfinite(options.time_quantum) || options.time_quantum < 0.0 || options.max_bins == 0) {
    return false;
  }
  PointVector& pts = *points;
  const std::size_t n = pts.size();
  const Eigen::Vector3d w = twist.head<3>(), v = twist.tail<3>();

  const TimeRange range = finiteRange(times.data(), n);
  const float t_min = range.lo, t_max = range.hi;
  const std::size_t finite_times = range.count;
  DeskewStats s;
  s.non_finite_times = n - finite_times;
  if (finite_times == 0) {
    if (stats) *stats = s;
    return true;
  }
  s.time_min = t_min;
  s.time_max = t_max;

  // Every point with a finite time is transformed: a non-finite coordinate makes every
  // coordinate of R·p + t non-finite (IEEE: 0·NaN, 0·inf and inf − inf are NaN), so a non-finite
  // point stays non-finite. Its squared norm is not finite either, which counts it.
  MoveResult moved;
  const double span = static_cast<double>(t_max) - static_cast<double>(t_min);
  if (options.time_quantum == 0.0 || span == 0.0) {
    // Exact: T at every point's own time, evaluated once per run of equal times.
    moved = moveExact(pts.data(), times.data(), n, t_min, t_max, w, v);
    s.time_quantum = 0.0;
  } else {
    // Bins of width q over [t_min, t_max], T at each used bin's centre, evaluated on first use.
    double q = options.time_quantum;
    const std::size_t bin_cap = std::min<std::size_t>(options.max_bins, kMaxBins);
    const double max_bins = static_cast<double>(bin_cap);
    if (span / q + 1.0 > max_bins) q = span / (max_bins - 1.0 > 0.0 ? max_bins - 1.0 : 1.0);
    const std::size_t bins =
        std::min<std::size_t>(bin_cap, static_cast<std::size_t>(std::floor(span / q)) + 1);
    moved = moveBinned(pts.data(), times.data(), n, t_min, t_max, q, bins, w, v);
    s.time_quantum = q;
  }
  s.transforms = moved.evaluations;
  s.non_finite_points = moved.non_finite;
  s.moved = finite_times - moved.non_finite;
  s.max_range = std::sqrt(static_cast<double>(moved.max_sq));
  const double wn = w.norm(), vn = v.norm();
  const double h = 0.5 * s.time_quantum;
  const double tau_max = std::max(std::fabs(s.time_min), std::fabs(s.time_max)) + h;
  s.error_bound = h * (wn * s.max_range + vn * (1.0 + 0.5 * wn * tau_max));
  if (stats) *stats = s;
  return true;
}

void timesFromAzimuth(const PointVector& points, double period, SpinDirection spin,
                      std::vector<float>* times) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  times->assign(points.size(), nan);
  // The first point with a finite position off the z axis fixes the start azimuth.
  std::size_t first = points.size();
  for (std::size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3f& p = points[i];
    if (finitePoint(p) && (p.x() != 0.0f || p.y() != 0.0f)) {
      first = i;
      break;
    }
  }
  if (first == points.size() || !std::isfinite(period) || !(period > 0.0)) return;
  const double two_pi = 2.0 * M_PI;
  const double a0 =
      std::atan2(static_cast<double>(points[first].y()), static_cast<double>(points[first].x()));
  const double sign = spin == SpinDirection::kCounterClockwise ? 1.0 : -1.0;
  const double scale = period / two_pi;
  const float below_period = std::nextafter(static_cast<float>(period), 0.0f);
  for (std::size_t i = 0; i < points.size(); ++i) {
    const Eigen::Vector3f& p = points[i];
    if (!finitePoint(p)) continue;
    const double a = std::atan2(static_cast<double>(p.y()), static_cast<double>(p.x()));
    double d = sign * (a - a0);  // in (−2π, 2π)
    if (d < 0.0) d += two_pi;
    if (d >= two_pi) d -= two_pi;
    // (Rounding to float can reach `period` itself; the range is [0, period).)
    (*times)[i] = std::min(static_cast<float>(d * scale), below_period);
  }
}

}  // namespace ll3d_aligner
