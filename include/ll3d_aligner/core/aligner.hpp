// Scan-to-grid ICP: voxel-lookup association (eq. 2-6) + closed-form steps (Algorithm 1) with the
// optional pitch/roll regularizer (eq. 7-15).
#pragma once

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "ll3d_aligner/core/closed_form.hpp"
#include "ll3d_aligner/core/types.hpp"
#include "ll3d_aligner/core/voxel_grid.hpp"

namespace ll3d_aligner {

/// Parameters of the ICP loop.
struct AlignerParams {
  int max_iterations = 50;              ///< cap on ICP steps per sweep (both stages together).
  double translation_tolerance = 1e-4;  ///< stop when a step moves T by less than this [m] ...
  double rotation_tolerance = 1e-5;     ///< ... and rotates it by less than this [rad].
  /// λ of eq. 13, independent of the number of points [cost m² per point per unit of (1 − ζ)];
  /// 0 disables the regularizer.
  double pitch_roll_weight = 10.0;
  /// Points used for alignment (a spread random subset; all points are still inserted).
  /// 0 uses every point.
  int max_alignment_points = 10000;
  /// Spatially even alignment sample [m]: the jittered stride first draws 4× the points it
  /// keeps, then keeps one point per cube of this edge in the cloud frame, then strides the
  /// survivors to max_alignment_points. A sweep's point density falls with range squared, so a
  /// plain stride gives a surface 2 m away ~100× the say of one at 20 m; a vehicle beside the
  /// sensor can then hold half the sample. Per cube, every surface counts by its area. 0 = off.
  double sample_cube = 0.0;
  /// Coarse stage: ICP first runs on this many of the alignment points (spread over the sweep)
  /// until its steps fall below coarse_tolerance_factor × the tolerances, then continues on all
  /// of them. The fixed point is that of the full subset; the coarse stage only makes the first,
  /// large steps cheaper. 0 disables it.
  int coarse_alignment_points = 2500;
  double coarse_tolerance_factor = 3.0;  ///< see coarse_alignment_points (≥ 1).
  /// Second stage: after the ungated ICP converges, continue keeping only associations with
  /// point-to-surfel distance below this [m]. 0 disables the second stage.
  double gate_distance = 0.0;
  /// Besl & McKay's accelerated ICP ([1] of the formulation, section IV-C): when two successive
  /// steps point the same way (within 10°) and shrink, the geometric tail of the sequence is
  /// extrapolated (at most 25 steps ahead) and kept if C(T) did not rise, or if the step from
  /// there is shorter and C(T) rose by less than 1 %. Each step stays the exact Algorithm 1; this
  /// only removes the slow linear convergence along planes.
  bool accelerate = true;
  std::uint32_t subsample_seed = 1;  ///< seed of the deterministic subsampling.
  /// An alignment that stops on max_iterations has not reached the fixed point along a weakly
  /// constrained direction (Algorithm 1's steps shrink the error there by only the fraction of
  /// points constraining it, per step: along a street, ~2 % a step): it is restarted once from
  /// the Gauss–Newton step of the point-to-plane cost at its result (directions whose information
  /// eigenvalue is ≥ polish_min_information), and the result of lower C̄ (eq. 13) kept.
  bool polish = true;
  double polish_min_information = 1e-3;  ///< see polish [-]
  /// Threads for the association passes of subsets of ≥ 20000 points (a thread per extra chunk
  /// and pass; below that the start-up costs more than it saves).
  /// Results are deterministic for a given count; 1 and 2 differ only by summation order.
  int threads = 1;
};

std::string validate(const AlignerParams& p);

/// 6x6 information matrix of the point-to-surfel residuals at the final association, for the
/// perturbation T' : q ↦ exp([ω]×)(q − t) + t + τ of grid_from_cloud (rotation about the sensor),
/// with ξ = (ω·L, τ), L = kInformationLength: H = Σ_i J_iᵀ J_i / N, J_i = [((q_i − t) × n_i)/L;
/// n_i]. An eigenvalue is roughly the fraction of the points that constrain its direction.
using Matrix6d = Eigen::Matrix<double, 6, 6>;
constexpr double kInformationLength = 10.0;  // [m]

/// The outcome of one alignment.
struct AlignResult {
  Eigen::Isometry3d grid_from_cloud = Eigen::Isometry3d::Identity();
  int iterations = 0;              ///< closed-form steps taken
  bool converged = false;          ///< the last stage stopped on the tolerances (not on the cap)
  std::size_t num_points = 0;      ///< N: finite points used for alignment
  std::size_t num_associated = 0;  ///< |I| at the final transform (eq. 4)
  double inlier_fraction = 0.0;    ///< |I| / N at the final transform
  double cost = 0.0;               ///< C(T) of eq. 5 at the final transform [m²]
  double residual_rms = 0.0;  ///< √(Σ_{i∈I} ‖g(p_i,T) − r_i‖² / |I|) at the final transform [m]
  bool regularized = false;       ///< the pitch/roll regularizer was on
  double regularized_cost = 0.0;  ///< C̄(T) of eq. 13 (equals cost when not regularized) [m²]
  /// C(T*) at the start of each step over the points active in it (the coarse subset during the
  /// coarse stage, all N after) [m²]
  std::vector<double> iteration_costs;
  int extrapolations = 0;                   ///< accepted accelerations (AlignerParams::accelerate)
  Matrix6d information = Matrix6d::Zero();  ///< see Matrix6d above
  /// Σ_{i∈I} J_i·d_i / N at the result (d_i the signed point-to-surfel distance): with
  /// `information`, the Gauss–Newton step of the point-to-plane cost, −H⁻¹·gradient (in ξ).
  Eigen::Matrix<double, 6, 1> gradient = Eigen::Matrix<double, 6, 1>::Zero();
  /// Σ_v g_v g_vᵀ / N² with g_v = Σ_{i∈I, v(i)=v} J_i·d_i: the residuals' pull summed by surfel
  /// (the points of one surfel share its error), in ξ. With `information` it is the sandwich
  /// (cluster-robust) covariance of the result, H⁻¹·residual_scatter·H⁻¹
  /// (measuredAlignmentCovariance).
  Matrix6d residual_scatter = Matrix6d::Zero();
  bool polished =
      false;  ///< the result comes from the Gauss–Newton restart (AlignerParams::polish)
  std::size_t lookups = 0;  ///< point → voxel lookups made (a machine-independent work count)
  double association_seconds = 0.0;  ///< time spent in voxel lookups and sums
  double solve_seconds = 0.0;        ///< time spent in the closed-form steps
};

/// Aligns sweeps to a VoxelGrid. Holds scratch buffers only (no per-call allocation once warm);
/// one instance per thread.
class Aligner {
 public:
  explicit Aligner(const AlignerParams& params = AlignerParams()) : params_(params) {}
  const AlignerParams& params() const { return params_; }
  void setParams(const AlignerParams& params) { params_ = params; }

