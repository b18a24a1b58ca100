// The voxel grid G = (H, P) of the formulation (section II) over the bounded LL3D volume.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "ll3d_aligner/core/range_image.hpp"
#include "ll3d_aligner/core/types.hpp"

namespace ll3d_aligner {

/// Parameters of the voxel grid and of its bounded volume. Units: metres.
struct GridParams {
  double voxel_size = 0.5;       ///< s, voxel edge [m]; l = √3·s is the voxel diagonal (eq. 2).
  double half_extent_xy = 50.0;  ///< x/y half-width of the box that follows the vehicle [m].
  double z_min = -20.0;          ///< lower z bound of the volume in the grid frame [m].
  double z_max = 30.0;           ///< upper z bound of the volume in the grid frame [m].
  int min_points = 5;            ///< points a voxel needs before it may hold a surfel.
  /// Planarity test: a surfel is valid when λ0 < max_planarity_ratio·λ1 (smallest vs middle
  /// eigenvalue of the voxel's covariance).
  double max_planarity_ratio = 0.1;
  /// Cap on the points a voxel counts. Past it each new point enters with weight
  /// 1/max_points_per_voxel (an exponential moving average), so a voxel keeps adapting to a
  /// changing world instead of freezing after its first thousand points. The points of one
  /// insert enter together with equal weights (in all, the weight they would have one by one):
  /// the moments do not depend on the order of the points in the cloud. (One by one, a voxel one
  /// sweep saturates would hold only that sweep's last points: in the sensor's column order, a
  /// narrow strip of a wall or of the ground.)
  int max_points_per_voxel = 100;
  /// Lazy surfel refresh: a voxel's plane is refitted when the points added since its last fit
  /// reach this fraction of its weight (young voxels at every insert, saturated far ones every
  /// few sweeps); a surfel thus always reflects ≥ 1 − this of its voxel's weight. 0 refits every
  /// changed voxel after every insert.
  double surfel_refresh_fraction = 0.1;
  /// A voxel joins the map (may hold a surfel) once points of a second insert land in it, within
  /// this many inserts of its first; a voxel no second insert confirms is dropped. Static
  /// surfaces are seen again by the next sweeps; a vehicle driving at more than a voxel per sweep
  /// is not, and leaves no trail of phantom surfaces in the map. The first insert into an empty
  /// grid is confirmed as it is (a start needs a map). 0 = every voxel at once.
  int confirm_sweeps = 10;
  /// A voxel that one of the three sweeps before its first saw through (their returns in its
  /// direction all came from more than two voxels beyond its points: it was free space then)
  /// holds something that moved in. A vehicle passing beside the sensor fills the same voxels
  /// over many sweeps, which confirm_sweeps cannot tell from a wall; in the map, its side would
  /// pull the next sweeps' alignment along with it. Such a voxel joins the map only after this
  /// many inserts without that evidence (until then it is tentative and holds no surfel; it is
  /// dropped as any tentative voxel once nothing lands in it). Rays start at the cloud frame's
  /// origin: the sensor's, as drivers publish. 0 = off.
  int free_space_hold_sweeps = 30;
};

/// Returns an empty string when `p` is valid, else a message naming the bad field and its range
/// (the ranges of core/params.hpp's table).
std::string validate(const GridParams& p);
/// Most slots the dense index of a grid may have (1 GiB of int32).
constexpr double kMaxGridSlots = 256.0 * 1024.0 * 1024.0;

/// The plane of a voxel's covariance C (symmetric positive semi-definite; xx xy xz yy yz zz):
/// its smallest eigenvalue λ0, the middle one λ1 and the unit eigenvector of λ0 (Theorem 1: the
/// least-squares plane's normal). Without trigonometry: λ0 by Newton's method on the
/// characteristic polynomial from 0 (monotone there: the polynomial is concave and increasing
/// left of its smallest root), λ1 from the remaining quadratic, the normal from the rows of
/// C − λ0·I. Returns false when C is zero or not finite; falls back to Eigen's closed form when
/// the iteration does not settle (a repeated smallest eigenvalue, never a plane).
bool smallestEigenpair(const float cov[6], double* lambda0, double* lambda1,
                       Eigen::Vector3d* normal);

/// A surfel in the grid's local coordinates (relative to VoxelGrid::localOrigin()):
/// the plane {x : normal·x = offset}. Inside the grid a NaN normal marks "no valid surfel".
struct Surfel {
  Eigen::Vector3f normal;
  float offset;
};
static_assert(sizeof(Surfel) == 4 * sizeof(float), "Aligner reads a Surfel as 4 floats");

/// Moments of one voxel, in the grid frame (for tests, inspection and serialization).
struct VoxelMoments {
  Eigen::Vector3i key;
  double count = 0.0;  ///< weight of the points counted (capped at max_points_per_voxel)
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  Eigen::Matrix3d covariance = Eigen::Matrix3d::Zero();
  bool has_surfel = false;
  bool confirmed = true;  ///< part of the map (GridParams::confirm_sweeps), not tentative
};

/// A voxel grid over a box of (2·half_extent_xy)² × (z_max − z_min) that follows the vehicle.
/// Storage is a dense ring-buffer index over the box (no hashing; O(1) lookup), so memory is
/// bounded by the box, not by the distance driven. Voxels leaving the box when the centre moves
/// are dropped.
class VoxelGrid {
 public:
  explicit VoxelGrid(const GridParams& params = GridParams());
  /// The part of VoxelGrid(params)'s box between the keys `key_min` and `key_max` (inclusive;
  /// clamped to the box; a point's key is keyOf() of it), with that grid's local coordinates: the
  /// same points give it bit-identical voxels there, and its slot table is only the part's. For
  /// the grid of one sweep, sized to the sweep's own extent. recenter() moves it as any grid.
  VoxelGrid(const GridParams& params, const Eigen::Vector3i& key_min,
            const Eigen::Vector3i& key_max);

