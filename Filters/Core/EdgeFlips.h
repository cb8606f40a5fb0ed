// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file EdgeFlips.h
 * @brief Data-dependent topology changes (2-3, 3-2 and 4-4 flips) of a conforming tetrahedral
 * mesh.
 *
 * Bisection only ever splits along the Kuhn lattice directions; a sharp oblique feature is then
 * crossed by edges that a different triangulation of the same vertices would avoid (the 2-D
 * analogue are the data-dependent triangulations of Dyn, Levin and Rippa). A flip replaces the
 * cells of a small region by another triangulation of the same vertices:
 *  - 2-3: an interior face abc shared by abcd and abce becomes the three cells around the edge
 *    de, when de crosses the interior of abc;
 *  - 3-2: the inverse, for an interior edge de with exactly three incident cells;
 *  - 4-4: an interior edge with exactly four incident cells (an octahedron around it) is
 *    replaced by one of the two diagonals of its link quadrilateral. Bisection meshes are full
 *    of coplanar configurations where 2-3 flips would make flat cells; on the measured data
 *    most accepted flips are 4-4 flips.
 * The union of the cells does not change, so the region's voxels are only redistributed among
 * the new cells, and the exact SSE of the region with the vertex values fixed decides: a flip is
 * made only when it lowers that SSE, the volumes add up (no overlap, no fold), and every new
 * cell keeps, in world space, a mean-ratio quality and a smallest dihedral-angle sine of at
 * least the floors of the cells it replaces. A start cell's floors are QualityFraction times its
 * own values (or given), new cells inherit the smallest floors of the cells they replace, so
 * a cell is never worse than QualityFraction of the start cells it comes from (no slivers); the
 * floors are returned for the relocation, which then keeps the same bound.
 *
 * Rounds: the candidates (faces and three- or four-cell edges of the active cells; at the start
 * every cell is active, but only regions with at least DensityFactor times the mean error density
 * are evaluated) are evaluated in parallel; then, in order of decreasing gain (ties in candidate
 * order), every candidate whose cells no earlier flip of the round touched is applied, serially.
 * The new cells are active in the next round (a region whose cells did not change keeps its
 * gain, so only new regions need an evaluation). The result does not depend on the thread
 * count. The vertices and their values do not change; the cell count changes by +1 per 2-3 and
 * -1 per 3-2 flip (MaxCellGrowth caps the net growth).
 */
#ifndef tetracast_EdgeFlips_h
#define tetracast_EdgeFlips_h

#include "ReductionInternal.h"

#include <cstdint>
#include <vector>

namespace tetracast
{
namespace detail
{

struct FlipControl
{
  int Rounds = 3;               ///< at most this many rounds (each: evaluate, then apply)
  /// See the file comment. The reduction passes ReductionOptions::QualityFraction (default
  /// 0.1); this default serves direct callers (the unit tests).
  double QualityFraction = 0.5;
  double Spacing[3] = { 1.0, 1.0, 1.0 }; ///< world units per index unit
  /// A start candidate is evaluated only when its cells' SSE per voxel is at least this multiple
  /// of the mesh's mean (0: every candidate).
  double DensityFactor = 1.0;
  /// Net cell count change allowed (2-3 flips minus 3-2 flips); a 2-3 flip that would exceed it
  /// is skipped. Negative: no limit.
  std::int64_t MaxCellGrowth = -1;
  /// Per-cell quality floors of the input (as FlipStats returns them) that replace
  /// QualityFraction times the start values when given (one per cell).
  const std::vector<double>* MeanRatioFloor = nullptr;
  const std::vector<double>* SineFloor = nullptr;
  Monitor* Mon = nullptr;
  double Progress0 = 0.0, Progress1 = 1.0;
};

struct FlipStats
{
  std::int64_t Flips23 = 0;
  std::int64_t Flips32 = 0;
  std::int64_t Flips44 = 0;
  std::int64_t Evaluations = 0;
  int Rounds = 0;
  double SSEDrop = 0.0; ///< sum of the accepted drops (vertex values fixed)
  bool Aborted = false;
  bool Failed = false; ///< internal inconsistency (mesh and voxels are left unchanged)
  /// Per output cell: its quality floors (mean ratio, smallest dihedral sine, world space),
  /// QualityFraction times those of the start cell it is or the least of the start cells it
  /// comes from (for RelocationControl).
  std::vector<double> MeanRatioFloor, SineFloor;
};

/**
 * Flips the cells of @a mesh (X, Tets, Begin/End into @a vox, Level) for the vertex values @a u
 * (normalised, one per vertex). On return Tets/Level hold the new cells, @a vox is re-partitioned
 * by them and Begin/End are updated. With the element systems @a em, @a eb, @a ec of the input
 * mesh and its FLo/FHi, those are updated (the unchanged cells keep theirs, the new cells get
 * theirs from their voxels) and Mom is left empty; otherwise Mom holds every cell's moments
 * (relative to its vertex 0), ready for ComputeElementSystems(), and FLo/FHi are cleared.
 */
FlipStats FlipEdges(LeafMesh& mesh,
  VoxelSet& vox,
  const std::vector<double>& u,
  const FlipControl& ctl,
  const ParallelFor& pf,
  SystemArray* em = nullptr,
  SystemArray* eb = nullptr,
  SystemArray* ec = nullptr);

} // namespace detail
} // namespace tetracast

#endif
