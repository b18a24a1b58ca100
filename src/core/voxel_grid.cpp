#include "ll3d_aligner/core/voxel_grid.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <sstream>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace ll3d_aligner {
namespace {

int floorMod(int a, int n) {
  const int m = a % n;
  return m < 0 ? m + n : m;
}

}  // namespace

VoxelGrid::VoxelGrid(const GridParams& params)
    : VoxelGrid(params, Eigen::Vector3i::Constant(std::numeric_limits<int>::min()),
                Eigen::Vector3i::Constant(std::numeric_limits<int>::max())) {}

VoxelGrid::VoxelGrid(const GridParams& params, const Eigen::Vector3i& key_min,
                     const Eigen::Vector3i& key_max)
    : params_(params), s_(params.voxel_size) {
  inv_s_ = static_cast<float>(1.0 / s_);
  // The whole box gives the local origin (its minimum corner); the part, clamped to it, the
  // window (the whole box for VoxelGrid(params)).
  const int half = static_cast<int>(std::ceil(params_.half_extent_xy / s_));
  const int kz0 = static_cast<int>(std::floor(params_.z_min / s_));
  const int nz = static_cast<int>(std::ceil(params_.z_max / s_)) - kz0;
  const int lo[3] = {-half, -half, kz0};
  const int hi[3] = {std::max(lo[0], half - 1), std::max(lo[1], half - 1),
                     std::max(lo[2], kz0 + nz - 1)};
  int k0[3], n[3];
  for (int a = 0; a < 3; ++a) {
    k0[a] = std::clamp(key_min(a), lo[a], hi[a]);
    n[a] = std::max(1, std::clamp(key_max(a), lo[a], hi[a]) - k0[a] + 1);
  }
  nx_ = n[0];
  ny_ = n[1];
  nz_ = n[2];
  kz0_ = k0[2];
  oz_ = kz0;
  allocateSlots();
  setWindow(k0[0], k0[1], -half, -half);
  // (1 − 1/cap)^e for the e < 1024 points past the cap that one insert puts in a voxel at most,
  // nearly always (mergeBatch; std::pow was a tenth of an insert).
  decay_.resize(1024);
  const double keep = 1.0 - 1.0 / params_.max_points_per_voxel;
  double f = 1.0;
  for (double& d : decay_) {
    d = f;
    f *= keep;
  }
}

void VoxelGrid::allocateSlots() {
  const int tiles_x = (nx_ + (1 << kTileX) - 1) >> kTileX;
  tiles_y_ = (ny_ + (1 << kTileY) - 1) >> kTileY;
  tiles_z_ = (nz_ + (1 << kTileZ) - 1) >> kTileZ;
  slot_to_voxel_.assign(
      static_cast<std::size_t>(tiles_x) * tiles_y_ * tiles_z_ << (kTileX + kTileY + kTileZ), -1);
  lz_ = kz0_ - oz_;
  lo_[2] = static_cast<float>(lz_);
  hi_[2] = static_cast<float>(lz_ + nz_);
}

void VoxelGrid::setWindow(int kx0, int ky0, int ox, int oy) {
  kx0_ = kx0;
  ky0_ = ky0;
  ox_ = ox;
  oy_ = oy;
  const int lx = kx0 - ox, ly = ky0 - oy;
  lo_[0] = static_cast<float>(lx);
  lo_[1] = static_cast<float>(ly);
  hi_[0] = static_cast<float>(lx + nx_);
  hi_[1] = static_cast<float>(ly + ny_);
  // Local index ix ∈ [lx, lx + nx) goes to slot column (ix − lx + kx0 mod nx) mod nx = (key mod
  // nx): the ring recenter() drops columns of.
  ring_x_ = floorMod(kx0, nx_) - lx;
  ring_y_ = floorMod(ky0, ny_) - ly;
  origin_ = Eigen::Vector3d(ox_, oy_, oz_) * s_;
}

Eigen::Vector3d VoxelGrid::centre() const {
  return Eigen::Vector3d((kx0_ + nx_ / 2) * s_, (ky0_ + ny_ / 2) * s_,
                         0.5 * (params_.z_min + params_.z_max));
}

void VoxelGrid::dropSlot(std::size_t slot) {
  const std::int32_t v = slot_to_voxel_[slot];
  if (v < 0) return;
  Voxel& vox = voxels_[static_cast<std::size_t>(v)];
  if (vox.has_surfel) --num_surfels_;
  if (vox.confirmed) --num_confirmed_;
  vox.alive = vox.has_surfel = vox.dirty = vox.confirmed = false;
  free_.push_back(v);
  slot_to_voxel_[slot] = -1;
}