  const GridParams& params() const { return params_; }
  double voxelSize() const { return s_; }
  /// l², the cost of a point in a voxel without a surfel (eq. 2, Theorem 1).
  double diagonalSquared() const { return 3.0 * s_ * s_; }

  /// Moves the box so that its x/y centre is near `centre_in_grid` (z bounds are fixed).
  /// Voxels that leave the box are dropped.
  void recenter(const Eigen::Vector3d& centre_in_grid);
  /// Centre of the current box in the grid frame.
  Eigen::Vector3d centre() const;

  /// Inserts the points (cloud frame) under `grid_from_cloud`, skipping non-finite points and
  /// points outside the box, then refreshes the surfels of the voxels that changed.
  /// Returns the number of points inserted.
  std::size_t insert(const PointVector& points_in_cloud, const Eigen::Isometry3d& grid_from_cloud);
  /// insert() through its portable scalar form (the one of targets without SSE2; the same
  /// arithmetic, bit-identical results). For tests.
  std::size_t insertPortable(const PointVector& points_in_cloud,
                             const Eigen::Isometry3d& grid_from_cloud);

  /// Drops every voxel; keeps the box where it is.
  void clear();

  /// Sets the moments of the voxel `m.key` (grid frame; count > 0) and refreshes its surfel.
  /// Returns false when the key is outside the box or the moments are not finite.
  bool setVoxel(const VoxelMoments& m);

  /// A grid over the same box with voxels `factor` times larger, whose moments are the exact
  /// union of this grid's voxels (parallel-axis combination). For coarse-to-fine alignment.
  VoxelGrid coarsened(int factor) const;

  /// Grid coordinates of local coordinate 0 (a multiple of the voxel size; the box's minimum
  /// corner, but for the part of a box above, where it is the whole box's).
  /// Per-point work is done relative to it so that float stays exact far from the grid origin.
  const Eigen::Vector3d& localOrigin() const { return origin_; }

