#include "ll3d_aligner/core/aligner.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <sstream>
#include <thread>

namespace ll3d_aligner {
namespace {

using Clock = std::chrono::steady_clock;

double secondsSince(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

double rotationAngle(const Eigen::Matrix3d& R) {
  const Eigen::Quaterniond q(R);
  return 2.0 * std::atan2(q.vec().norm(), std::abs(q.w()));
}

std::uint32_t xorshift32(std::uint32_t& s) {
  s ^= s << 13;
  s ^= s >> 17;
  s ^= s << 5;
  return s;
}

// Increment Δ = A⁻¹B in the cloud frame as a 6-vector (rotation vector scaled by a length, so
// that rotation and translation weigh alike in the direction test; translation).
constexpr double kAccelLength = 10.0;  // [m]
using Vector6d = Eigen::Matrix<double, 6, 1>;
Vector6d increment(const Eigen::Isometry3d& A, const Eigen::Isometry3d& B) {
  const Eigen::Isometry3d D = A.inverse() * B;
  const Eigen::AngleAxisd aa(D.linear());
  Vector6d xi;
  xi.head<3>() = aa.angle() * aa.axis() * kAccelLength;
  xi.tail<3>() = D.translation();
  return xi;
}
Eigen::Isometry3d applyIncrement(const Eigen::Isometry3d& T, const Vector6d& xi) {
  Eigen::Isometry3d D = Eigen::Isometry3d::Identity();
  const Eigen::Vector3d w = xi.head<3>() / kAccelLength;
  if (w.norm() > 0.0) D.linear() = Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix();
  D.translation() = xi.tail<3>();
  return T * D;
}

// Points per float block of the association sums (see associateRange).
constexpr std::size_t kBlock = 32;

// (R p, 1) and (g(p, T), 0) in local coordinates, as associateRange() and finalRange() both
// compute them (so that C(T) of the final pass is Aligner::cost() to the bit).
struct Transformer {
  using A4 = Eigen::Array4f;
  Transformer(const Eigen::Matrix3f& R, const Eigen::Vector3f& t)
      : c0(R(0, 0), R(1, 0), R(2, 0), 0.f),
        c1(R(0, 1), R(1, 1), R(2, 1), 0.f),
        c2(R(0, 2), R(1, 2), R(2, 2), 0.f),
        t4(t.x(), t.y(), t.z(), -1.f) {}
  A4 rotated(const Eigen::Vector3f& p) const {
    return ((c0 * p.x() + c1 * p.y()) + c2 * p.z()) + A4(0.f, 0.f, 0.f, 1.f);
  }
  A4 c0, c1, c2, t4;
};

// Runs range(begin, end, &part) over [0, n) in `threads` contiguous chunks (whole multiples of
// `align` points, the last one shorter), one thread per chunk after the first, which runs here;
// the parts in chunk order (deterministic for a given thread count).
template <class Part, class Range>
std::vector<Part> inChunks(std::size_t n, int threads, std::size_t align, const Range& range) {
  std::vector<Part> parts(static_cast<std::size_t>(threads));
  const std::size_t chunk = ((n + threads - 1) / threads + align - 1) / align * align;
  std::vector<std::thread> workers;
  for (int k = 1; k < threads; ++k) {
    workers.emplace_back([&, k]() {
      range(std::min(n, k * chunk), std::min(n, (k + 1) * chunk),
            &parts[static_cast<std::size_t>(k)]);
    });
  }
  range(0, std::min(n, chunk), &parts[0]);
  for (std::thread& w : workers) w.join();
  return parts;
}

Eigen::Isometry3d translated(const Eigen::Vector3d& shift, const Eigen::Isometry3d& T) {
  Eigen::Isometry3d out = T;
  out.translation() += shift;
  return out;
}

}  // namespace

namespace {

void appendFinite(const PointVector& points, PointVector* out) {
  out->reserve(out->size() + points.size());
  for (const Eigen::Vector3f& p : points)
    if (finitePoint(p)) out->push_back(p);
}

// Jittered stride: one random point out of each of `want` equal blocks of `points` (n > want),
// spread over the whole sweep (a plain stride can alias with the ring pattern). A non-finite
// pick is replaced by the next finite point of its block, so only the picks are visited.
void jitteredStride(const PointVector& points, std::size_t want, std::uint32_t rng,
                    PointVector* out) {
  const std::size_t n = points.size();
  out->reserve(out->size() + want);
  const double block = static_cast<double>(n) / static_cast<double>(want);
  if (rng == 0) rng = 1;
  for (std::size_t j = 0; j < want; ++j) {
    const std::size_t begin = static_cast<std::size_t>(static_cast<double>(j) * block);
    const std::size_t end =
        std::min(n, static_cast<std::size_t>(static_cast<double>(j + 1) * block));
    const double u = (xorshift32(rng) & 0xFFFFFF) / static_cast<double>(0x1000000);
    std::size_t i = begin + static_cast<std::size_t>(u * static_cast<double>(end - begin));
    while (i < end && !finitePoint(points[i])) ++i;
    if (i < end) out->push_back(points[i]);
  }
}

// The key of the cube of edge 1/inv holding p (21 bits an axis, wrapping: two cubes 2^21 edges
// apart share a key, never within a sweep).
std::uint64_t cubeKey(const Eigen::Vector3f& p, float inv) {
  const auto axis = [inv](float v) {
    const float f = std::floor(v * inv);  // ±inf past float's range; the test below drops it
    const std::int64_t k = f > -1e9f && f < 1e9f ? static_cast<std::int64_t>(f) : 0;
    return static_cast<std::uint64_t>(k) & 0x1FFFFFu;
  };
  return (axis(p.x()) << 42) | (axis(p.y()) << 21) | axis(p.z());
}

// An open-addressing set of cube keys held in `table` (reused between calls): a power of two in
// size, at most half full (it doubles when it would be more), sized first for `expected` keys so
// that a sweep's set stays in the cache when its cubes are few.
class CubeSet {
 public:
  CubeSet(std::vector<std::uint64_t>* table, std::size_t expected) : table_(*table) {
    while ((std::size_t{1} << bits_) < 2 * expected) ++bits_;
    table_.assign(std::size_t{1} << bits_, kEmpty);
  }
  // True when `key` was not in the set (it is now).
  bool insert(std::uint64_t key) {
    if (2 * (size_ + 1) > table_.size()) grow();
    std::uint64_t* slot = find(key);
    if (*slot == key) return false;
    *slot = key;
    ++size_;
    return true;
  }

