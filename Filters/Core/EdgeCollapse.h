// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file EdgeCollapse.h
 * @brief Data-driven coarsening (edge collapses) of a conforming tetrahedral mesh.
 *
 * Refinement by bisection cannot take a cell back: every bisection splits the cells around the
 * refinement edge, and conformity makes cells in smooth regions smaller than the data needs
 * them. Refining past the cell target and then collapsing the edges whose removal costs the
 * least error moves those cells to where the data needs them.
 *
 * A collapse of vertex v into its neighbour w removes v and the cells around the edge vw; the
 * other cells of v's star get w in place of v. The star's union stays the same region (all new
 * cells keep their orientation, which for a vertex that moves within its box face or edge is
 * exactly the condition for the new cells to tile the old star), so the star's voxels are only
 * redistributed among the new cells (each to the cell that contains it). The cost of a collapse
 * is the increase of the star's SSE with the vertex values fixed, per removed cell, summed over
 * about SamplesPerCell voxels of each cell (the voxels are then redistributed exactly); a
 * collapse is allowed only when every new cell keeps, in world space, the quality floors of the
 * cell it comes from (QualityFraction times its mean ratio and smallest dihedral sine at the
 * start), as the edge flips and the relocation keep them.
 *
 * Rounds: every vertex that may move (not a box corner; a vertex on a box face or edge only
 * within it) evaluates its EdgesPerVertex shortest edges, in parallel; then, in order of
 * increasing cost (ties by vertex id), every collapse whose star no earlier collapse of the
 * round touched is made, up to half of the cells still to remove; the mesh is compacted and the
 * caller refits the values (Refit). From round MaxRounds on (or once every candidate of a round
 * was over its bound) a round takes all the cells still to remove, and such rounds repeat, at
 * most 2 MaxRounds more, while they still remove cells (the disjoint stars of one round cover
 * about a fifth of the cells). The result does not depend on the thread count.
 */
#ifndef tetracast_EdgeCollapse_h
#define tetracast_EdgeCollapse_h

#include "ReductionInternal.h"

#include <cstdint>
#include <functional>
#include <vector>

namespace tetracast
{
namespace detail
{

struct CollapseControl
{
  std::int64_t TargetCells = 0; ///< collapse until the mesh has at most this many cells
  /// Count only the cells that the output keeps (not DroppedCell: voxels or vertex values in
  /// the keep range) towards TargetCells (OmitEmptyCells), in the rounds' budgets too.
  /// Collapses that remove only dropped cells stay allowed (they are cheap and rank first) but
  /// do not use up a budget. Measured against budgets counting every removed cell (CT head
  /// above 20 % of its range to 200k kept cells): 7 rounds instead of 10, the collapses 1.6 s
  /// instead of 2.7 s; in-range RMS error of the CT head at 25k / 100k / 200k 0.02819 / 0.01083
  /// / 0.00509 against 0.02779 / 0.01067 / 0.00505, MRI 25k / 100k 0.04523 / 0.02682 against
  /// 0.04497 / 0.02671.
  bool OmitEmpty = false;
  float KeepLo = 0.f, KeepHi = 0.f;
  /// Rounds of evaluate-select-apply-refit; the last takes all the cells still to remove.
  /// Measured (ratio of the RMS error to uniform downsampling at equal count, refining to 1.5x
  /// the target): CT head 25k 8 / 4 / 3 / 2 rounds 0.450 / 0.451 / 0.454 / 0.477, MRI 25k
  /// 0.514 / 0.513 / 0.516 / 0.528.
  int MaxRounds = 4;
  /// Shortest allowed edges of a vertex that are evaluated. 1 / 2 / 3 / 6: CT head 25k 0.468 /
  /// 0.455 / 0.451 / 0.451, MRI 25k 0.520 / 0.514 / 0.513 / 0.511.
  int EdgesPerVertex = 3;
  /// The costs are estimated from about this many voxels of every cell (every k-th voxel of
  /// larger cells, weighted by k); the voxels are then redistributed exactly. The evaluation's
  /// time is mostly geometry: 4 / 8 / 16 samples take 0.82 / 0.84 / 0.96 s of evaluation for
  /// Colin27 at 256^3 to 200k (relative RMS 0.02157 / 0.02146 / 0.02155).
  int SamplesPerCell = 8;
  /// See the file comment. The reduction passes ReductionOptions::QualityFraction (default
  /// 0.1); this default serves direct callers (the unit tests).
  double QualityFraction = 0.5;
  double Spacing[3] = { 1.0, 1.0, 1.0 }; ///< world units per index unit
  /// Refits the vertex values of the compacted mesh after each round (the element systems are
  /// those of the new cells); returns false to abort. Required.
  std::function<bool(LeafMesh& mesh, std::vector<double>& u)> Refit;
  Monitor* Mon = nullptr;
  double Progress0 = 0.0, Progress1 = 1.0;
};

struct CollapseStats
{
  std::int64_t Collapses = 0;
  std::int64_t Evaluations = 0;
  std::int64_t RemovedCells = 0;
  int Rounds = 0;
  double SSEIncrease = 0.0; ///< sum of the made collapses' exact costs (values fixed)
  bool Aborted = false;
  /// Per output cell: its quality floors (mean ratio, smallest dihedral sine, world space), for
  /// FlipControl and RelocationControl.
  std::vector<double> MeanRatioFloor, SineFloor;
};

/**
 * Collapses edges of @a mesh (X, Tets, Begin/End into @a vox, Level, FLo/FHi) with vertex
 * values @a u and the element systems @a em, @a eb, @a ec of its cells (Mom empty, as the fit
 * leaves them) until it has at most CollapseControl::TargetCells cells (or no collapse is
 * allowed, or 3 MaxRounds rounds ran). On return X, Tets, Level, FLo/FHi and @a u are compacted (removed vertices and cells
 * dropped, the others in their order), @a vox is re-partitioned by the new cells, the systems are
 * those of the new cells (unchanged cells keep theirs), and the values those of the last Refit.
 * Without matching systems nothing is done (Rounds 0).
 */
CollapseStats CollapseEdges(LeafMesh& mesh,
  VoxelSet& vox,
  std::vector<double>& u,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec,
  const CollapseControl& ctl,
  const ParallelFor& pf);

} // namespace detail
} // namespace tetracast

#endif