  /// The surfel of the voxel containing `q_local` (local coordinates), or nullptr when that voxel
  /// is outside the box or has no valid surfel (v(p) ∉ H, eq. 2).
  const Surfel* surfelAtLocal(const Eigen::Vector3f& q_local) const {
    return surfelAtSlot(slotOfLocal(q_local));
  }
  /// Whether some voxel is held out of the map now (GridParams::free_space_hold_sweeps).
  bool anyHeld() const { return inserts_ < held_until_max_; }
  /// Whether a point at `q_local` (local coordinates) is where something moved in: in the column
  /// (kColumnVoxels² voxel columns, every z) of a voxel held out of the map now (free space a few
  /// sweeps ago, occupied since: a vehicle passing; the ground it stands on is in the column), or
  /// outside the map (no voxel, or a tentative one) where one of the last kSeenSweeps + 1 inserts
  /// saw through (a vehicle's first sweep in new space).
  bool movedInAtLocal(const Eigen::Vector3f& q_local) const {
    if (held_columns_.empty()) return false;
    const float fx = q_local.x() * inv_s_, fy = q_local.y() * inv_s_;
    if (!(fx >= lo_[0] && fy >= lo_[1] && fx < hi_[0] && fy < hi_[1])) return false;  // also NaN
    // (Local indices are ≥ 0: the cast floors.)
    const int cx = columnKey(static_cast<int>(fx) + ox_),
              cy = columnKey(static_cast<int>(fy) + oy_);
    const HeldColumn& c = held_columns_[columnSlot(cx, cy)];
    if (inserts_ < c.until && c.cx == cx && c.cy == cy) return true;
    const float fz = q_local.z() * inv_s_;
    if (!(fz >= lo_[2] && fz < hi_[2])) return false;
    return seenThroughOutsideTheMap(
        q_local, slotOfRelative(static_cast<int>(fx), static_cast<int>(fy), static_cast<int>(fz)));
  }
  /// surfelAtLocal() in its two steps: the slot of a point's voxel (−1 outside the box; a slot
  /// names a voxel until the grid changes), then the surfel there. A caller that looks the same
  /// points up again under a slightly different pose can skip the second step while the slot
  /// stays the same (Aligner).
  std::int32_t slotAtLocal(const Eigen::Vector3f& q_local) const { return slotOfLocal(q_local); }
  const Surfel* surfelAtSlot(std::int32_t slot) const {
    if (slot < 0) return nullptr;
    return surfelOfVoxel(slot_to_voxel_[static_cast<std::size_t>(slot)]);
  }
  /// The surfel of voxel `v` (voxelAtSlot()), nullptr when v < 0 or it has none.
  const Surfel* surfelOfVoxel(std::int32_t v) const {
    if (v < 0) return nullptr;
    // Validity lives in the surfel itself (a NaN normal when the voxel has none): two dependent
    // loads per lookup instead of three.
    const Surfel& s = surfels_[static_cast<std::size_t>(v)];
    return std::isnan(s.normal.x()) ? nullptr : &s;
  }
  /// The index of the voxel at `slot` (a valid slot), −1 when none is there; indices are below
  /// voxelCapacity() and name a voxel until the grid changes.
  std::int32_t voxelAtSlot(std::int32_t slot) const {
    return slot_to_voxel_[static_cast<std::size_t>(slot)];
  }
  std::size_t voxelCapacity() const { return voxels_.size(); }
  /// Same in grid coordinates, with the plane returned in grid coordinates (for tests/tools).
  std::optional<Eigen::Vector4d> surfelPlaneAt(const Eigen::Vector3d& p_grid) const;

  /// v(p) = floor(p / s) (eq. 2), each component saturated at ±kMaxKey (a point that far, or a
  /// NaN, is outside every box: recenter keeps the box within ±1e9).
  Eigen::Vector3i keyOf(const Eigen::Vector3d& p_grid) const { return keyOf(p_grid, s_); }
  /// The same for a grid of voxel size `s`, without one (e.g. to size the part of a box).
  static Eigen::Vector3i keyOf(const Eigen::Vector3d& p_grid, double s) {
    return Eigen::Vector3i(cell(p_grid.x(), s), cell(p_grid.y(), s), cell(p_grid.z(), s));
  }
  bool contains(const Eigen::Vector3i& key) const;
  std::optional<VoxelMoments> moments(const Eigen::Vector3i& key) const;
  /// Of the voxels holding at least `min_count` points whose mean lies in a direction a sweep
  /// with the view `image` (its RangeImage, cloud frame) taken at `grid_from_cloud` has a return
  /// in, the fraction it saw through (a return more than two voxels beyond, RangeImage::look); 0
  /// without such voxels.
  double seenThroughVoxels(const RangeImage& image, const Eigen::Isometry3d& grid_from_cloud,
                           std::uint32_t min_count) const;
  /// All voxels (order unspecified).
  std::vector<VoxelMoments> allVoxels() const;