  /// Aligns `points_in_cloud` to `grid` starting from `initial_grid_from_cloud`.
  /// `gravity_up_in_cloud` is u = R_L^C ẑ (eq. 9); when absent or when the weight is 0 the
  /// regularizer is off. Non-finite points are ignored. An empty cloud or an empty grid returns
  /// the initial transform with converged = false.
  AlignResult align(const VoxelGrid& grid, const PointVector& points_in_cloud,
                    const Eigen::Isometry3d& initial_grid_from_cloud,
                    const std::optional<Eigen::Vector3d>& gravity_up_in_cloud = std::nullopt);

  /// At least the points an alignment of `points` selects, `factor` times as many (≥ 1), into
  /// `out` (replaced): the finite ones when there are at most factor·max_alignment_points (0: no
  /// limit), else one in each of factor·max_alignment_points equal blocks, at a random place in
  /// the block (subsample_seed; a non-finite pick replaced by the next finite point of its
  /// block). With sample_cube > 0: 4·factor·max_alignment_points so drawn (all finite ones when
  /// fewer), the first in each cube kept, those strided to factor·max_alignment_points. factor 1
  /// is the alignment's own selection: align() of it selects all of it, in this order.
  void sampleOf(const PointVector& points, std::size_t factor, PointVector* out) const;

