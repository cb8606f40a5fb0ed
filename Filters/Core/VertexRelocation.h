// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file VertexRelocation.h
 * @brief Data-driven vertex relocation (r-adaptivity) of a conforming tetrahedral mesh.
 *
 * Isotropic refinement resolves a step-like feature only by shrinking cells (error ~ sqrt(h));
 * moving the vertices so that faces line up with the feature lowers the error at a fixed cell
 * count (r-adaptivity). A sweep visits every vertex whose star has an error density (SSE per
 * voxel, from the element systems) of at least VisitDensity times the mean, and descends the
 * exact L2 error of the star over its voxels, with the vertex value re-fitted (the link vertices
 * keep theirs) and the fit's pull towards the sampled value included; a candidate position's
 * voxel sums come from moments of the star at the start of the visit and the voxels that change
 * cell (see VertexRelocation.cxx, LaneSums). The gradient comes from the same sums:
 * moving the vertex by d changes the interpolant at x by -lambda_v(x) grad f_h . d. Steps of at
 * most a quarter of the shortest incident edge along -grad, shortened up to three times (to the
 * minimum of a quadratic model of the error along the step; see Visit), at most two steps per
 * sweep. A step is taken only when the star error drops and every star cell keeps its
 * orientation and at least a fraction of its mean-ratio quality and of the sine of its smallest
 * dihedral angle of the start, in world space (no slivers or caps), and no cell grows beyond
 * twice its voxels (the storage bound). The star's union stays the same region, so voxels only
 * move between the cells of the star. Boundary vertices move only within their box face or edge;
 * box corners stay. Between sweeps the caller refits all values (RelocationControl::Refit).
 *
 * Vertices that share no cell are independent: the sweep runs over a greedy colouring (largest
 * stars first, then by vertex id) of the edge graph, one colour after the other, the vertices of
 * one colour in parallel, so the result does not depend on the thread count. The topology is not
 * changed.
 */
#ifndef tetracast_VertexRelocation_h
#define tetracast_VertexRelocation_h

#include "ReductionInternal.h"

#include <cstdint>
#include <functional>
#include <vector>

namespace tetracast
{
namespace detail
{

struct RelocationControl
{
  int Sweeps = 1;
  /// A sweep visits the vertices whose star holds at least this multiple of the mesh's mean
  /// error per voxel. Measured (ratio of the RMS error to uniform downsampling at equal count,
  /// 3 flip rounds, 1 sweep): 1.0 -> 0.5 lowers MRI 46k 0.541 -> 0.537, CT head 46k 0.518 ->
  /// 0.506, 112k 0.384 -> 0.375; the relocation of 256^3 to 200k took about 0.2 s longer on
  /// one thread (0.8 -> 1.0 s on a shared 2-core machine).
  double VisitDensity = 0.5;
  /// A star cell must keep at least this fraction of its mean-ratio quality of the start and of
  /// the smallest sine of its dihedral angles (no slivers, caps or needles), in world space.
  /// The reduction passes ReductionOptions::QualityFraction (default 0.1); this default serves
  /// direct callers (the unit tests).
  double QualityFraction = 0.5;
  double Spacing[3] = { 1.0, 1.0, 1.0 }; ///< world units per index unit
  /// Per-cell floors of the mean ratio and of the smallest dihedral sine (world space) that
  /// replace QualityFraction times the start values when given (one per cell): the edge flips
  /// pass those of the bisection cells the flipped cells come from, so that flips and relocation
  /// together keep the same quality bound as the relocation alone.
  const std::vector<double>* MeanRatioFloor = nullptr;
  const std::vector<double>* SineFloor = nullptr;

  /// Pull of a vertex value towards Prior(x), as in SolveL2 (relative to the mean diagonal).
  double Regularization = 0.0;
  /// Normalised data sampled at index-space point x (NaN: no pull); may be empty.
  std::function<double(const double* x)> Prior;
  Monitor* Mon = nullptr;
  double Progress0 = 0.0, Progress1 = 1.0;
  /// Called between sweeps with the element systems passed to RelocateVertices updated (or, when
  /// they did not match the mesh, LeafMesh::Mom filled; see RelocateVertices): refits the vertex
  /// values (and then the systems); returns false to abort. Empty: a single sweep.
  std::function<bool(LeafMesh& mesh, std::vector<double>& u)> Refit;
};

struct RelocationStats
{
  std::int64_t Moves = 0;       ///< accepted moves
  std::int64_t Evaluations = 0; ///< star evaluations
  double StarSSEDrop = 0.0;     ///< sum of the accepted local error drops
  double StartSSE = 0.0;        ///< the mesh's L2 error (element systems) before the first sweep
  bool Aborted = false;
};

/**
 * Relocates the vertices of @a mesh (X, Tets, Begin/End into @a vox) given fitted values @a u
 * (updated for moved vertices) and the element systems @a em, @a eb, @a ec of the mesh (they
 * pick the vertices worth visiting and give the regularisation scale). On return @a vox is
 * re-partitioned by the new cells and Begin/End are updated. When the systems and FLo/FHi match
 * the mesh and Mom is empty (as the fit and the edge flips leave them), the systems and value
 * ranges of the cells a move changed are recomputed in place (the other cells keep theirs: same
 * vertices, same voxels in the same order) and Mom stays empty: ready for the fit, without a
 * pass over all voxels. Otherwise Mom holds every cell's moments (relative to its vertex 0, with
 * the exact value range), ready for ComputeElementSystems().
 */
RelocationStats RelocateVertices(LeafMesh& mesh,
  VoxelSet& vox,
  std::vector<double>& u,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec,
  const RelocationControl& ctl,
  const ParallelFor& pf);

/// Mean-ratio quality 12 (3V)^(2/3) / sum of squared edge lengths (1: regular, 0: flat).
double MeanRatio(const double* const P[4]);

/// Smallest sine of the cell's dihedral angles, 6V l_ij / (4 A_k A_l) over its edges ij.
double MinDihedralSine(const double* const P[4]);
/// MeanRatio() and MinDihedralSine() in world space of the cell with index-space vertices @a P.
void WorldQuality(const double* const P[4], const double spacing[3], double& meanRatio,
  double& sine);

} // namespace detail
} // namespace tetracast

#endif