  /// One voxel exactly as the grid holds it, for core/map_io. A map saved through moments() and
  /// loaded through setVoxel() is not bit-identical: moments() goes through an absolute double
  /// mean (a mean far from the grid origin loses its last float bits) and a surfel's offset
  /// carries the float rounding of the recenters since its last refresh, which a refresh redoes
  /// differently. Kept inline here so that a change of Voxel's layout updates it in one place.
  struct StoredVoxel {
    Eigen::Vector3i key;
    float count;           ///< capped weight
    Eigen::Vector3f mean;  ///< relative to the voxel centre
    float cov[6];          ///< covariance xx xy xz yy yz zz
    Surfel surfel;         ///< local coordinates; NaN normal.x() = no surfel
  };
  /// The live, confirmed voxels in storage order (the order coarsened() sums them in).
  std::vector<StoredVoxel> storedVoxels() const {
    std::vector<StoredVoxel> out;
    out.reserve(numVoxels());
    for (std::size_t v = 0; v < voxels_.size(); ++v) {
      const Voxel& x = voxels_[v];
      if (!x.alive || !x.confirmed) continue;
      StoredVoxel s{x.key, x.count, x.mean, {}, surfels_[v]};
      std::copy(std::begin(x.cov), std::end(x.cov), std::begin(s.cov));
      if (!x.has_surfel) {
        // Only normal.x() marks "none" in the grid; the rest is stale: write a canonical form.
        s.surfel = Surfel{Eigen::Vector3f(std::numeric_limits<float>::quiet_NaN(), 0.f, 0.f), 0.f};
      }
      out.push_back(s);
    }
    return out;
  }
  /// Adds a voxel as stored, surfel included (no refresh), confirmed (GridParams::confirm_sweeps).
  /// The caller (core/map_io) has checked the values; false when the key is outside the box or
  /// already present.
  bool addStoredVoxel(const StoredVoxel& s) {
    const std::int32_t slot = slotOfKey(s.key);
    if (slot < 0 || slot_to_voxel_[static_cast<std::size_t>(slot)] >= 0) return false;
    const std::int32_t v = allocateVoxel();
    slot_to_voxel_[static_cast<std::size_t>(slot)] = v;
    Voxel& x = voxels_[static_cast<std::size_t>(v)];
    x.key = s.key;
    x.count = s.count;
    x.mean = s.mean;
    std::copy(std::begin(s.cov), std::end(s.cov), std::begin(x.cov));
    x.has_surfel = !std::isnan(s.surfel.normal.x());
    x.pending = 0.f;
    x.dirty = false;
    x.alive = true;
    x.confirmed = true;
    ++num_confirmed_;
    x.born = inserts_;
    surfels_[static_cast<std::size_t>(v)] = s.surfel;
    if (x.has_surfel) ++num_surfels_;
    return true;
  }

  /// Timing of the last insert() (for benchmarks and diagnostics).
  struct InsertStats {
    double insert_seconds = 0.0;      ///< the points' moments, by voxel, and the free-space check
    double free_space_seconds = 0.0;  ///< of insert_seconds, the free-space check and its view
    double refresh_seconds = 0.0;     ///< their merge into the voxels, and the surfel refresh
    std::size_t refreshed = 0;        ///< voxels refreshed
  };
  const InsertStats& lastInsertStats() const { return stats_; }

  std::size_t numVoxels() const { return voxels_.size() - free_.size(); }
  /// Voxels seen by one insert only so far, not part of the map yet (GridParams::confirm_sweeps).
  std::size_t numTentative() const { return tentative_.size(); }
  std::size_t numSurfels() const { return num_surfels_; }
  /// Bytes held by the grid's containers (capacity, not size).
  std::size_t memoryBytes() const;

