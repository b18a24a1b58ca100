// What one sweep saw in each direction: the nearest return per direction bin, for the grid's
// free-space test (GridParams::free_space_hold_sweeps).
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "ll3d_aligner/core/types.hpp"

namespace ll3d_aligner {

/// The nearest return of one sweep in each direction from the cloud frame's origin (the sensor's,
/// as drivers publish), binned on the six faces of a cube (kSide × kSide bins a face: 0.9° at a
/// face's centre, 0.45° at its corners), as squared ranges; a bin no point fell in holds +inf.
/// No trigonometry: a point's bin is its two minor coordinates over its major one.
class RangeImage {
 public:
  static constexpr int kSideBits = 7;
  static constexpr int kSide = 1 << kSideBits;
  static constexpr std::size_t kBytes = sizeof(float) * 6 * kSide * kSide;  ///< the image's heap

  RangeImage();
  /// Rebuilds the image from `points` (cloud frame); non-finite and zero points are skipped.
  /// Four points' bins at a time where SSE2 is there, with the scalar form's arithmetic
  /// operation by operation: the same image as buildPortable() (tested).
  void build(const PointVector& points);
  /// build() one point at a time (the reference of the test).
  void buildPortable(const PointVector& points);
  /// The image: 6·kSide² nearest squared ranges, face-major, then v, then u (+inf: no return).
  const std::vector<float>& squaredRanges() const { return r2_; }
  /// True when the sweep saw through `p` (cloud frame): its bin and the bins around it on the
  /// same face have returns, all more than `margin` beyond |p|. A return nearer than that, or no
  /// return in p's own bin (no evidence), is false. Conservative by construction: a surface the
  /// sweep hit has its own returns in p's bin, so it is never seen through.
  bool seenThrough(const Eigen::Vector3d& p, double margin) const { return look(p, margin) > 0; }
  /// seenThrough() with its "no evidence" told apart: −1 when p's own bin has no return (the
  /// sweep did not look there, or p is a zero or non-finite point), 1 when seen through, else 0.
  int look(const Eigen::Vector3d& p, double margin) const;

 private:
  // The bin of direction (x, y, z), or −1 for the zero or a non-finite vector.
  static int binOf(float x, float y, float z, int* face, int* u, int* v);
  // Points [from, end) into the image one at a time (binOf, squaredNorm).
  void addOneAtATime(const PointVector& points, std::size_t from);
  std::vector<float> r2_;  // 6·kSide² nearest squared ranges, face-major, then v, then u
};

}  // namespace ll3d_aligner