std::int32_t VoxelGrid::allocateVoxel() {
  std::int32_t v;
  if (!free_.empty()) {
    v = free_.back();
    free_.pop_back();
  } else {
    v = static_cast<std::int32_t>(voxels_.size());
    voxels_.emplace_back();
    surfels_.emplace_back();
    batch_.emplace_back();
    hold_until_.emplace_back();
  }
  hold_until_[static_cast<std::size_t>(v)] = 0;
  surfels_[static_cast<std::size_t>(v)].normal.x() = std::numeric_limits<float>::quiet_NaN();
  return v;
}

void VoxelGrid::clear() {
  std::fill(slot_to_voxel_.begin(), slot_to_voxel_.end(), -1);
  voxels_.clear();
  surfels_.clear();
  batch_.clear();
  hold_until_.clear();
  held_until_max_ = 0;
  std::fill(held_columns_.begin(), held_columns_.end(), HeldColumn());
  free_.clear();
  dirty_.clear();
  tentative_.clear();
  checking_.clear();
  for (Seen& s : seen_) s.insert = 0;
  num_confirmed_ = 0;
  num_surfels_ = 0;
}

void VoxelGrid::recenter(const Eigen::Vector3d& c) {
  if (!std::isfinite(c.x()) || !std::isfinite(c.y())) return;
  const double kx = std::floor(c.x() / s_) - nx_ / 2, ky = std::floor(c.y() / s_) - ny_ / 2;
  // Keys beyond int range cannot be represented: keep the box (the caller gates such poses).
  if (std::abs(kx) > 1e9 || std::abs(ky) > 1e9) return;
  const int nkx0 = static_cast<int>(kx), nky0 = static_cast<int>(ky);
  const int dx = nkx0 - kx0_, dy = nky0 - ky0_;
  if (dx == 0 && dy == 0) return;
  if (std::abs(dx) >= nx_ || std::abs(dy) >= ny_) {
    clear();
  } else {
    auto drop = [this](int sx, int sy) {
      for (int iz = 0; iz < nz_; ++iz) dropSlot(static_cast<std::size_t>(slotOfRing(sx, sy, iz)));
    };
    // Columns whose x key leaves the box: [kx0, nkx0) when moving +x, [nkx0+nx, kx0+nx) when −x.
    const int x_lo = dx > 0 ? kx0_ : nkx0 + nx_, x_hi = dx > 0 ? nkx0 : kx0_ + nx_;
    for (int k = x_lo; k < x_hi; ++k)
      for (int sy = 0; sy < ny_; ++sy) drop(floorMod(k, nx_), sy);
    const int y_lo = dy > 0 ? ky0_ : nky0 + ny_, y_hi = dy > 0 ? nky0 : ky0_ + ny_;
    for (int k = y_lo; k < y_hi; ++k)
      for (int sx = 0; sx < nx_; ++sx) drop(sx, floorMod(k, ny_));
  }
  const Eigen::Vector3d old_origin = origin_;
  setWindow(nkx0, nky0, nkx0, nky0);
  // Surfel planes are stored in local coordinates: n·x_local = d, x_local = x_grid − origin.
  const Eigen::Vector3f shift = (origin_ - old_origin).cast<float>();
  for (std::size_t v = 0; v < voxels_.size(); ++v) {
    if (voxels_[v].alive) surfels_[v].offset -= surfels_[v].normal.dot(shift);
  }
}

std::int32_t VoxelGrid::slotOfKey(const Eigen::Vector3i& key) const {
  const long ix = static_cast<long>(key.x()) - kx0_, iy = static_cast<long>(key.y()) - ky0_,
             iz = static_cast<long>(key.z()) - kz0_;
  if (ix < 0 || iy < 0 || iz < 0 || ix >= nx_ || iy >= ny_ || iz >= nz_) return -1;
  return slotOfRelative(key.x() - ox_, key.y() - oy_, key.z() - oz_);
}

bool VoxelGrid::contains(const Eigen::Vector3i& key) const { return slotOfKey(key) >= 0; }