 private:
  static constexpr int kMaxKey = 2000000000;
  static int cell(double v, double s) {
    const double f = std::floor(v / s);
    if (!(f > -kMaxKey)) return -kMaxKey;  // also NaN
    return f < kMaxKey ? static_cast<int>(f) : kMaxKey;
  }
  struct Voxel {
    Eigen::Vector3i key;
    float count;           // capped weight
    Eigen::Vector3f mean;  // relative to the voxel centre
    float cov[6];          // covariance xx xy xz yy yz zz
    float pending;         // points added since the surfel was last fitted
    std::uint32_t born;    // the insert that created it (GridParams::confirm_sweeps)
    bool has_surfel;
    bool dirty;
    bool alive;
    bool confirmed;  // seen by a second insert (or confirmed as it came)
  };

  std::int32_t slotOfLocal(const Eigen::Vector3f& q) const {
    // Local coordinates put the box at [lx·s, (lx + nx)·s) × ... (lx = ly = lz = 0 but for the
    // part of a box). Range checks on the floats before any cast (a cast of an out-of-range
    // float is UB).
    const float fx = q.x() * inv_s_, fy = q.y() * inv_s_, fz = q.z() * inv_s_;
    if (!(fx >= lo_[0] && fy >= lo_[1] && fz >= lo_[2] && fx < hi_[0] && fy < hi_[1] &&
          fz < hi_[2])) {
      return -1;  // also rejects NaN
    }
    return slotOfRelative(static_cast<int>(fx), static_cast<int>(fy), static_cast<int>(fz));
  }
  // (ix, iy, iz): a voxel's local index (key − origin key), inside the box.
  std::int32_t slotOfRelative(int ix, int iy, int iz) const {
    int sx = ix + ring_x_, sy = iy + ring_y_;
    if (sx >= nx_) sx -= nx_;
    if (sy >= ny_) sy -= ny_;
    return slotOfRing(sx, sy, iz - lz_);
  }
  // The slot table is tiled in bricks of 4 × 4 × 1 voxels, one 64-byte cache line each, so that
  // the horizontal neighbours a sweep's consecutive points fall in (along a ring, on the ground)
  // share cache lines. Measured with cachegrind on `ll3d_bench_core --micro 1`: L1 data misses
  // −26 % in association and −16 % in insert against the plain x-y-z layout (2 × 2 × 4 bricks:
  // −13 % and −7 %).
  static constexpr int kTileX = 2, kTileY = 2, kTileZ = 0;  // log2 of the brick's sides
  std::int32_t slotOfRing(int sx, int sy, int iz) const {
    const int brick = ((sx >> kTileX) * tiles_y_ + (sy >> kTileY)) * tiles_z_ + (iz >> kTileZ);
    return (brick << (kTileX + kTileY + kTileZ)) |
           ((sx & ((1 << kTileX) - 1)) << (kTileY + kTileZ)) |
           ((sy & ((1 << kTileY) - 1)) << kTileZ) | (iz & ((1 << kTileZ) - 1));
  }
  std::int32_t slotOfKey(const Eigen::Vector3i& key) const;
  void dropSlot(std::size_t slot);
  std::int32_t allocateVoxel();  // from the free list, else a new one
  template <bool kSimd>
  std::size_t insertImpl(const PointVector& points, const Eigen::Isometry3d& grid_from_cloud);
  void mergeBatch(std::size_t v);  // batch_[v] into voxel v (GridParams::max_points_per_voxel)
  void refreshSurfel(std::size_t v);
  void allocateSlots();  // the slot table of (nx, ny, nz), empty; lz and z's bounds
  // The box's minimum corner key (kx0, ky0) in x, y and the origin's key (ox, oy) there.
  void setWindow(int kx0, int ky0, int ox, int oy);