  /// C(T) of eq. 5 for the alignment subset of the last call (for tests and tools).
  double cost(const VoxelGrid& grid, const Eigen::Isometry3d& grid_from_cloud) const;

  /// C(T) of eq. 5 over every `stride`-th of `points` (0 and 1: all; non-finite ones skipped),
  /// independent of any call.
  static double costOf(const VoxelGrid& grid, const PointVector& points,
                       const Eigen::Isometry3d& grid_from_cloud, std::size_t stride = 1);

 private:
  struct Association {
    CorrespondenceSums sums;
    double cost = 0.0;           // C(T) of eq. 5, ungated
    std::size_t associated = 0;  // |I| ungated
  };
  void selectPoints(const PointVector& points) { sampleOf(points, 1, &selected_); }
  std::size_t orderCoarseFirst();  // moves the coarse subset to the front; returns its size
  struct Final {                   // the figures at the result
    double cost = 0.0;             // C(T) of eq. 5
    std::size_t associated = 0;    // |I|
    Matrix6d information = Matrix6d::Zero();
    Eigen::Matrix<double, 6, 1> gradient = Eigen::Matrix<double, 6, 1>::Zero();
    Matrix6d scatter = Matrix6d::Zero();
  };
  AlignResult alignOnce(const VoxelGrid& grid, const PointVector& points_in_cloud,
                        const Eigen::Isometry3d& initial_grid_from_cloud,
                        const std::optional<Eigen::Vector3d>& gravity_up_in_cloud);
  Final finalPass(const VoxelGrid& grid, const Eigen::Isometry3d& T) const;
  int threadsFor(std::size_t n) const;  // threads for a pass over n points
  void finalRange(const VoxelGrid& grid, const Eigen::Isometry3d& T, std::size_t begin,
                  std::size_t end, Final* out) const;
  void associateRange(const VoxelGrid& grid, const Eigen::Isometry3d& T, double gate,
                      std::size_t begin, std::size_t end, Association* out) const;
  // Associates the first n selected points (the coarse subset is at the front).
  void associate(const VoxelGrid& grid, const Eigen::Isometry3d& T, double gate, std::size_t n,
                 Association* out) const;

  const Surfel* lookup(const VoxelGrid& grid, const Eigen::Vector3f& q, std::size_t i) const;
  AlignerParams params_;
  PointVector selected_, scratch_;
  mutable PointVector sample_pre_;                // sampleOf's first stride (sample_cube)
  mutable std::vector<std::uint64_t> cube_keys_;  // sampleOf's open-addressing cube table
  // Per selected point: the slot of its voxel at the last lookup and that voxel's surfel (NaN
  // normal: none), valid during one align() (the grid is const there). Written by lookup(); the
  // association threads write disjoint ranges.
  mutable std::vector<std::int32_t> cache_slot_;
  mutable std::vector<Surfel> cache_surfel_;
  mutable std::vector<std::int32_t> cache_voxel_;  // the voxel at cache_slot_ (−1: none)
  // The final pass's J_i·d_i (NaN when unassociated), and its sums by voxel.
  mutable std::vector<Eigen::Matrix<float, 6, 1>> final_pull_;
  mutable std::vector<std::int32_t> cluster_of_voxel_;  // −1, or the index in clusters_
  mutable std::vector<Eigen::Matrix<float, 6, 1>> clusters_;
  mutable std::vector<std::int32_t> cluster_voxels_;
};

/// Convenience: one-shot alignment with a temporary Aligner.
AlignResult align(const VoxelGrid& grid, const PointVector& points_in_cloud,
                  const Eigen::Isometry3d& initial_grid_from_cloud,
                  const std::optional<Eigen::Vector3d>& gravity_up_in_cloud,
                  const AlignerParams& params);

}  // namespace ll3d_aligner
