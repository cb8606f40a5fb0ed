// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file TetGenMesher.h
 * @brief MeshStrategy::TetGenDelaunay: a TetGen Delaunay tetrahedralization of an error-driven
 * vertex set, and the voxel ownership of the resulting cells.
 *
 * The vertex set comes from the greedy bisection refinement (its vertices in creation order, so
 * every prefix is itself an error-driven selection that contains the box corners). TetGen
 * (Si 2015, "TetGen, a Delaunay-based quality tetrahedral mesh generator") builds the Delaunay
 * tetrahedralization of those points in world metric; the result is conforming and convex by
 * construction, and is fitted by the same L2 solver as the bisection mesh.
 */
#ifndef tetracast_TetGenMesher_h
#define tetracast_TetGenMesher_h

#include "ReductionInternal.h"

#include <string>
#include <vector>

namespace tetracast
{
namespace detail
{

/// Delaunay tetrahedralization of the first @a count points of @a X (index space; @a spacing
/// maps them to world metric). Fills mesh.X/Tets (positive orientation) and @a neighbors (4 per
/// cell, neighbour i opposite vertex i, -1 on the boundary). Returns false with @a error when
/// TetGen fails.
bool TetGenDelaunay(const std::vector<double>& X,
  std::size_t count,
  const double spacing[3],
  LeafMesh& mesh,
  std::vector<std::int32_t>& neighbors,
  std::string& error);

/// Assigns every voxel to the cell containing it (visibility walk through @a neighbors from a
/// fixed start per block of voxels, so the result does not depend on the thread split), reorders
/// @a vox by cell in place and fills mesh.Begin/End/Mom/Level.
bool AssignVoxels(LeafMesh& mesh,
  const std::vector<std::int32_t>& neighbors,
  VoxelSet& vox,
  const ParallelFor& pf,
  Monitor* mon);

} // namespace detail
} // namespace tetracast

#endif