bool smallestEigenpair(const float cov[6], double* lambda0, double* lambda1,
                       Eigen::Vector3d* normal) {
  double c[6];
  double scale = 0.0;
  for (int k = 0; k < 6; ++k) {
    c[k] = cov[k];
    scale = std::max(scale, std::abs(c[k]));
  }
  if (!(scale > 0.0) || !std::isfinite(scale)) return false;
  for (double& x : c) x /= scale;  // entries in [−1, 1]: the tolerances below are absolute
  const double a00 = c[0], a01 = c[1], a02 = c[2], a11 = c[3], a12 = c[4], a22 = c[5];
  // det(λI − A) = λ³ − k2 λ² + k1 λ − k0.
  const double k2 = a00 + a11 + a22;
  const double k1 = a00 * a11 + a00 * a22 + a11 * a22 - a01 * a01 - a02 * a02 - a12 * a12;
  const double k0 =
      a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a12 * a02) + a02 * (a01 * a12 - a11 * a02);
  double l = 0.0;
  bool settled = false;
  for (int it = 0; it < 40; ++it) {
    const double f = ((l - k2) * l + k1) * l - k0;
    const double df = (3.0 * l - 2.0 * k2) * l + k1;
    if (!(df > 0.0)) break;
    const double step = f / df;
    l -= step;
    if (std::abs(step) <= 1e-13) {  // λ0 to ~1e-13 of the largest entry
      settled = true;
      break;
    }
  }
  Eigen::Vector3d n;
  double l1 = 0.0;
  if (settled) {
    // λ1 + λ2 = k2 − λ0, λ1·λ2 = k1 − λ0(λ1 + λ2); λ1 without cancellation.
    const double sum = k2 - l, prod = std::max(0.0, k1 - l * sum);
    const double root = std::sqrt(std::max(0.0, sum * sum - 4.0 * prod));
    l1 = sum + root > 0.0 ? 2.0 * prod / (sum + root) : 0.0;
    // The null vector of A − λ0 I: the longest cross product of two of its rows.
    const Eigen::Vector3d r0(a00 - l, a01, a02), r1(a01, a11 - l, a12), r2(a02, a12, a22 - l);
    const Eigen::Vector3d x01 = r0.cross(r1), x02 = r0.cross(r2), x12 = r1.cross(r2);
    const double n01 = x01.squaredNorm(), n02 = x02.squaredNorm(), n12 = x12.squaredNorm();
    n = n01 >= n02 && n01 >= n12 ? x01 : (n02 >= n12 ? x02 : x12);
    const double len = n.norm();
    // Rows nearly parallel: λ0 is (nearly) repeated, the direction ill-defined; let Eigen decide.
    settled = len > 1e-9 && std::isfinite(len);
    if (settled) n /= len;
  }
  if (!settled) {
    Eigen::Matrix3d A;
    A << a00, a01, a02, a01, a11, a12, a02, a12, a22;
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es;
    es.computeDirect(A);
    l = es.eigenvalues()(0);
    l1 = es.eigenvalues()(1);
    n = es.eigenvectors().col(0).normalized();
  }
  *lambda0 = l * scale;
  *lambda1 = l1 * scale;
  *normal = n;
  return n.allFinite();
}

std::size_t VoxelGrid::insert(const PointVector& points, const Eigen::Isometry3d& grid_from_cloud) {
#if defined(__SSE2__)
  return insertImpl<true>(points, grid_from_cloud);
#else
  return insertImpl<false>(points, grid_from_cloud);
#endif
}

std::size_t VoxelGrid::insertPortable(const PointVector& points,
                                      const Eigen::Isometry3d& grid_from_cloud) {
  return insertImpl<false>(points, grid_from_cloud);
}