 private:
  static constexpr std::uint64_t kEmpty = ~std::uint64_t{0};  // no cube key (bit 63 is never set)
  // The slot of `key`, or the empty one where it would go. Fibonacci hashing: the product's top
  // bits depend on every bit of the key (its low bits do not: they would ignore x).
  std::uint64_t* find(std::uint64_t key) {
    const std::size_t mask = table_.size() - 1;
    std::size_t h = static_cast<std::size_t>((key * 0x9E3779B97F4A7C15ull) >> (64 - bits_));
    while (table_[h] != kEmpty && table_[h] != key) h = (h + 1) & mask;
    return &table_[h];
  }
  void grow() {
    std::vector<std::uint64_t> old(table_.size() * 2, kEmpty);
    old.swap(table_);
    ++bits_;
    for (const std::uint64_t key : old)
      if (key != kEmpty) *find(key) = key;
  }
  std::vector<std::uint64_t>& table_;
  int bits_ = 4;
  std::size_t size_ = 0;
};

}  // namespace

void Aligner::sampleOf(const PointVector& points, std::size_t factor, PointVector* out) const {
  out->clear();
  const std::size_t n = points.size();
  const std::size_t want = params_.max_alignment_points > 0
                               ? std::max<std::size_t>(1, factor) *
                                     static_cast<std::size_t>(params_.max_alignment_points)
                               : n;
  std::uint32_t rng = params_.subsample_seed != 0 ? params_.subsample_seed : 1u;
  // (A sample to be sampled again draws its own offsets.)
  if (factor > 1) rng = rng * 2654435761u + static_cast<std::uint32_t>(factor);
  if (!(params_.sample_cube > 0.0)) {
    if (n <= want) {
      appendFinite(points, out);
      return;
    }
    jitteredStride(points, want, rng, out);
    return;
  }
  // sample_cube: 4·want by the stride (all finite points when fewer), one per cube, strided to
  // want.
  PointVector& pre = sample_pre_;
  pre.clear();
  if (n <= 4 * want) {
    appendFinite(points, &pre);
  } else {
    jitteredStride(points, 4 * want, rng, &pre);
  }
  CubeSet cubes(&cube_keys_, std::min(pre.size(), want));
  const float inv = static_cast<float>(1.0 / std::max(params_.sample_cube, 1e-6));  // finite
  std::size_t kept = 0;
  for (const Eigen::Vector3f& p : pre) {
    if (cubes.insert(cubeKey(p, inv))) pre[kept++] = p;  // in place: kept ≤ the index read
  }
  pre.resize(kept);
  if (kept <= want) {
    out->swap(pre);
    return;
  }
  jitteredStride(pre, want, rng * 2246822519u + 1u, out);
}

std::size_t Aligner::orderCoarseFirst() {
  const std::size_t n = selected_.size();
  const std::size_t want = static_cast<std::size_t>(params_.coarse_alignment_points);
  if (want == 0 || n < 2 * want) return n;  // too few points for two stages to pay
  // Every k-th selected point first: the selection is spread over the sweep, so is this.
  const std::size_t k = n / want;
  scratch_.clear();
  scratch_.reserve(n);
  for (std::size_t i = 0; i < n; i += k) scratch_.push_back(selected_[i]);
  const std::size_t coarse = scratch_.size();
  for (std::size_t i = 0; i < n; ++i)
    if (i % k != 0) scratch_.push_back(selected_[i]);
  selected_.swap(scratch_);
  return coarse;
}

int Aligner::threadsFor(std::size_t n) const {
  // A thread is started per pass (~70 µs here): worth it only for large subsets (measured:
  // 10k points, 2 threads 3.6 → 5.3 ms a sweep; 124k points 110 → 88 ms).
  return n >= 20000 ? std::max(1, params_.threads) : 1;
}

void Aligner::associate(const VoxelGrid& grid, const Eigen::Isometry3d& T, double gate,
                        std::size_t n, Association* out) const {
  const int threads = threadsFor(n);
  if (threads == 1) {
    associateRange(grid, T, gate, 0, n, out);  // no allocation: this runs every ICP step
  } else {
    // Chunks of whole float blocks: the same blocks as one thread's.
    const std::vector<Association> parts = inChunks<Association>(
        n, threads, kBlock, [&](std::size_t b, std::size_t e, Association* a) {
          associateRange(grid, T, gate, b, e, a);
        });
    *out = parts[0];
    for (std::size_t k = 1; k < parts.size(); ++k) {
      out->sums.merge(parts[k].sums);
      out->cost += parts[k].cost;
      out->associated += parts[k].associated;
    }
  }
  out->cost += static_cast<double>(n - out->associated) * grid.diagonalSquared();
}

inline const Surfel* Aligner::lookup(const VoxelGrid& grid, const Eigen::Vector3f& q,
                                     std::size_t i) const {
  // Point i's voxel, remembered from the previous pass of this align() call: in the later
  // iterations a step moves the points by millimetres and nearly all stay in their voxel, whose
  // surfel is then read from this sequential cache instead of two dependent random loads (the
  // slot table, then the surfel array).
  const std::int32_t slot = grid.slotAtLocal(q);
  Surfel& cached = cache_surfel_[i];
  if (slot != cache_slot_[i]) {
    cache_slot_[i] = slot;
    const std::int32_t v = slot < 0 ? -1 : grid.voxelAtSlot(slot);
    cache_voxel_[i] = v;
    const Surfel* s = grid.surfelOfVoxel(v);
    cached = s != nullptr ? *s : Surfel{Eigen::Vector3f::Constant(NAN), 0.f};
  }
  return std::isnan(cached.normal.x()) ? nullptr : &cached;
}

void Aligner::associateRange(const VoxelGrid& grid, const Eigen::Isometry3d& T, double gate,
                             std::size_t begin, std::size_t end, Association* out) const {
  // Local coordinates (grid minus localOrigin) keep the float per-point work exact.
  const Eigen::Matrix3f R = T.linear().cast<float>();
  const Eigen::Vector3f t = (T.translation() - grid.localOrigin()).cast<float>();
  const float gate2 = gate > 0.0 ? static_cast<float>(gate * gate) : INFINITY;
  // The sums take r relative to t (r − t = R p − dist·n, no rounding of R p + t): an exact
  // double origin, the float t.
  out->sums = CorrespondenceSums(t.cast<double>());
  // The sums of Algorithm 1 (Σ r, Σ p, Σ r pᵀ, |I|) as the outer product of ρ = (r − t, 1) with
  // (p, 1), in four 4-lane float columns: column j += ρ·p_j (j < 3), column 3 += ρ; lanes 0-2 of
  // columns 0-2 are Σ r pᵀ, their lane 3 Σ p, column 3 Σ r and |I|. Each point's products are
  // rounded to float (relative 6e-8) and summed in float over blocks of kBlock points, then in
  // double: 3 multiplications and 4 additions of 4 lanes a point instead of 24 double
  // operations (the double sums were 40 % of the association time).
  using A4 = Eigen::Array4f;
  const Transformer tr(R, t);
  const A4 xyz(1.f, 1.f, 1.f, 0.f);
  A4 col[4] = {A4::Zero(), A4::Zero(), A4::Zero(), A4::Zero()};
  Eigen::Array4d total[4] = {Eigen::Array4d::Zero(), Eigen::Array4d::Zero(), Eigen::Array4d::Zero(),
                             Eigen::Array4d::Zero()};
  auto flush = [&]() {
    for (int j = 0; j < 4; ++j) {
      total[j] += col[j].cast<double>();
      col[j].setZero();
    }
  };
  double cost = 0.0;
  std::size_t associated = 0;
  for (std::size_t i = begin; i < end; ++i) {
    if (i % kBlock == 0) flush();  // blocks of the index: the same for any chunking (threads)
    const Eigen::Vector3f& p = selected_[i];
    const float p0 = p.x(), p1 = p.y(), p2 = p.z();
    const A4 rho0 = tr.rotated(p);  // (R p, 1)
    const A4 q4 = rho0 + tr.t4;     // (g(p_i, T*), 0)
    const Eigen::Vector3f q(q4[0], q4[1], q4[2]);
    const Surfel* s = lookup(grid, q, i);
    if (s == nullptr) continue;  // v_i ∉ H: cost l² (eq. 2), added by associate()
    const float dist = s->normal.dot(q) - s->offset;
    const float d2 = dist * dist;
    cost += d2;
    ++associated;
    if (d2 > gate2) continue;
    // Closest point on the surfel (eq. 3), − t; lane 3 stays 1.
    const A4 n4 = Eigen::Map<const A4>(s->normal.data()) * xyz;  // (n, 0)
    const A4 rho = rho0 - dist * n4;
    col[0] += rho * p0;
    col[1] += rho * p1;
    col[2] += rho * p2;
    col[3] += rho;
  }
  flush();
  CorrespondenceSums& S = out->sums;
  for (int j = 0; j < 3; ++j) {
    S.sum_rp.col(j) = total[j].head<3>().matrix();
    S.sum_p(j) = total[j](3);
  }
  S.sum_r = total[3].head<3>().matrix();
  S.count = static_cast<std::size_t>(total[3](3));
  out->associated = associated;
  out->cost = cost;  // without the l² of the unassociated points
}

void Aligner::finalRange(const VoxelGrid& grid, const Eigen::Isometry3d& T, std::size_t begin,
                         std::size_t end, Final* out) const {
  // C(T), |I| and H at the result in one pass of lookups (it was two: an association pass for
  // C and |I|, then one for H).
  const Eigen::Matrix3f R = T.linear().cast<float>();
  const Eigen::Vector3f t = (T.translation() - grid.localOrigin()).cast<float>();
  // The upper triangle of H = Σ J Jᵀ, J = (a × n / L, n), in blocks: rr = Σ c cᵀ (c = a × n / L),
  // rt = Σ c nᵀ, tt = Σ n nᵀ.
  const Transformer tr(R, t);
  double rr[6] = {0, 0, 0, 0, 0, 0}, rt[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0},
         tt[6] = {0, 0, 0, 0, 0, 0};
  double g[6] = {0, 0, 0, 0, 0, 0};  // Σ J d
  double cost = 0.0;
  std::size_t associated = 0;
  for (std::size_t i = begin; i < end; ++i) {
    const Eigen::Array4f a4 = tr.rotated(selected_[i]), q4 = a4 + tr.t4;
    const Eigen::Vector3f a(a4[0], a4[1], a4[2]);  // q − t
    const Eigen::Vector3f q(q4[0], q4[1], q4[2]);
    const Surfel* s = lookup(grid, q, i);
    if (s == nullptr) {
      final_pull_[i](0) = NAN;
      continue;
    }
    const float dist = s->normal.dot(q) - s->offset;
    cost += static_cast<double>(dist * dist);
    ++associated;
    const Eigen::Vector3d n = s->normal.cast<double>();
    const Eigen::Vector3d c = a.cast<double>().cross(n) / kInformationLength;
    rr[0] += c.x() * c.x(), rr[1] += c.x() * c.y(), rr[2] += c.x() * c.z();
    rr[3] += c.y() * c.y(), rr[4] += c.y() * c.z(), rr[5] += c.z() * c.z();
    for (int r = 0; r < 3; ++r)
      for (int k = 0; k < 3; ++k) rt[3 * r + k] += c(r) * n(k);
    tt[0] += n.x() * n.x(), tt[1] += n.x() * n.y(), tt[2] += n.x() * n.z();
    tt[3] += n.y() * n.y(), tt[4] += n.y() * n.z(), tt[5] += n.z() * n.z();
    const double dd = static_cast<double>(dist);
    g[0] += c.x() * dd, g[1] += c.y() * dd, g[2] += c.z() * dd;
    g[3] += n.x() * dd, g[4] += n.y() * dd, g[5] += n.z() * dd;
    Eigen::Matrix<float, 6, 1>& pull = final_pull_[i];
    pull << static_cast<float>(c.x() * dd), static_cast<float>(c.y() * dd),
        static_cast<float>(c.z() * dd), n.cast<float>() * dist;
  }
  for (int k = 0; k < 6; ++k) out->gradient(k) = g[k];
  Matrix6d& H = out->information;
  const int up[3][3] = {{0, 1, 2}, {1, 3, 4}, {2, 4, 5}};
  for (int r = 0; r < 3; ++r) {
    for (int k = 0; k < 3; ++k) {
      H(r, k) = rr[up[r][k]];
      H(3 + r, 3 + k) = tt[up[r][k]];
      H(r, 3 + k) = H(3 + k, r) = rt[3 * r + k];
    }
  }
  out->cost = cost;  // without the l² of the unassociated points
  out->associated = associated;
}

Aligner::Final Aligner::finalPass(const VoxelGrid& grid, const Eigen::Isometry3d& T) const {
  const std::size_t n = selected_.size();
  final_pull_.resize(n);
  const std::vector<Final> parts = inChunks<Final>(
      n, threadsFor(n), 1,
      [&](std::size_t b, std::size_t e, Final* f) { finalRange(grid, T, b, e, f); });
  Final out = parts[0];
  for (std::size_t k = 1; k < parts.size(); ++k) {
    out.cost += parts[k].cost;
    out.associated += parts[k].associated;
    out.information += parts[k].information;
    out.gradient += parts[k].gradient;
  }
  out.cost += static_cast<double>(n - out.associated) * grid.diagonalSquared();
  // The pulls summed by voxel (a voxel has one surfel), then their scatter.
  if (cluster_of_voxel_.size() < grid.voxelCapacity())
    cluster_of_voxel_.resize(grid.voxelCapacity(), -1);
  clusters_.clear();
  cluster_voxels_.clear();
  for (std::size_t i = 0; i < n; ++i) {
    if (std::isnan(final_pull_[i](0))) continue;
    const std::int32_t v = cache_voxel_[i];
    std::int32_t& c = cluster_of_voxel_[static_cast<std::size_t>(v)];
    if (c < 0) {
      c = static_cast<std::int32_t>(clusters_.size());
      clusters_.push_back(Eigen::Matrix<float, 6, 1>::Zero());
      cluster_voxels_.push_back(v);
    }
    clusters_[static_cast<std::size_t>(c)] += final_pull_[i];
  }
  double up[21] = {};  // the upper triangle of Σ g gᵀ, row by row
  for (const Eigen::Matrix<float, 6, 1>& gf : clusters_) {
    const Eigen::Matrix<double, 6, 1> g = gf.cast<double>();
    for (int r = 0, k = 0; r < 6; ++r)
      for (int c = r; c < 6; ++c) up[k++] += g(r) * g(c);
  }
  for (int r = 0, k = 0; r < 6; ++r)
    for (int c = r; c < 6; ++c, ++k) out.scatter(r, c) = out.scatter(c, r) = up[k];
  for (const std::int32_t v : cluster_voxels_) cluster_of_voxel_[static_cast<std::size_t>(v)] = -1;
  if (n > 0) {
    out.information /= static_cast<double>(n);
    out.gradient /= static_cast<double>(n);
    out.scatter /= static_cast<double>(n) * static_cast<double>(n);
  }
  return out;
}

double Aligner::cost(const VoxelGrid& grid, const Eigen::Isometry3d& grid_from_cloud) const {
  Association a;
  cache_slot_.assign(selected_.size(), -2);  // the grid may have changed since align()
  cache_surfel_.resize(selected_.size());
  cache_voxel_.resize(selected_.size());
  associate(grid, grid_from_cloud, 0.0, selected_.size(), &a);
  return a.cost;
}

double Aligner::costOf(const VoxelGrid& grid, const PointVector& points, const Eigen::Isometry3d& T,
                       std::size_t stride) {
  const Eigen::Matrix3f R = T.linear().cast<float>();
  const Eigen::Vector3f t = (T.translation() - grid.localOrigin()).cast<float>();
  double cost = 0.0;
  stride = std::max<std::size_t>(stride, 1);
  for (std::size_t i = 0; i < points.size(); i += stride) {
    const Eigen::Vector3f& p = points[i];
    if (!finitePoint(p)) continue;
    const Eigen::Vector3f q = R * p + t;
    const Surfel* s = grid.surfelAtLocal(q);
    if (s == nullptr) {
      cost += grid.diagonalSquared();  // v(p) ∉ H (eq. 2)
    } else {
      const float d = s->normal.dot(q) - s->offset;
      cost += static_cast<double>(d * d);
    }
  }
  return cost;
}

AlignResult Aligner::align(const VoxelGrid& grid, const PointVector& points,
                           const Eigen::Isometry3d& initial,
                           const std::optional<Eigen::Vector3d>& up) {
  AlignResult first = alignOnce(grid, points, initial, up);
  if (first.converged || !params_.polish || first.num_associated == 0) return first;
  // The Gauss–Newton step of Σ_{i∈I} (d_i + J_i ξ)² at the result, on the directions the points
  // constrain (AlignerParams::polish).
  const Eigen::SelfAdjointEigenSolver<Matrix6d> es(first.information);
  Vector6d xi = Vector6d::Zero();
  for (int k = 0; k < 6; ++k) {
    const double l = es.eigenvalues()(k);
    if (!(l >= params_.polish_min_information)) continue;
    const Vector6d v = es.eigenvectors().col(k);
    xi -= (v.dot(first.gradient) / l) * v;
  }
  if (!xi.allFinite() || xi.norm() < params_.translation_tolerance) return first;
  // T' : q ↦ exp([ω]×)(q − t) + t + τ with ξ = (ω·L, τ).
  Eigen::Isometry3d start = first.grid_from_cloud;
  const Eigen::Vector3d w = xi.head<3>() / kInformationLength;
  if (w.norm() > 0.0) {
    start.linear() =
        Eigen::AngleAxisd(w.norm(), w.normalized()).toRotationMatrix() * start.linear();
  }
  start.translation() += xi.tail<3>();
  AlignResult second = alignOnce(grid, points, start, up);
  if (!(second.regularized_cost < first.regularized_cost)) return first;
  second.iterations += first.iterations;
  second.lookups += first.lookups;
  second.association_seconds += first.association_seconds;
  second.solve_seconds += first.solve_seconds;
  second.polished = true;
  return second;
}

AlignResult Aligner::alignOnce(const VoxelGrid& grid, const PointVector& points,
                               const Eigen::Isometry3d& initial,
                               const std::optional<Eigen::Vector3d>& up) {
  AlignResult res;
  res.grid_from_cloud = initial;
  if (!initial.matrix().allFinite()) return res;
  selectPoints(points);
  const std::size_t N = selected_.size();
  res.num_points = N;
  if (N == 0) return res;
  const std::size_t n_coarse = orderCoarseFirst();
  // The lookup cache holds no slot yet (−2: not even "outside", −1).
  cache_slot_.assign(N, -2);
  cache_surfel_.resize(N);
  cache_voxel_.resize(N);

  PitchRollRegularizer reg;
  const bool use_reg =
      params_.pitch_roll_weight > 0.0 && up.has_value() && up->allFinite() && up->norm() > 1e-9;
  if (use_reg) {
    reg.weight = params_.pitch_roll_weight;
    reg.up_in_cloud = up->normalized();
    reg.num_points = N;
  }
  res.regularized = use_reg;

  const Eigen::Vector3d& o = grid.localOrigin();
  const double gate = params_.gate_distance;
  bool gated_stage = false;  // two-stage gate: converge ungated first, then gated
  // Coarse stage first (on the first n_coarse points), then all N: the same cost, eq. 5, on a
  // subset, so that the large early steps are cheap. The regularizer's λN/(2|I|) (eq. 14) uses
  // the active count, so that the weight per point is the same in both stages.
  bool coarse_stage = n_coarse < N;
  std::size_t n_active = coarse_stage ? n_coarse : N;
  if (use_reg) reg.num_points = n_active;
  Eigen::Isometry3d T = initial;
  Association a;
  res.iteration_costs.reserve(static_cast<std::size_t>(params_.max_iterations));
  // Acceleration state ([1] section IV-C).
  const double cos_aligned = std::cos(10.0 * M_PI / 180.0);
  Vector6d xi_prev = Vector6d::Zero();
  int aligned_steps = 0;
  bool extrapolated = false;
  double cost_before_extrapolation = 0.0, step_before_extrapolation = 0.0;
  Eigen::Isometry3d fallback = T;
  // One Algorithm 1 step from T on the active points: associate, then the closed form.
  // Returns false when I = ∅ (T* is returned unchanged, Algorithm 1).
  auto step = [&](const Eigen::Isometry3d& from, Eigen::Isometry3d* to) {
    auto t0 = Clock::now();
    associate(grid, from, gated_stage ? gate : 0.0, n_active, &a);
    res.lookups += n_active;
    res.association_seconds += secondsSince(t0);
    if (a.sums.count == 0) return false;
    t0 = Clock::now();
    // The step is solved in local coordinates: g(p, T) − o = R p + (t − o).
    *to = translated(o, solveStep(a.sums, translated(-o, from), use_reg ? &reg : nullptr));
    res.solve_seconds += secondsSince(t0);
    return true;
  };
  Eigen::Isometry3d Tn;
  for (int it = 0; it < params_.max_iterations; ++it) {
    bool have_step = step(T, &Tn);
    if (extrapolated) {
      // Keep the extrapolation if it did not raise C(T) ([1]), or if it brought T closer to the
      // fixed point of the steps (the step from it is shorter than the one before it) without
      // raising C by more than 1 % (a jump into another basin). The second test matters in the
      // tail of the iterations, where C's l² terms jump by l² whenever a point changes voxel and
      // outweigh the change of its point-to-plane terms; the first in the large early steps.
      const bool keep = have_step && (a.cost <= cost_before_extrapolation ||
                                      (increment(T, Tn).norm() < step_before_extrapolation &&
                                       a.cost <= 1.01 * cost_before_extrapolation));
      if (!keep) {
        T = fallback;
        have_step = step(T, &Tn);
        --res.extrapolations;
        aligned_steps = 0;
      }
      extrapolated = false;
    }
    res.iteration_costs.push_back(a.cost);
    if (!have_step) break;
    ++res.iterations;
    const double dt = (Tn.translation() - T.translation()).norm();
    const double dr = rotationAngle(Tn.linear() * T.linear().transpose());
    if (coarse_stage && dt < params_.coarse_tolerance_factor * params_.translation_tolerance &&
        dr < params_.coarse_tolerance_factor * params_.rotation_tolerance) {
      T = Tn;
      coarse_stage = false;
      n_active = N;
      if (use_reg) reg.num_points = N;
      aligned_steps = 0;
      xi_prev.setZero();
      continue;
    }
    if (dt < params_.translation_tolerance && dr < params_.rotation_tolerance) {
      T = Tn;
      if (gate > 0.0 && !gated_stage) {
        gated_stage = true;
        aligned_steps = 0;
        continue;
      }
      res.converged = true;
      break;
    }
    if (params_.accelerate) {
      const Vector6d xi = increment(T, Tn);
      const double nx = xi.norm(), np = xi_prev.norm();
      aligned_steps =
          (np > 0.0 && nx > 0.0 && xi.dot(xi_prev) > cos_aligned * nx * np) ? aligned_steps + 1 : 0;
      xi_prev = xi;
      if (aligned_steps >= 1 && nx < np) {
        // Linear convergence with ratio ρ leaves Σ_{j≥1} ρ^j = ρ/(1−ρ) steps of this size.
        const double rho = nx / np;
        const double ahead = std::min(rho / (1.0 - rho), 25.0);
        fallback = Tn;
        cost_before_extrapolation = a.cost;
        step_before_extrapolation = nx;
        T = applyIncrement(Tn, ahead * xi);
        extrapolated = true;
        aligned_steps = 0;
        xi_prev.setZero();
        ++res.extrapolations;
        continue;
      }
    }
    T = Tn;
  }
  if (extrapolated) {  // the loop ended on an unverified extrapolation
    Eigen::Isometry3d check;
    const bool have_step = step(T, &check);
    const bool keep = have_step && (a.cost <= cost_before_extrapolation ||
                                    (increment(T, check).norm() < step_before_extrapolation &&
                                     a.cost <= 1.01 * cost_before_extrapolation));
    if (!keep) {
      T = fallback;
      --res.extrapolations;
    }
  }
  res.grid_from_cloud = T;

  auto t0 = Clock::now();
  const Final f = finalPass(grid, T);
  res.association_seconds += secondsSince(t0);
  res.lookups += N;
  res.cost = f.cost;
  res.num_associated = f.associated;
  res.inlier_fraction = static_cast<double>(f.associated) / static_cast<double>(N);
  if (f.associated > 0) {
    const double unassociated = static_cast<double>(N - f.associated) * grid.diagonalSquared();
    res.residual_rms =
        std::sqrt(std::max(0.0, f.cost - unassociated) / static_cast<double>(f.associated));
  }
  res.information = f.information;
  res.gradient = f.gradient;
  res.residual_scatter = f.scatter;
  res.regularized_cost = res.cost;
  if (use_reg) {
    // eq. 13: C̄ = C − λN(ζ − 1)
    const double zeta = gravityAlignment(T.linear(), reg.up_in_cloud);
    res.regularized_cost -= reg.weight * static_cast<double>(N) * (zeta - 1.0);
  }
  return res;
}

AlignResult align(const VoxelGrid& grid, const PointVector& points,
                  const Eigen::Isometry3d& initial, const std::optional<Eigen::Vector3d>& up,
                  const AlignerParams& params) {
  Aligner a(params);
  return a.align(grid, points, initial, up);
}

}  // namespace ll3d_aligner
