// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file L2Fit.h
 * @brief Discrete L2 fit of a piecewise-linear function on a tetrahedral mesh to voxel data.
 *
 * Minimises sum over finite voxels (f_h(x_v) - f_v)^2 over the vertex values (the paper's
 * "best approximation ... in the sense of the least squares approximation with the L2 norm",
 * section 1, after [GLE96]). The normal equations A u = b have A = sum_T M_T with the element
 * matrices M_T = sum_v lambda(x_v) lambda(x_v)^T, which follow exactly from the voxel moments of
 * each cell (ElementSystem), so assembling never touches the voxels again.
 *
 * A vertex whose cells hold no voxel would make A singular; a tiny multiple of the graph
 * Laplacian of the mesh edges (plus a tinier multiple of the identity) makes A SPD and gives such
 * vertices the harmonic average of their neighbours, with a bias far below the data's precision
 * elsewhere. The system is solved by Jacobi-preconditioned CG from a warm start.
 */
#ifndef tetracast_L2Fit_h
#define tetracast_L2Fit_h

#include "ReductionInternal.h"

#include <cstdint>
#include <functional>
#include <vector>

namespace tetracast
{
namespace detail
{

/// Element systems of all cells (10 + 4 + 1 doubles per cell). Degenerate cells get zeros.
void ComputeElementSystems(const LeafMesh& mesh,
  const ParallelFor& pf,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec);
/// Same for @a nt cells given by their vertex ids and moments (no LeafMesh::Mom copy needed).
void ComputeElementSystems(std::int64_t nt,
  const std::vector<double>& X,
  const std::function<const std::int32_t*(std::int64_t)>& cellVertices,
  const std::function<const Moments&(std::int64_t)>& cellMoments,
  const ParallelFor& pf,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec);

struct FitStats
{
  int Iterations = 0;
  double RelativeResidual = 0.0;
  bool Aborted = false;
};

/**
 * Solves for the vertex values @a u (in: warm start, out: fit). Returns the statistics.
 *
 * With @a prior (one value per vertex, NaN for none), minimises instead
 * sum_v (f_h(x_v) - f_v)^2 + mu sum_i (u_i - prior_i)^2, mu = priorWeight * mean data diagonal.
 * Rays sample the field everywhere, not only at voxel centres: a vertex of cells smaller than
 * a voxel is barely constrained by the voxels, and the pure discrete fit lets it swing far
 * outside the data range (measured on the CT head at 200k cells: -12,796..16,288 for data
 * 0..3,926). The pull towards the sampled value holds such vertices, and biases well
 * determined ones by about priorWeight relative.
 */
FitStats SolveL2(const LeafMesh& mesh,
  const SystemArray& em,
  const SystemArray& eb,
  const ParallelFor& pf,
  Monitor* mon,
  std::vector<double>& u,
  double tol = 1e-7,
  int maxIterations = 2000,
  const std::vector<double>* prior = nullptr,
  double priorWeight = 0.0);

/// Sum of squared errors of the vertex values u on cell t, from its element system.
double CellSSE(const double* M, const double* B, double C, const double u[4]);

/// CellSSE() of every cell of @a mesh for vertex values @a u (element systems em, eb, ec as
/// ComputeElementSystems() gives them), in parallel; @a out is resized to the cell count.
void CellErrors(const LeafMesh& mesh,
  const SystemArray& em,
  const SystemArray& eb,
  const SystemArray& ec,
  const std::vector<double>& u,
  const ParallelFor& pf,
  std::vector<double>& out);

} // namespace detail
} // namespace tetracast

#endif