// The per-point work of insert(), in two forms with the same arithmetic, operation by operation
// (bit-identical results, tested): scalar, and SSE2 with a point's x, y, z in the lanes of one
// register (the scalar form spilled the rotation to the stack for want of registers: ~160
// instructions a point, against ~75).
template <bool kSimd>
std::size_t VoxelGrid::insertImpl(const PointVector& points,
                                  const Eigen::Isometry3d& grid_from_cloud) {
  using Clock = std::chrono::steady_clock;
  stats_ = InsertStats();
  if (!grid_from_cloud.matrix().allFinite()) return 0;
  const auto t0 = Clock::now();
  const Eigen::Matrix3f R = grid_from_cloud.linear().cast<float>();
  const Eigen::Vector3f t = (grid_from_cloud.translation() - origin_).cast<float>();
  const float s = static_cast<float>(s_), inv_s = inv_s_;
  const float lox = lo_[0], loy = lo_[1], loz = lo_[2], hix = hi_[0], hiy = hi_[1], hiz = hi_[2];
  std::size_t inserted = 0;
  ++inserts_;
  // The first insert into an empty grid is the map; later ones join it once seen again.
  const bool confirm_all = params_.confirm_sweeps == 0 || num_confirmed_ == 0;
  // Consecutive points of a sweep mostly fall in the same voxel (82 % on KITTI, runs of 5.5
  // points): each run is accumulated in registers and stored once.
  const std::size_t n = points.size();
  std::size_t i = 0;
  int ix = 0, iy = 0, iz = 0;
#if defined(__SSE2__)
  const __m128 c0 = _mm_setr_ps(R(0, 0), R(1, 0), R(2, 0), 0.f);
  const __m128 c1 = _mm_setr_ps(R(0, 1), R(1, 1), R(2, 1), 0.f);
  const __m128 c2 = _mm_setr_ps(R(0, 2), R(1, 2), R(2, 2), 0.f);
  const __m128 t4 = _mm_setr_ps(t.x(), t.y(), t.z(), 0.f);
  const __m128 inv4 = _mm_set1_ps(inv_s), lo4 = _mm_setr_ps(lox, loy, loz, 0.f),
               lim4 = _mm_setr_ps(hix, hiy, hiz, 1.f);
  const __m128 xyz = _mm_castsi128_ps(_mm_setr_epi32(-1, -1, -1, 0));
  __m128 q4 = _mm_setzero_ps();
#endif
  float qx = 0.f, qy = 0.f, qz = 0.f;
  // q = g(p_k, T) in local coordinates, its voxel (ix, iy, iz) and slot; −1 outside the box or
  // not finite (a non-finite coordinate makes every q coordinate non-finite, which the range test
  // rejects; in the SSE2 form the fourth lane, 0·p, is then NaN too).
  auto locate = [&](std::size_t k) -> std::int32_t {
    const float* p = points[k].data();
    if constexpr (kSimd) {
#if defined(__SSE2__)
      q4 = _mm_add_ps(_mm_add_ps(_mm_add_ps(_mm_mul_ps(c0, _mm_set1_ps(p[0])),
                                            _mm_mul_ps(c1, _mm_set1_ps(p[1]))),
                                 _mm_mul_ps(c2, _mm_set1_ps(p[2]))),
                      t4);
      const __m128 f = _mm_mul_ps(q4, inv4);
      if (_mm_movemask_ps(_mm_and_ps(_mm_cmpge_ps(f, lo4), _mm_cmplt_ps(f, lim4))) != 0xF) {
        return -1;  // also rejects NaN
      }
      const __m128i k4 = _mm_cvttps_epi32(f);
      ix = _mm_cvtsi128_si32(k4);
      iy = _mm_cvtsi128_si32(_mm_srli_si128(k4, 4));
      iz = _mm_cvtsi128_si32(_mm_srli_si128(k4, 8));
#endif
    } else {
      qx = ((R(0, 0) * p[0] + R(0, 1) * p[1]) + R(0, 2) * p[2]) + t.x();
      qy = ((R(1, 0) * p[0] + R(1, 1) * p[1]) + R(1, 2) * p[2]) + t.y();
      qz = ((R(2, 0) * p[0] + R(2, 1) * p[1]) + R(2, 2) * p[2]) + t.z();
      const float fx = qx * inv_s, fy = qy * inv_s, fz = qz * inv_s;
      // Range checks on the floats before any cast (a cast of an out-of-range float is UB).
      if (!(fx >= lox && fy >= loy && fz >= loz && fx < hix && fy < hiy && fz < hiz)) return -1;
      ix = static_cast<int>(fx), iy = static_cast<int>(fy), iz = static_cast<int>(fz);
    }
    return slotOfRelative(ix, iy, iz);
  };
  std::int32_t slot = n > 0 ? locate(0) : -1;
  while (i < n) {  // invariant: slot, q and (ix, iy, iz) are those of point i
    if (slot < 0) {
      ++i;
      if (i < n) slot = locate(i);
      continue;
    }
    std::int32_t& v = slot_to_voxel_[static_cast<std::size_t>(slot)];
    if (v < 0) {
      v = allocateVoxel();
      Voxel& nv = voxels_[static_cast<std::size_t>(v)];
      nv.key = Eigen::Vector3i(ix + ox_, iy + oy_, iz + oz_);
      nv.count = 0.f;
      nv.mean.setZero();
      std::fill(std::begin(nv.cov), std::end(nv.cov), 0.f);
      nv.pending = 0.f;
      nv.has_surfel = nv.dirty = false;
      nv.alive = true;
      nv.born = inserts_;
      nv.confirmed = confirm_all;
      if (confirm_all) {
        ++num_confirmed_;
      } else {
        tentative_.push_back(v);
        if (params_.free_space_hold_sweeps > 0) checking_.push_back(v);
      }
    }
    Voxel& vox = voxels_[static_cast<std::size_t>(v)];
    if (!vox.confirmed && vox.born != inserts_) {
      vox.confirmed = true;  // a second sweep saw it: part of the map (surfel refreshed below)
      ++num_confirmed_;
      vox.pending = vox.count;
      if (params_.free_space_hold_sweeps > 0) checking_.push_back(v);
    }
    // This insert's points of the voxel are gathered apart (batch_), exactly, and merged into
    // it after the loop (mergeBatch): a sweep's points enter with equal weights whatever their
    // order in the cloud.
    Batch& bat = batch_[static_cast<std::size_t>(v)];
    float count = bat.count;
    const std::int32_t run_slot = slot;
    const std::size_t run_start = i;
    // Welford's update relative to the voxel centre: with w = 1/n, mean += w·δ and
    // C ← (1 − w)(C + w·δδᵀ), the exact sample moments of the batch.
    if constexpr (kSimd) {
#if defined(__SSE2__)
      const __m128 centre = _mm_and_ps(
          _mm_mul_ps(_mm_add_ps(_mm_cvtepi32_ps(_mm_setr_epi32(ix, iy, iz, 0)), _mm_set1_ps(0.5f)),
                     _mm_set1_ps(s)),
          xyz);
      __m128 mean = _mm_and_ps(_mm_loadu_ps(bat.mean), xyz);  // (lane 3: cov[0], masked)
      __m128 ca = _mm_loadu_ps(bat.cov);                      // xx xy xz yy
      __m128 cb = _mm_loadl_pi(_mm_setzero_ps(), reinterpret_cast<const __m64*>(bat.cov + 4));
      do {
        const __m128 x = _mm_sub_ps(q4, centre);
        count = count + 1.f;
        const float w = 1.f / count;
        const __m128 d = _mm_sub_ps(x, mean);
        const __m128 bd = _mm_mul_ps(_mm_set1_ps(w), d);
        mean = _mm_add_ps(mean, bd);
        const __m128 a = _mm_set1_ps(1.f - w);
        // (w·d_x·d_x, w·d_x·d_y, w·d_x·d_z, w·d_y·d_y) and (w·d_y·d_z, w·d_z·d_z, 0, 0)
        const __m128 pa = _mm_mul_ps(_mm_shuffle_ps(bd, bd, _MM_SHUFFLE(1, 0, 0, 0)),
                                     _mm_shuffle_ps(d, d, _MM_SHUFFLE(1, 2, 1, 0)));
        const __m128 pb = _mm_mul_ps(_mm_shuffle_ps(bd, bd, _MM_SHUFFLE(3, 3, 2, 1)),
                                     _mm_shuffle_ps(d, d, _MM_SHUFFLE(3, 3, 2, 2)));
        ca = _mm_mul_ps(a, _mm_add_ps(ca, pa));
        cb = _mm_mul_ps(a, _mm_add_ps(cb, pb));
        ++inserted;
        ++i;
      } while (i < n && (slot = locate(i)) == run_slot);
      _mm_storel_pi(reinterpret_cast<__m64*>(bat.mean), mean);
      _mm_store_ss(bat.mean + 2, _mm_movehl_ps(mean, mean));
      _mm_storeu_ps(bat.cov, ca);
      _mm_storel_pi(reinterpret_cast<__m64*>(bat.cov + 4), cb);
#endif
    } else {
      const float cx = (static_cast<float>(ix) + 0.5f) * s,
                  cy = (static_cast<float>(iy) + 0.5f) * s,
                  cz = (static_cast<float>(iz) + 0.5f) * s;
      float mx = bat.mean[0], my = bat.mean[1], mz = bat.mean[2];
      float c[6];
      std::copy(std::begin(bat.cov), std::end(bat.cov), c);
      do {
        const float xx = qx - cx, xy = qy - cy, xz = qz - cz;
        count = count + 1.f;
        const float w = 1.f / count;
        const float dx = xx - mx, dy = xy - my, dz = xz - mz;
        const float bx = w * dx, by = w * dy, bz = w * dz;
        mx = mx + bx, my = my + by, mz = mz + bz;
        const float a = 1.f - w;
        c[0] = a * (c[0] + bx * dx);
        c[1] = a * (c[1] + bx * dy);
        c[2] = a * (c[2] + bx * dz);
        c[3] = a * (c[3] + by * dy);
        c[4] = a * (c[4] + by * dz);
        c[5] = a * (c[5] + bz * dz);
        ++inserted;
        ++i;
      } while (i < n && (slot = locate(i)) == run_slot);
      bat.mean[0] = mx, bat.mean[1] = my, bat.mean[2] = mz;
      std::copy(c, c + 6, std::begin(bat.cov));
    }
    bat.count = count;
    vox.pending += static_cast<float>(i - run_start);
    if (!vox.dirty) {
      vox.dirty = true;
      dirty_.push_back(v);
    }
  }
  const auto t_moments = Clock::now();
  if (params_.free_space_hold_sweeps > 0) checkFreeSpace(points, grid_from_cloud);
  const auto t1 = Clock::now();
  stats_.free_space_seconds = std::chrono::duration<double>(t1 - t_moments).count();
  const float lazy = static_cast<float>(params_.surfel_refresh_fraction);
  std::size_t refreshed = 0;
  for (const std::int32_t v : dirty_) {
    Voxel& vox = voxels_[static_cast<std::size_t>(v)];
    mergeBatch(static_cast<std::size_t>(v));
    vox.dirty = false;  // a skipped voxel is queued again by its next point
    if (vox.pending >= lazy * vox.count) {
      refreshSurfel(static_cast<std::size_t>(v));
      vox.pending = 0.f;
      ++refreshed;
    }
  }
  stats_.refreshed = refreshed;
  dirty_.clear();
  // Tentative voxels no second insert confirmed in time are dropped (a passing vehicle).
  std::size_t kept = 0;
  for (const std::int32_t v : tentative_) {
    const Voxel& vox = voxels_[static_cast<std::size_t>(v)];
    if (!vox.alive || vox.confirmed) continue;
    if (inserts_ - vox.born >= static_cast<std::uint32_t>(params_.confirm_sweeps)) {
      dropSlot(static_cast<std::size_t>(slotOfKey(vox.key)));
      continue;
    }
    tentative_[kept++] = v;
  }
  tentative_.resize(kept);
  stats_.insert_seconds = std::chrono::duration<double>(t1 - t0).count();
  stats_.refresh_seconds = std::chrono::duration<double>(Clock::now() - t1).count();
  return inserted;
}