  GridParams params_;
  double s_;
  float inv_s_;
  int nx_, ny_, nz_;
  int tiles_y_, tiles_z_;  // bricks along y and z (see slotOfRing)
  int kx0_, ky0_, kz0_;    // key of the box's minimum corner
  int ox_, oy_, oz_;       // key of the local origin (the corner's but for the part of a box)
  int lz_;                 // kz0 − oz
  float lo_[3], hi_[3];    // the box in local voxel units: [k0 − o, k0 − o + n) per axis
  int ring_x_, ring_y_;  // the slot column of local index 0: kx0 mod nx − (kx0 − ox), in y too
  Eigen::Vector3d origin_;  // (ox, oy, oz)·s
  std::vector<std::int32_t> slot_to_voxel_;
  std::vector<Voxel> voxels_;
  std::vector<Surfel> surfels_;  // parallel to voxels_
  // The moments of one insert's points of a voxel (count, mean relative to the voxel centre,
  // covariance xx xy xz yy yz zz), merged into it at the end of the insert; zero between inserts.
  struct Batch {
    float count = 0.f;
    float mean[3] = {0.f, 0.f, 0.f};
    float cov[6] = {0.f, 0.f, 0.f, 0.f, 0.f, 0.f};
  };
  std::vector<Batch> batch_;   // parallel to voxels_
  std::vector<double> decay_;  // (1 − 1/max_points_per_voxel)^e, e = 0, 1, ... (mergeBatch)
  std::vector<std::int32_t> free_;
  std::vector<std::int32_t> dirty_;
  std::vector<std::int32_t> tentative_;  // unconfirmed voxels (GridParams::confirm_sweeps)
  // GridParams::free_space_hold_sweeps: the insert before which each voxel may not join the map
  // (parallel to voxels_; held_until_max_ the latest of them), the voxels this insert creates or
  // confirms (checked after the points' pass: checkFreeSpace), and what the last kSeenSweeps + 1
  // inserts saw, each with its pose (a ring by insert number).
  static constexpr std::uint32_t kSeenSweeps = 3;
  struct Seen {
    RangeImage image;
    Eigen::Isometry3d cloud_from_grid = Eigen::Isometry3d::Identity();
    std::uint32_t insert = 0;  // 0: none yet
  };
  std::vector<std::uint32_t> hold_until_;
  std::uint32_t held_until_max_ = 0;
  std::vector<std::int32_t> checking_;
  std::vector<Seen> seen_;
  // The columns of held voxels (kColumnVoxels² voxel columns each), in a table indexed by column
  // key modulo its power-of-two sides, which exceed the box's (each entry keeps its key: one
  // left by a column since outside the box never matches). A held voxel's column is held at
  // least as long as the voxel.
  static constexpr int kColumnVoxels = 2;
  struct HeldColumn {
    int cx = std::numeric_limits<int>::min(), cy = std::numeric_limits<int>::min();
    std::uint32_t until = 0;
  };
  std::vector<HeldColumn> held_columns_;
  int column_mask_x_ = 0, column_mask_y_ = 0, column_shift_ = 0;
  static int columnKey(int k) {
    return k >= 0 ? k / kColumnVoxels : -((-k - 1) / kColumnVoxels) - 1;
  }
  std::size_t columnSlot(int cx, int cy) const {
    return (static_cast<std::size_t>(cx & column_mask_x_) << column_shift_) |
           static_cast<std::size_t>(cy & column_mask_y_);
  }
  // The voxels of checking_ against the views of the kSeenSweeps inserts before their first: one
  // seen through is held; one held goes back to tentative. Then this insert's view is kept.
  void checkFreeSpace(const PointVector& points, const Eigen::Isometry3d& grid_from_cloud);
  // A voxel's mean in grid coordinates (its centre plus its mean's offset).
  Eigen::Vector3d meanOf(const Voxel& v) const {
    return (v.key.cast<double>() + Eigen::Vector3d::Constant(0.5)) * s_ + v.mean.cast<double>();
  }
  // movedInAtLocal()'s second case.
  // (`slot`: q_local's, in the box.)
  bool seenThroughOutsideTheMap(const Eigen::Vector3f& q_local, std::int32_t slot) const;
  // What "seen through" means: every return around the direction more than this beyond.
  double seenThroughMargin() const { return 2.0 * s_; }
  std::uint32_t inserts_ = 0;  // inserts so far
  std::size_t num_confirmed_ = 0;
  std::size_t num_surfels_ = 0;
  InsertStats stats_;
};

}  // namespace ll3d_aligner