void VoxelGrid::checkFreeSpace(const PointVector& points,
                               const Eigen::Isometry3d& grid_from_cloud) {
  // Each voxel's mean (its first insert's points: on the surface they hit) against the views of
  // the sweeps before its first; "beyond" is more than two voxels further along the ray.
  const double margin = seenThroughMargin();
  const std::uint32_t hold = static_cast<std::uint32_t>(params_.free_space_hold_sweeps);
  for (const std::int32_t v : checking_) {
    Voxel& vox = voxels_[static_cast<std::size_t>(v)];
    std::uint32_t& until = hold_until_[static_cast<std::size_t>(v)];
    // A voxel new in this insert (its points are still in its batch), or one this insert confirms.
    const bool fresh = vox.born == inserts_;
    bool free = inserts_ < until;
    if (!free) {
      const Eigen::Vector3d centre = (vox.key.cast<double>() + Eigen::Vector3d::Constant(0.5)) * s_;
      const Batch& b = batch_[static_cast<std::size_t>(v)];
      const Eigen::Vector3d mean =
          centre +
          (fresh ? Eigen::Vector3f(b.mean[0], b.mean[1], b.mean[2]) : vox.mean).cast<double>();
      for (const Seen& seen : seen_) {
        if (seen.insert == 0 || seen.insert >= vox.born || seen.insert + kSeenSweeps < vox.born) {
          continue;
        }
        if (seen.image.seenThrough(seen.cloud_from_grid * mean, margin)) {
          free = true;
          until = inserts_ + hold;
          held_until_max_ = std::max(held_until_max_, until);
          if (held_columns_.empty()) {
            auto side = [](int n) {
              int b = 0;
              while ((1 << b) < n / kColumnVoxels + 2) ++b;
              return b;
            };
            const int bx = side(nx_), by = side(ny_);
            column_mask_x_ = (1 << bx) - 1;
            column_mask_y_ = (1 << by) - 1;
            column_shift_ = by;
            held_columns_.resize(std::size_t{1} << (bx + by));
          }
          const int cx = columnKey(vox.key.x()), cy = columnKey(vox.key.y());
          HeldColumn& c = held_columns_[columnSlot(cx, cy)];
          if (c.cx != cx || c.cy != cy || c.until < until) c = HeldColumn{cx, cy, until};
          break;
        }
      }
    }
    if (free && !fresh) {  // back to tentative, alive while points land in it
      vox.confirmed = false;
      --num_confirmed_;
      vox.born = inserts_;
    }
  }
  checking_.clear();
  // This insert's view, in the ring's oldest entry.
  if (seen_.empty()) seen_.resize(kSeenSweeps + 1);
  Seen& now = seen_[inserts_ % seen_.size()];
  now.image.build(points);
  now.cloud_from_grid = grid_from_cloud.inverse();
  now.insert = inserts_;
}

double VoxelGrid::seenThroughVoxels(const RangeImage& image,
                                    const Eigen::Isometry3d& grid_from_cloud,
                                    std::uint32_t min_count) const {
  const Eigen::Isometry3d cloud_from_grid = grid_from_cloud.inverse();
  const double margin = seenThroughMargin();
  std::size_t n = 0, through = 0;
  for (const Voxel& v : voxels_) {
    if (!v.alive || v.count < min_count) continue;
    const int seen = image.look(cloud_from_grid * meanOf(v), margin);
    if (seen < 0) continue;  // not looked at
    ++n;
    if (seen > 0) ++through;
  }
  return n == 0 ? 0.0 : static_cast<double>(through) / static_cast<double>(n);
}

bool VoxelGrid::seenThroughOutsideTheMap(const Eigen::Vector3f& q_local, std::int32_t slot) const {
  const std::int32_t v = slot_to_voxel_[static_cast<std::size_t>(slot)];
  if (v >= 0 && voxels_[static_cast<std::size_t>(v)].confirmed) return false;
  const Eigen::Vector3d p = q_local.cast<double>() + origin_;
  for (const Seen& seen : seen_) {
    if (seen.insert != 0 && seen.image.seenThrough(seen.cloud_from_grid * p, seenThroughMargin()))
      return true;
  }
  return false;
}

template std::size_t VoxelGrid::insertImpl<false>(const PointVector&, const Eigen::Isometry3d&);
#if defined(__SSE2__)
template std::size_t VoxelGrid::insertImpl<true>(const PointVector&, const Eigen::Isometry3d&);
#endif

void VoxelGrid::mergeBatch(std::size_t v) {
  Voxel& vox = voxels_[v];
  Batch& b = batch_[v];
  const double m = b.count;
  if (!(m > 0.0)) return;
  // n points of weight in the voxel, m new ones, cap c: one by one, the first k = min(m, c − n)
  // new points would fill the voxel exactly and each further one enter with weight 1/c, leaving
  // the old points n/(n + k)·(1 − 1/c)^(m − k) of the weight. Here the new points share the rest
  // equally (the union of two sample sets, mean and covariance by the parallel-axis rule). Up to
  // the cap this is the exact union.
  const double cap = params_.max_points_per_voxel, n = vox.count;
  const double k = std::min(m, std::max(0.0, cap - n)), extra = m - k;
  double keep = n + k > 0.0 ? n / (n + k) : 0.0;
  if (extra > 0.0) {
    const std::size_t e = static_cast<std::size_t>(extra);
    keep *= e < decay_.size() ? decay_[e] : std::pow(1.0 - 1.0 / cap, extra);
  }
  const double add = 1.0 - keep;
  double d[3];
  for (int j = 0; j < 3; ++j) {
    d[j] = static_cast<double>(b.mean[j]) - static_cast<double>(vox.mean[j]);
    vox.mean[j] = static_cast<float>(vox.mean[j] + add * d[j]);
  }
  const int row[6] = {0, 0, 0, 1, 1, 2}, col[6] = {0, 1, 2, 1, 2, 2};
  for (int j = 0; j < 6; ++j) {
    vox.cov[j] =
        static_cast<float>(keep * vox.cov[j] + add * b.cov[j] + keep * add * d[row[j]] * d[col[j]]);
  }
  vox.count = static_cast<float>(std::min(cap, n + m));
  b = Batch();
}

void VoxelGrid::refreshSurfel(std::size_t v) {
  Voxel& vox = voxels_[v];
  vox.dirty = false;
  if (!vox.alive) return;
  const bool had = vox.has_surfel;
  vox.has_surfel = false;
  surfels_[v].normal.x() = std::numeric_limits<float>::quiet_NaN();
  if (vox.confirmed && vox.count >= static_cast<float>(params_.min_points)) {
    double l0 = 0.0, l1 = 0.0;
    Eigen::Vector3d normal;
    if (smallestEigenpair(vox.cov, &l0, &l1, &normal) && l1 > 0.0 &&
        l0 < params_.max_planarity_ratio * l1) {
      // The least-squares plane: through the mean, normal = smallest eigenvector (Theorem 1).
      const Eigen::Vector3f n = normal.cast<float>().normalized();
      const Eigen::Vector3f centre = ((vox.key - Eigen::Vector3i(ox_, oy_, oz_)).cast<float>() +
                                      Eigen::Vector3f::Constant(0.5f)) *
                                     static_cast<float>(s_);
      if (n.allFinite()) {
        surfels_[v].normal = n;
        surfels_[v].offset = n.dot(centre + vox.mean);
        vox.has_surfel = true;
      }
    }
  }
  if (had != vox.has_surfel) num_surfels_ += vox.has_surfel ? 1 : std::size_t(-1);
}

bool VoxelGrid::setVoxel(const VoxelMoments& m) {
  if (!(m.count > 0.0) || !std::isfinite(m.count) || !m.mean.allFinite() ||
      !m.covariance.allFinite()) {
    return false;
  }
  const std::int32_t slot = slotOfKey(m.key);
  if (slot < 0) return false;
  std::int32_t& v = slot_to_voxel_[static_cast<std::size_t>(slot)];
  if (v < 0) {
    v = allocateVoxel();
    voxels_[static_cast<std::size_t>(v)].has_surfel = false;
    voxels_[static_cast<std::size_t>(v)].confirmed = false;
  }
  Voxel& vox = voxels_[static_cast<std::size_t>(v)];
  vox.key = m.key;
  vox.alive = true;
  vox.born = inserts_;
  if (!vox.confirmed) {
    vox.confirmed = true;
    ++num_confirmed_;
  }
  vox.count =
      static_cast<float>(std::min(m.count, static_cast<double>(params_.max_points_per_voxel)));
  vox.mean = (m.mean - (m.key.cast<double>() + Eigen::Vector3d::Constant(0.5)) * s_).cast<float>();
  const Eigen::Matrix3d& C = m.covariance;
  const float cov[6] = {float(C(0, 0)), float(C(0, 1)), float(C(0, 2)),
                        float(C(1, 1)), float(C(1, 2)), float(C(2, 2))};
  std::copy(std::begin(cov), std::end(cov), std::begin(vox.cov));
  vox.pending = 0.f;
  refreshSurfel(static_cast<std::size_t>(v));
  return true;
}

VoxelGrid VoxelGrid::coarsened(int factor) const {
  GridParams p = params_;
  p.voxel_size = s_ * factor;
  p.max_points_per_voxel = params_.max_points_per_voxel * factor * factor * factor;
  VoxelGrid out(p);
  out.recenter(centre());
  // Raw moments relative to each coarse voxel's centre c: S0 = Σn, S1 = Σn(μ−c),
  // S2 = Σn(C + (μ−c)(μ−c)ᵀ); then mean = c + S1/S0, cov = S2/S0 − (S1/S0)(S1/S0)ᵀ.
  struct Acc {
    double n = 0.0;
    Eigen::Vector3d s1 = Eigen::Vector3d::Zero();
    Eigen::Matrix3d s2 = Eigen::Matrix3d::Zero();
  };
  std::vector<Acc> acc;
  std::vector<Eigen::Vector3i> keys;
  std::vector<std::int32_t> index(out.slot_to_voxel_.size(), -1);
  for (const Voxel& v : voxels_) {
    if (!v.alive || !v.confirmed) continue;
    const Eigen::Vector3d mean =
        (v.key.cast<double>() + Eigen::Vector3d::Constant(0.5)) * s_ + v.mean.cast<double>();
    const Eigen::Vector3i ck = out.keyOf(mean);
    const std::int32_t slot = out.slotOfKey(ck);
    if (slot < 0) continue;
    std::int32_t& i = index[static_cast<std::size_t>(slot)];
    if (i < 0) {
      i = static_cast<std::int32_t>(acc.size());
      acc.emplace_back();
      keys.push_back(ck);
    }
    Acc& a = acc[static_cast<std::size_t>(i)];
    const Eigen::Vector3d d =
        mean - (ck.cast<double>() + Eigen::Vector3d::Constant(0.5)) * p.voxel_size;
    const float* c = v.cov;
    Eigen::Matrix3d C;
    C << c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5];
    a.n += v.count;
    a.s1 += v.count * d;
    a.s2 += v.count * (C + d * d.transpose());
  }
  for (std::size_t i = 0; i < acc.size(); ++i) {
    VoxelMoments m;
    m.key = keys[i];
    m.count = acc[i].n;
    const Eigen::Vector3d mu = acc[i].s1 / acc[i].n;
    m.mean = (keys[i].cast<double>() + Eigen::Vector3d::Constant(0.5)) * p.voxel_size + mu;
    m.covariance = acc[i].s2 / acc[i].n - mu * mu.transpose();
    out.setVoxel(m);
  }
  return out;
}

std::optional<Eigen::Vector4d> VoxelGrid::surfelPlaneAt(const Eigen::Vector3d& p_grid) const {
  const Eigen::Vector3d l = p_grid - origin_;
  const Surfel* s = surfelAtLocal(l.cast<float>());
  if (s == nullptr) return std::nullopt;
  const Eigen::Vector3d n = s->normal.cast<double>();
  return Eigen::Vector4d(n.x(), n.y(), n.z(), static_cast<double>(s->offset) + n.dot(origin_));
}

std::optional<VoxelMoments> VoxelGrid::moments(const Eigen::Vector3i& key) const {
  const std::int32_t slot = slotOfKey(key);
  if (slot < 0) return std::nullopt;
  const std::int32_t v = slot_to_voxel_[static_cast<std::size_t>(slot)];
  if (v < 0) return std::nullopt;
  const Voxel& vox = voxels_[static_cast<std::size_t>(v)];
  VoxelMoments m;
  m.key = vox.key;
  m.count = vox.count;
  m.mean = meanOf(vox);
  const float* c = vox.cov;
  m.covariance << c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5];
  m.has_surfel = vox.has_surfel;
  m.confirmed = vox.confirmed;
  return m;
}

std::vector<VoxelMoments> VoxelGrid::allVoxels() const {
  std::vector<VoxelMoments> out;
  out.reserve(numVoxels());
  for (const Voxel& v : voxels_) {
    if (v.alive) out.push_back(*moments(v.key));
  }
  return out;
}

std::size_t VoxelGrid::memoryBytes() const {
  return slot_to_voxel_.capacity() * sizeof(std::int32_t) + voxels_.capacity() * sizeof(Voxel) +
         surfels_.capacity() * sizeof(Surfel) + batch_.capacity() * sizeof(Batch) +
         decay_.capacity() * sizeof(double) +
         (free_.capacity() + dirty_.capacity() + tentative_.capacity() + checking_.capacity() +
          hold_until_.capacity()) *
             sizeof(std::int32_t) +
         seen_.size() * (sizeof(Seen) + RangeImage::kBytes);
}

}  // namespace ll3d_aligner
