// SPDX-License-Identifier: BSD-3-Clause
/**
 * Passes of ReduceVolume():
 *  1. validate, find the finite range, normalise to [0,1] while building the VoxelSet (8 bytes
 *     per finite voxel) ordered by the cells of the coarse Kuhn mesh;
 *  2. greedy conforming bisection (TetraBisection) driven by the local best-fit error, up to
 *     half the target count (or the error target, for the local estimate);
 *  2b. fit-driven rounds (FitDrivenRefinement; always the L2 fit, also when sampled values are
 *     requested, so both give the same mesh): fit the current mesh, take every
 *     cell's error under the continuous fit, refine greedily by that error (children inherit the
 *     parent's linear function, i.e. new midpoints get the average of their edge) by at most
 *     1.5x the cell count, and repeat, warm-starting each fit from the previous one, until the
 *     count or the fitted error (not just an estimate) meets its target. The local best-fit error
 *     is a lower bound that ignores continuity: it is 0 for cells with 4 voxels or fewer and
 *     cannot see where the conforming fit is poor, so refining by the fitted error places
 *     cells better and lets refinement go below one voxel per cell where the data is sharp.
 *     Without it (or with sampling), error targets alternate local refinement and fit checks;
 *  2c. with a count target and CoarseningFraction (bisection strategy), 2/2b refine to
 *     (1 + CoarseningFraction) times the target and edge collapses (EdgeCollapse) bring the
 *     mesh back to it, the cheapest first, refitting after each round;
 *  3. optionally replace the mesh by TetGen's Delaunay tetrahedralization of the refinement's
 *     vertices (an error-driven selection);
 *  3b. optionally (FlipRounds) flip the cells of the final mesh (2-3, 3-2 and 4-4 flips,
 *     EdgeFlips) where another triangulation of the same vertices fits the data better, with
 *     the vertex values of the current fit fixed and without growing past the count target;
 *  3c. optionally (OptimizationSweeps) relocate the vertices so that faces follow the data's
 *     edges (VertexRelocation); without flips refitting first and after each sweep, with flips
 *     3b and one sweep alternate (flips, sweep, flips, sweep, ... for OptimizationSweeps
 *     sweeps) without global fits in between: a sweep starts from the values its flips were
 *     judged with (the flips keep them and update the element systems), the flips after the
 *     first pass from the values the relocation left (it updates the systems it changes);
 *  4. L2 fit (or sampling) of the vertex values, then one exact pass over all voxels for the
 *     reported errors (L2 and sampled), per-cell errors, omission of empty cells, output.
 * An error target without a count target (SearchErrorTarget, ReduceToError) runs the pipeline
 * first as a pilot without 2c, 3b and 3c, then whole with count targets until a count that meets
 * the error is found (at most 6 times; then once without a count target if none did).
 */
#include "AdaptiveReduction.h"

#include "EdgeCollapse.h"
#include "EdgeFlips.h"
#include "L2Fit.h"
#include "ReductionInternal.h"
#include "TetGenMesher.h"
#include "TetraBisection.h"
#include "VertexRelocation.h"
#include "VoxelSubsample.h"

#include <algorithm>
#include <cmath>
#include <exception>
#include <limits>
#include <new>
#include <sstream>
#include <type_traits>

namespace tetracast
{
namespace
{
using namespace detail;

int BitsFor(int n)
{
  int b = 0;
  while (b < 31 && (1u << b) < static_cast<unsigned>(n))
  {
    ++b;
  }
  return b;
}

/// The automatic OptimizationVoxelStride: a sublattice only where it tells the passes what all
/// voxels would, on a volume smooth at the voxel scale (VoxelScaleRoughness at most
/// AutoStrideRoughness; measured: resampled CT head / MRI / Colin27 0.0019 / 0.0040 / 0.0056,
/// the same data at native resolution 0.023 / 0.019 / 0.012) whose cells will hold many voxels
/// (on average at least AutoStride2Voxels for one in 2, AutoStride4Voxels for one in 4: with
/// fewer the passes' time does not depend much on the voxels and their choices get noisy).
/// @a roughness is only evaluated when the count allows a sublattice.
constexpr double AutoStrideRoughness = 0.008;
constexpr double AutoStride2Voxels = 40.0;
constexpr double AutoStride4Voxels = 80.0;
template <typename Roughness>
int AutoVoxelStride(double voxelsPerCell, Roughness&& roughness)
{
  if (!(voxelsPerCell >= AutoStride2Voxels) || !(roughness() <= AutoStrideRoughness))
  {
    return 1;
  }
  return voxelsPerCell >= AutoStride4Voxels ? 4 : 2;
}

/// Trilinear sample of the normalised data at index-space point x, ignoring non-finite corners
/// (weights renormalised). Returns NaN if no corner with non-zero weight is finite.
double SampleTrilinear(const VolumeGrid& g, const double* x, double fmin, double invRange)
{
  int i0[3];
  double t[3];
  for (int a = 0; a < 3; ++a)
  {
    const double c = std::min(std::max(x[a], 0.0), static_cast<double>(g.Dims[a] - 1));
    i0[a] = std::min(static_cast<int>(c), g.Dims[a] - 2);
    t[a] = c - i0[a];
  }
  double s = 0.0;
  double w = 0.0;
  for (int c = 0; c < 8; ++c)
  {
    const int di = c & 1, dj = (c >> 1) & 1, dk = (c >> 2) & 1;
    const double wc =
      (di ? t[0] : 1.0 - t[0]) * (dj ? t[1] : 1.0 - t[1]) * (dk ? t[2] : 1.0 - t[2]);
    const std::size_t id = static_cast<std::size_t>(i0[0] + di) +
      static_cast<std::size_t>(g.Dims[0]) *
        (static_cast<std::size_t>(i0[1] + dj) + static_cast<std::size_t>(g.Dims[1]) * (i0[2] + dk));
    const float v = g.Values[id];
    if (wc > 0.0 && std::isfinite(v))
    {
      s += wc * (static_cast<double>(v) - fmin) * invRange;
      w += wc;
    }
  }
  return w > 0.0 ? s / w : std::numeric_limits<double>::quiet_NaN();
}

/// Sampled vertex values; vertices whose corners are all non-finite take @a fallback (the L2
/// value, or 0 = the data minimum when there is none).
void SampleVertices(const VolumeGrid& g,
  const LeafMesh& mesh,
  double fmin,
  double invRange,
  const std::vector<double>* fallback,
  const ParallelFor& pf,
  std::vector<double>& s)
{
  const std::int64_t nv = static_cast<std::int64_t>(mesh.X.size() / 3);
  s.resize(nv);
  RunFor(pf,
    nv,
    1024,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t v = b; v < e; ++v)
      {
        double val = SampleTrilinear(g, &mesh.X[3 * v], fmin, invRange);
        if (!std::isfinite(val))
        {
          val = fallback && v < static_cast<std::int64_t>(fallback->size()) ? (*fallback)[v] : 0.0;
        }
        s[v] = val;
      }
    });
}

struct FitOutcome
{
  std::vector<double> U;       ///< L2 values (empty if not computed)
  std::vector<double> Sampled; ///< sampled values
  int Iterations = 0;
  bool Aborted = false;
};

/// Old indices of the cells and vertices of a mesh that SpatialOrder() renumbered, in their new
/// order.
struct Renumbering
{
  std::vector<std::int32_t> OldCell, OldVertex;

  /// @a values, one per old vertex, in the new order (unchanged if not one per vertex).
  void VerticesToNew(std::vector<double>& values) const
  {
    if (values.size() == this->OldVertex.size())
    {
      std::vector<double> y(values.size());
      for (std::size_t v = 0; v < y.size(); ++v)
      {
        y[v] = values[this->OldVertex[v]];
      }
      values.swap(y);
    }
  }
};

/// Renumbers the cells of @a m in the order of their voxel ranges (the bisection tree's order,
/// in which the cells around a vertex mostly lie close together) and the vertices in the order
/// those cells first use them (unused vertices last, in their order).
Renumbering SpatialOrder(LeafMesh& m)
{
  Renumbering rn;
  const std::size_t nt = static_cast<std::size_t>(m.NumberOfTets());
  const std::size_t nv = m.X.size() / 3;
  std::vector<std::int32_t>& order = rn.OldCell;
  {
    // By range start, then (cells without voxels share one) by old index: a stable radix sort
    // of the cell ids by their 32-bit range start, 16 bits at a time.
    order.resize(nt);
    std::vector<std::int32_t> tmp(nt);
    for (std::size_t t = 0; t < nt; ++t)
    {
      tmp[t] = static_cast<std::int32_t>(t);
    }
    std::vector<std::size_t> count(1u << 16);
    for (int shift = 0; shift < 32; shift += 16)
    {
      std::fill(count.begin(), count.end(), 0);
      for (std::size_t t = 0; t < nt; ++t)
      {
        ++count[(m.Begin[t] >> shift) & 0xFFFFu];
      }
      std::size_t sum = 0;
      for (std::size_t& c : count)
      {
        const std::size_t n = c;
        c = sum;
        sum += n;
      }
      for (std::size_t k = 0; k < nt; ++k)
      {
        const std::int32_t t = tmp[k];
        order[count[(m.Begin[t] >> shift) & 0xFFFFu]++] = t;
      }
      tmp.swap(order);
    }
    order.swap(tmp);
  }
  std::vector<std::int32_t> newId(nv, -1);
  std::vector<std::int32_t>& oldOf = rn.OldVertex;
  oldOf.reserve(nv);
  std::vector<std::int32_t> tets(4 * nt);
  for (std::size_t k = 0; k < nt; ++k)
  {
    for (int i = 0; i < 4; ++i)
    {
      const std::int32_t v = m.Tets[4 * static_cast<std::size_t>(order[k]) + i];
      if (newId[v] < 0)
      {
        newId[v] = static_cast<std::int32_t>(oldOf.size());
        oldOf.push_back(v);
      }
      tets[4 * k + i] = newId[v];
    }
  }
  for (std::size_t v = 0; v < nv; ++v)
  {
    if (newId[v] < 0)
    {
      newId[v] = static_cast<std::int32_t>(oldOf.size());
      oldOf.push_back(static_cast<std::int32_t>(v));
    }
  }
  m.Tets.swap(tets);
  std::vector<double> x(3 * nv);
  for (std::size_t v = 0; v < nv; ++v)
  {
    for (int a = 0; a < 3; ++a)
    {
      x[3 * v + a] = m.X[3 * static_cast<std::size_t>(oldOf[v]) + a];
    }
  }
  m.X.swap(x);
  auto permute = [&](auto& arr)
  {
    if (arr.size() == nt)
    {
      std::remove_reference_t<decltype(arr)> y(nt);
      for (std::size_t k = 0; k < nt; ++k)
      {
        y[k] = arr[order[k]];
      }
      arr.swap(y);
    }
  };
  permute(m.Begin);
  permute(m.End);
  permute(m.Mom);
  permute(m.Level);
  permute(m.FLo);
  permute(m.FHi);
  return rn;
}

/// Vertex values for @a mesh by the requested method; @a warm is the start of CG.
void FitMesh(const VolumeGrid& g,
  LeafMesh& mesh,
  FitMethod method,
  double regularization,
  double fmin,
  double invRange,
  const std::vector<double>* warm,
  const ParallelFor& pf,
  Monitor& mon,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec,
  FitOutcome& out)
{
  // A mesh exported from the bisection comes without moments, its element systems already
  // computed by the caller (BisectionMesh::ElementSystems), as do the edge flips and the
  // relocation (they update the systems of the cells they change); TetGen's cells carry moments.
  if (!mesh.Mom.empty() || em.size() != static_cast<std::size_t>(10 * mesh.NumberOfTets()))
  {
    ComputeElementSystems(mesh, pf, em, eb, ec);
    mesh.CompactMoments();
  }
  SampleVertices(g, mesh, fmin, invRange, nullptr, pf, out.Sampled);
  if (method == FitMethod::LeastSquares)
  {
    out.U = (warm && warm->size() == out.Sampled.size()) ? *warm : out.Sampled;
    // The sampled values hold vertices the voxels barely constrain (see SolveL2); vertices no
    // finite voxel reaches in the sampling get no pull (NaN) and take the fit's value.
    std::vector<double> prior(out.Sampled);
    for (std::size_t v = 0; v < prior.size(); ++v)
    {
      if (!std::isfinite(SampleTrilinear(g, &mesh.X[3 * v], fmin, invRange)))
      {
        prior[v] = std::numeric_limits<double>::quiet_NaN();
      }
    }
    const FitStats st = SolveL2(mesh, em, eb, pf, &mon, out.U, 1e-7, 2000,
      regularization > 0.0 ? &prior : nullptr, regularization);
    out.Iterations = st.Iterations;
    out.Aborted = st.Aborted;
    for (std::size_t v = 0; v < out.Sampled.size(); ++v)
    {
      if (std::isnan(prior[v]))
      {
        out.Sampled[v] = out.U[v];
      }
    }
  }
}

/// SSE of the vertex values over the cells that will be kept (with OmitEmptyCells, the cells
/// the output drops, DroppedCell, do not count).
double KeptSSE(const LeafMesh& mesh,
  const SystemArray& em,
  const SystemArray& eb,
  const SystemArray& ec,
  const std::vector<double>& u,
  const BisectionMesh::Control& ctl,
  const ParallelFor& pf)
{
  return DeterministicSum(pf,
    mesh.NumberOfTets(),
    [&](std::int64_t t)
    {
      double ut[4];
      CellValues(mesh, u, t, ut);
      if (ctl.OmitEmpty && DroppedCell(mesh.FLo[t], mesh.FHi[t], ut, ctl.KeepLo, ctl.KeepHi))
      {
        return 0.0;
      }
      return CellSSE(&em[10 * t], &eb[4 * t], ec[t], ut);
    });
}

/// The cells of @a mesh with vertex values @a u that count towards the count target
/// (CountedCells).
std::int64_t KeptCells(const LeafMesh& mesh, const std::vector<double>& u,
  const BisectionMesh::Control& ctl)
{
  return CountedCells(mesh, u, ctl.OmitEmpty, ctl.KeepLo, ctl.KeepHi).Cells;
}

std::string IgnoredRemark(std::int64_t n)
{
  return "Ignored " + std::to_string(n) + " NaN/Inf voxels.";
}

/// The error target when neither target is set, and what is said then.
constexpr double DefaultTargetRelativeError = 0.01;
constexpr const char* DefaultErrorRemark =
  "Neither TargetNumberOfTetrahedra nor TargetRelativeError set: using a target relative RMS "
  "error of 0.01.";

/// Fit-driven refinement: the local estimator brings the mesh to this fraction of the target
/// count, then every round grows the cell count by at most this factor. Measured on the
/// benchmark data (relative RMS at equal count, vs. local estimator only): start 0.5 / growth 1.5
/// gains 2-4% at low counts and, with the finer level limit, 2-3x at high counts on sharp data;
/// 0.25 / 1.25 gains another 0-3% at 1.5-2x the time, so the cheaper setting is used.
constexpr double FitDrivenStart = 0.5;
constexpr double FitDrivenGrowth = 1.5;

void Append(std::string& w, const std::string& s)
{
  if (!w.empty())
  {
    w += " ";
  }
  w += s;
}
} // namespace

namespace
{
/// The input and option checks of ReduceVolume(): false with @a error for input that cannot
/// give a mesh or conflicting options.
bool ValidateInput(const VolumeGrid& grid, const ReductionOptions& options, std::string& error)
{
  const int* d = grid.Dims;
  if (!grid.Values || d[0] <= 0 || d[1] <= 0 || d[2] <= 0)
  {
    error = "the input image is empty (no samples)";
    return false;
  }
  if (d[0] < 2 || d[1] < 2 || d[2] < 2)
  {
    // A tetrahedral mesh needs a box of positive volume; a 1-sample-thick (2-D) image has none.
    std::ostringstream os;
    os << "the image is " << d[0] << " x " << d[1] << " x " << d[2]
       << " samples: the reduction needs at least 2 samples along every axis (a 3-D volume)";
    error = os.str();
    return false;
  }
  for (int a = 0; a < 3; ++a)
  {
    if (!(grid.Spacing[a] > 0.0) || !std::isfinite(grid.Spacing[a]))
    {
      error = "the image spacing must be positive and finite along every axis";
      return false;
    }
    if (!std::isfinite(grid.Origin[a]))
    {
      error = "the image origin must be finite";
      return false;
    }
  }
  if (options.TargetNumberOfTetrahedra < 0)
  {
    error = "TargetNumberOfTetrahedra must not be negative (0 disables it)";
    return false;
  }
  if (!(options.TargetRelativeError >= 0.0) || !std::isfinite(options.TargetRelativeError))
  {
    error = "TargetRelativeError must be a finite non-negative number (0 disables it)";
    return false;
  }
  if (options.MaximumLevel < 0)
  {
    error = "MaximumLevel must not be negative";
    return false;
  }
  if (options.FlipRounds < 0)
  {
    error = "FlipRounds must not be negative (0 disables the edge flips)";
    return false;
  }
  if (!(options.OptimizationTolerance >= 0.0 && options.OptimizationTolerance <= 1.0))
  {
    error = "OptimizationTolerance must be in [0, 1] (0: always all OptimizationSweeps)";
    return false;
  }
  if (options.OptimizationSweeps < 0)
  {
    error = "OptimizationSweeps must not be negative (0 disables the vertex relocation)";
    return false;
  }
  if (!(options.FitRegularization >= 0.0) || !std::isfinite(options.FitRegularization))
  {
    error = "FitRegularization must be a finite non-negative number (0: pure L2 fit)";
    return false;
  }
  if (!(options.CoarseningFraction >= 0.0 && options.CoarseningFraction <= 1.0))
  {
    error = "CoarseningFraction must be in [0, 1] (0 disables the edge collapses)";
    return false;
  }
  if (options.OptimizationVoxelStride != 0 && options.OptimizationVoxelStride != 1 &&
    options.OptimizationVoxelStride != 2 && options.OptimizationVoxelStride != 4)
  {
    error = "OptimizationVoxelStride must be 0 (automatic), 1, 2 or 4 (every voxel, one in 2, "
            "one in 4)";
    return false;
  }
  if (!(options.QualityFraction > 0.0 && options.QualityFraction <= 1.0))
  {
    error = "QualityFraction must be in (0, 1] (the fraction of the bisection cells' quality "
            "that the collapses, flips and relocation keep)";
    return false;
  }
  if (options.OmitEmptyCells &&
    (!(options.KeepRange[0] <= options.KeepRange[1]) || std::isnan(options.KeepRange[0]) ||
      std::isnan(options.KeepRange[1])))
  {
    error = "OmitEmptyCells needs KeepRange[0] <= KeepRange[1]";
    return false;
  }
  const int bx = BitsFor(d[0]), by = BitsFor(d[1]), bz = BitsFor(d[2]);
  if (bx + by + bz > 32)
  {
    error = "the image is too large for the reduction core (more than 2^32 voxel positions)";
    return false;
  }

  return true;
}

bool ReduceVolumeUnguarded(const VolumeGrid& grid,
  const ReductionOptions& options,
  ReductionResult& result,
  std::string& error)
{
  result = ReductionResult();
  error.clear();
  Monitor mon(options);
  // An aborted reduction: no mesh, Aborted set, no error.
  auto aborted = [&result]()
  {
    result = ReductionResult();
    result.Aborted = true;
    return true;
  };

  if (!ValidateInput(grid, options, error))
  {
    return false;
  }
  const int* d = grid.Dims;

  // --- Range of the finite data -----------------------------------------------------------------
  const std::size_t nvox = static_cast<std::size_t>(d[0]) * d[1] * d[2];
  // Min, max and count are exact in any order: fixed blocks in parallel, combined serially.
  double fmin = std::numeric_limits<double>::max();
  double fmax = -std::numeric_limits<double>::max();
  std::size_t nfinite = 0;
  {
    constexpr std::size_t rangeBlock = std::size_t(1) << 18;
    const std::int64_t nblk = static_cast<std::int64_t>((nvox + rangeBlock - 1) / rangeBlock);
    std::vector<float> bmin(nblk), bmax(nblk);
    std::vector<std::size_t> bcount(nblk);
    RunFor(options.For,
      nblk,
      1,
      [&](std::int64_t b0, std::int64_t b1)
      {
        for (std::int64_t blk = b0; blk < b1; ++blk)
        {
          const std::size_t i1 = std::min(nvox, (blk + 1) * rangeBlock);
          float lo = std::numeric_limits<float>::infinity();
          float hi = -std::numeric_limits<float>::infinity();
          std::size_t n = 0;
          for (std::size_t i = blk * rangeBlock; i < i1; ++i)
          {
            const float v = grid.Values[i];
            if (std::isfinite(v))
            {
              lo = std::min(lo, v);
              hi = std::max(hi, v);
              ++n;
            }
          }
          bmin[blk] = lo;
          bmax[blk] = hi;
          bcount[blk] = n;
        }
      });
    for (std::int64_t blk = 0; blk < nblk; ++blk)
    {
      if (bcount[blk] > 0)
      {
        fmin = std::min(fmin, static_cast<double>(bmin[blk]));
        fmax = std::max(fmax, static_cast<double>(bmax[blk]));
        nfinite += bcount[blk];
      }
    }
  }
  if (nfinite == 0)
  {
    error = "the image has no finite values (all NaN/Inf)";
    return false;
  }
  result.DataRange[0] = fmin;
  result.DataRange[1] = fmax;
  result.NumberOfFiniteVoxels = static_cast<std::int64_t>(nfinite);
  // Work in [0,1]: no overflow for huge ranges, and relative errors are plain RMS values. A
  // constant image keeps range 0 (everything is exactly 0, no division by zero anywhere).
  const double range = fmax - fmin;
  const double invRange = range > 0.0 ? 1.0 / range : 0.0;
  if (nfinite < nvox)
  {
    result.IgnoredVoxels = static_cast<std::int64_t>(nvox - nfinite);
    Append(result.Warning, IgnoredRemark(result.IgnoredVoxels));
  }

  std::int64_t targetN = options.TargetNumberOfTetrahedra;
  double targetE = options.TargetRelativeError;
  if (targetN == 0 && targetE == 0.0)
  {
    targetE = DefaultTargetRelativeError;
    Append(result.Warning, DefaultErrorRemark);
  }
  result.EffectiveTargetRelativeError = targetE;
  mon.Progress(0.0);

  // --- Coarse mesh: blocks about cubic in world space, 2 along the longest axis ---------------
  int nb[3];
  {
    double ext[3];
    for (int a = 0; a < 3; ++a)
    {
      ext[a] = (d[a] - 1) * grid.Spacing[a];
    }
    const double emax = std::max(ext[0], std::max(ext[1], ext[2]));
    for (int a = 0; a < 3; ++a)
    {
      const long n = std::lround(2.0 * ext[a] / emax);
      nb[a] = static_cast<int>(std::max(1L, std::min<long>(n, d[a] - 1)));
    }
  }
  const int bx = BitsFor(d[0]), by = BitsFor(d[1]);
  VoxelSet vox;
  vox.Dims[0] = d[0];
  vox.Dims[1] = d[1];
  vox.Dims[2] = d[2];
  vox.ShiftY = bx;
  vox.ShiftZ = bx + by;
  vox.MaskX = bx > 0 ? (1u << bx) - 1u : 0u;
  vox.MaskY = by > 0 ? (1u << by) - 1u : 0u;
  BisectionMesh mesh;
  // Only the omission of empty cells looks at the cells' value ranges.
  if (!mesh.Build(grid, nb, fmin, invRange, vox, options.For, options.OmitEmptyCells))
  {
    error = "the image has no finite values";
    return false;
  }
  result.CoarseNumberOfTetrahedra = mesh.NumberOfCells();
  // The coarse mesh's vertices come first in creation order and span the box (its corners
  // included): any vertex prefix handed to TetGen must contain them, or the Delaunay mesh of a
  // planar prefix aborts inside TetGen and a partial prefix leaves the box uncovered.
  const std::size_t coarseVertices = mesh.Value.size();
  mon.Progress(0.1);
  if (mon.Aborted())
  {
    return aborted();
  }

  // Finest useful level: a level-L cell has 1/2^L of the coarse cell's volume; below one voxel
  // per cell the voxels no longer determine the linear function.
  int maxLevel = options.MaximumLevel;
  {
    const double v0 =
      static_cast<double>(d[0] - 1) / nb[0] * (d[1] - 1) / nb[1] * (d[2] - 1) / nb[2] / 6.0;
    // Down to cells of 1/6 voxel, the size of the Kuhn tetrahedra of the voxel lattice itself:
    // the continuous fit still improves there (fit-driven refinement), which matters on sharp
    // data (ironProt: 0.027 -> 0.008 relative RMS at 164k tetrahedra). The local best fit never
    // refines cells with fewer than 4 voxels, so the bisection-only path is unaffected.
    const double vFine = 6.0 * v0;
    const int voxLevel = vFine >= 1.0 ? static_cast<int>(std::floor(std::log2(vFine))) : 0;
    maxLevel = std::min(std::min(maxLevel, voxLevel), 36);
  }
  result.MaximumUsefulLevel = maxLevel;
  // No mesh can have more cells than the coarse mesh refined uniformly down to maxLevel. A
  // larger count target (e.g. 1e12) would otherwise size the cell reservation (bad_alloc) and
  // the TetGen re-targeting arithmetic; clamp it here, once, with a warning.
  const double reachable =
    static_cast<double>(mesh.NumberOfCells()) * std::ldexp(1.0, std::max(0, maxLevel));
  {
    if (targetN > 0 && static_cast<double>(targetN) > reachable)
    {
      Append(result.Warning,
        "TargetNumberOfTetrahedra " + std::to_string(targetN) + " exceeds the " +
          std::to_string(static_cast<std::int64_t>(reachable)) +
          " cells of a uniform refinement to the finest useful level: clamped.");
      targetN = static_cast<std::int64_t>(reachable);
      result.CountTargetUnreachable = true;
    }
  }
  // Refinement past the target, then edge collapses back to it (bisection strategy only: TetGen
  // takes the bisection's vertices in creation order).
  const bool coarsen = options.CoarseningFraction > 0.0 && targetN > mesh.NumberOfCells() &&
    options.Strategy == MeshStrategy::Bisection;
  std::int64_t refineN = targetN;
  if (coarsen)
  {
    refineN = static_cast<std::int64_t>(std::min(reachable,
      std::round(static_cast<double>(targetN) * (1.0 + options.CoarseningFraction))));
  }

  // --- Refinement ---------------------------------------------------------------------------
  BisectionMesh::Control ctl;
  ctl.MaxLevel = maxLevel;
  ctl.OmitEmpty = options.OmitEmptyCells;
  if (options.OmitEmptyCells)
  {
    // Normalised keep range (widened by a float ulp so that boundary values stay kept).
    const double lo = range > 0.0 ? (options.KeepRange[0] - fmin) * invRange
                                  : (options.KeepRange[0] <= fmin ? -1.0 : 2.0);
    const double hi = range > 0.0 ? (options.KeepRange[1] - fmin) * invRange
                                  : (options.KeepRange[1] >= fmin ? 2.0 : -1.0);
    ctl.KeepLo = static_cast<float>(std::max(-2.0, std::min(3.0, lo))) - 1e-6f;
    ctl.KeepHi = static_cast<float>(std::max(-2.0, std::min(3.0, hi))) + 1e-6f;
  }
  ctl.Mon = &mon;
  // Progress: the optimization passes take most of the time when they run (256^3 wavelet to
  // 200k: 1.3 s of refinement against 8 s of two passes; the report's smooth volume, one pass:
  // about half), so the bar moves with the time spent.
  const bool optimize = options.FlipRounds > 0 || options.OptimizationSweeps > 0;
  const double refineEnd = optimize ? 0.3 : 0.8;
  const double passStart =
    options.Strategy == MeshStrategy::TetGenDelaunay || coarsen ? refineEnd + 0.1 : refineEnd;
  ctl.Progress0 = 0.1;
  ctl.Progress1 = refineEnd;
  // With OmitEmptyCells the count target is the number of kept cells (BisectionMesh::
  // CountedCells): the dropped ones neither count nor take the target's cells. Before the first
  // fit every cell counts, the coarse mesh's too.
  const std::int64_t coarseCounted = mesh.CountedCells(ctl);
  if (targetN > 0 && targetN <= coarseCounted)
  {
    if (targetN < coarseCounted)
    {
      Append(result.Warning,
        "TargetNumberOfTetrahedra " + std::to_string(targetN) + " is below the " +
          std::to_string(coarseCounted) +
          " cells of the coarse mesh: returning the coarse mesh.");
    }
    ctl.MaxTets = coarseCounted;
  }
  else
  {
    ctl.MaxTets = refineN;
  }
  // The error target's SSE over the voxels the error is reported over: all finite ones, or with
  // OmitEmptyCells those of the kept cells (updated at every check, see keptTheta).
  double thetaSSE = targetE * targetE * static_cast<double>(nfinite);
  auto keptTheta = [&](const LeafMesh& m, const std::vector<double>& u)
  {
    return options.OmitEmptyCells
      ? targetE * targetE * CountedCells(m, u, true, ctl.KeepLo, ctl.KeepHi).Voxels
      : thetaSSE;
  };
  // Fit-driven refinement (see the pass list at the top) is driven by the L2 fit whatever
  // options.Fit says, so both fit methods give the same mesh for a count target.
  const bool fitDriven = options.FitDrivenRefinement;
  const std::int64_t finalMaxTets = ctl.MaxTets;
  if (finalMaxTets > 0)
  {
    // Exact capacity instead of vector doubling (which transiently holds 3x the cells). The
    // closure of the last bisection may overshoot by a few cells; reserve a small margin.
    mesh.Reserve(finalMaxTets + 1024);
  }
  if (fitDriven && finalMaxTets > coarseCounted)
  {
    ctl.MaxTets = std::max(coarseCounted + 1,
      static_cast<std::int64_t>(FitDrivenStart * static_cast<double>(finalMaxTets)));
  }

  SystemArray em, eb, ec;
  FitOutcome fit;
  LeafMesh leaves;
  bool fitCurrent = false; // fit matches the current mesh
  BisectionMesh::Stop stop = BisectionMesh::Stop::Exhausted;
  // The local estimate is a lower bound of the fitted error; start by aiming at half the target
  // and tighten by the observed ratio.
  double factor = fitDriven ? 1.0 : 0.5;
  for (int pass = 0; pass < (fitDriven ? 1 : 12); ++pass)
  {
    ctl.StopSSE = targetE > 0.0 ? factor * thetaSSE : -1.0;
    stop = mesh.Refine(ctl);
    if (stop == BisectionMesh::Stop::Aborted)
    {
      break;
    }
    if (stop == BisectionMesh::Stop::Failed || !mesh.Consistent())
    {
      error = "internal error: the bisection lost conformity";
      return false;
    }
    fitCurrent = false;
    // With OmitEmptyCells a count stop before any fit counted every cell (CountedCells): fit,
    // then go on refining with the kept cells counted.
    const bool recount = options.OmitEmptyCells && stop == BisectionMesh::Stop::Count &&
      !mesh.ValuesFitted && !fitDriven;
    if (!recount && (fitDriven || targetE <= 0.0 || stop != BisectionMesh::Stop::Error))
    {
      break;
    }
    // Check the target with the actual fitted function (from the element systems: no voxel
    // pass needed).
    mesh.Export(leaves);
    mesh.ElementSystems(options.For, em, eb, ec);
    const std::vector<double>* warm = pass > 0 ? &mesh.Value : nullptr;
    FitMesh(grid, leaves, options.Fit, options.FitRegularization, fmin, invRange, warm,
      options.For, mon, em, eb, ec, fit);
    if (fit.Aborted)
    {
      stop = BisectionMesh::Stop::Aborted;
      break;
    }
    const std::vector<double>& uu = options.Fit == FitMethod::LeastSquares ? fit.U : fit.Sampled;
    fitCurrent = true;
    mesh.Value = uu;
    mesh.ValuesFitted = true;
    if (recount)
    {
      continue;
    }
    const double sse = KeptSSE(leaves, em, eb, ec, uu, ctl, options.For);
    thetaSSE = keptTheta(leaves, uu);
    if (sse <= thetaSSE)
    {
      break;
    }
    factor *= std::max(0.05, 0.9 * thetaSSE / sse);
  }
  if (fitDriven && stop != BisectionMesh::Stop::Aborted)
  {
    // Rounds of fit -> per-cell error of the continuous fit -> greedy refinement by that error
    // (children inherit the parent's linear function until the next fit), warm-started.
    std::vector<double> cellErr;
    for (int round = 0; round < 200; ++round)
    {
      mesh.Export(leaves);
      mesh.ElementSystems(options.For, em, eb, ec);
      FitMesh(grid,
        leaves,
        FitMethod::LeastSquares,
        options.FitRegularization,
        fmin,
        invRange,
        round > 0 ? &mesh.Value : nullptr,
        options.For,
        mon,
        em,
        eb,
        ec,
        fit);
      if (fit.Aborted)
      {
        stop = BisectionMesh::Stop::Aborted;
        break;
      }
      fitCurrent = true;
      // Counted with the L2 values, as the bisection counts (SetFit below) and the collapses
      // do: the L2 fit drives the refinement whatever options.Fit says. With FitMethod::Sampling
      // the output's values differ (no overshoot at sharp edges), so is its kept count.
      const std::int64_t nt = KeptCells(leaves, fit.U, ctl);
      if (options.OmitEmptyCells && nt > 0 && finalMaxTets > 0)
      {
        // The mesh holds more cells than it counts: reserve for the target at the current
        // ratio, so that the cells and the neighbour table do not grow by doubling.
        mesh.Reserve(static_cast<std::int64_t>(1.05 * static_cast<double>(finalMaxTets) *
                       static_cast<double>(leaves.NumberOfTets()) / static_cast<double>(nt)) +
          1024);
      }
      CellErrors(leaves, em, eb, ec, fit.U, options.For, cellErr);
      mesh.SetFit(cellErr, fit.U);
      BisectionMesh::Control fc = ctl;
      fc.FitDriven = true;
      fc.StopSSE = -1.0;
      std::int64_t next = static_cast<std::int64_t>(FitDrivenGrowth * static_cast<double>(nt));
      if (targetE > 0.0)
      {
        const std::vector<double>& uu =
          options.Fit == FitMethod::LeastSquares ? fit.U : fit.Sampled;
        const double sse = KeptSSE(leaves, em, eb, ec, uu, ctl, options.For);
        thetaSSE = keptTheta(leaves, uu);
        if (sse <= thetaSSE)
        {
          stop = BisectionMesh::Stop::Error;
          break;
        }
        // Grow by about the missing factor: SSE falls like N^-1 (noisy data) to N^-4/3 (smooth
        // data), so N^(3/4) of the SSE ratio rarely overshoots.
        const double want =
          std::min(FitDrivenGrowth, std::max(1.02, std::pow(sse / thetaSSE, 0.75)));
        next = static_cast<std::int64_t>(want * static_cast<double>(nt));
      }
      if (finalMaxTets > 0)
      {
        if (nt >= finalMaxTets)
        {
          stop = BisectionMesh::Stop::Count;
          break;
        }
        next = std::min(next, finalMaxTets);
      }
      fc.MaxTets = std::max(nt + 1, next);
      // The exported mesh and its element systems are rebuilt after refining: free them now so
      // that they do not add to the refinement's peak memory.
      LeafMesh().Swap(leaves);
      SystemArray().swap(em);
      SystemArray().swap(eb);
      SystemArray().swap(ec);
      const BisectionMesh::Stop s = mesh.Refine(fc);
      if (s == BisectionMesh::Stop::Failed || !mesh.Consistent())
      {
        error = "internal error: the bisection lost conformity";
        return false;
      }
      if (s == BisectionMesh::Stop::Aborted)
      {
        stop = s;
        break;
      }
      fitCurrent = false; // the exported mesh was freed; the final pass refits (warm)
      stop = s;
      if (s == BisectionMesh::Stop::Exhausted)
      {
        break; // every cell is at the level limit or fits exactly
      }
    }
    if (fitCurrent)
    {
      mesh.Value = fit.U;
    }
  }
  if (stop == BisectionMesh::Stop::Aborted)
  {
    return aborted();
  }
  // Said at the end only if the returned mesh misses the error target too: the flips and the
  // relocation after the refinement often take the error below it.
  std::string exhaustedBeforeError;
  result.RefinementExhausted = stop == BisectionMesh::Stop::Exhausted;
  if (stop == BisectionMesh::Stop::Exhausted)
  {
    const std::int64_t counted = mesh.CountedCells(ctl);
    const bool countMissed = targetN > 0 && counted < targetN;
    const bool errorMissed = targetE > 0.0;
    if (countMissed || errorMissed)
    {
      std::ostringstream os;
      os << "Refinement stopped with " << counted << (options.OmitEmptyCells ? " kept" : "")
         << " cells before reaching the "
         << (countMissed ? "target number of tetrahedra" : "target error")
         << ": every remaining cell is at the finest useful level (" << maxLevel
         << (maxLevel == options.MaximumLevel ? ", MaximumLevel" : ", limited by the voxel size")
         << ") or already fits its voxels exactly.";
      if (countMissed)
      {
        Append(result.Warning, os.str());
        result.CountTargetUnreachable = true;
      }
      else
      {
        exhaustedBeforeError = os.str();
      }
    }
  }
  mon.Progress(refineEnd);

  // --- Final mesh ---------------------------------------------------------------------------
  if (!fitCurrent)
  {
    mesh.Export(leaves);
  }
  if (options.Strategy == MeshStrategy::Bisection)
  {
    // The cells in the order of their voxel ranges (the bisection tree's), the vertices in the
    // order those cells first use them: bisection appends the second child of every split, so
    // the cells around a vertex lay anywhere in the arrays and every pass below that walks
    // stars waited on memory. Measured (synthetic 256^3 to 200k, 4 alternating runs, with the
    // relocation's colouring by star size): edge collapses 2.18 -> 1.76 s, flips, relocation
    // and final fit 1.34 -> 1.15 s, the whole reduction 5.34 -> 4.71 s. (TetGen takes a prefix
    // of the bisection's vertices in their creation order: not renumbered.)
    // The element systems follow in the new order from the bisection's cells (when the fit is
    // current they existed in the old order: recomputed, the same values, rather than permuted
    // through a second copy at the memory peak).
    const Renumbering rn = SpatialOrder(leaves);
    rn.VerticesToNew(mesh.Value);
    if (fitCurrent)
    {
      rn.VerticesToNew(fit.U);
      rn.VerticesToNew(fit.Sampled);
    }
    ComputeElementSystems(leaves.NumberOfTets(),
      leaves.X,
      [&](std::int64_t k) -> const std::int32_t* { return &leaves.Tets[4 * k]; },
      [&](std::int64_t k) -> const Moments& { return mesh.Cells[rn.OldCell[k]].M; },
      options.For,
      em,
      eb,
      ec);
  }
  bool haveWarm = fitCurrent || !fit.U.empty();
  std::vector<double> warmValues = mesh.Value;
  int levels = mesh.DeepestLevel();
  if (options.Strategy == MeshStrategy::TetGenDelaunay)
  {
    // Error-driven vertex set: the bisection's vertices in creation order. Delaunay meshes of
    // these points have a slightly different cell count per vertex than the bisection; adjust the
    // prefix (or refine further) so the count lands near the target.
    const double spacing[3] = { grid.Spacing[0], grid.Spacing[1], grid.Spacing[2] };
    std::size_t count = mesh.Value.size();
    // With OmitEmptyCells the target counts kept cells; the Delaunay mesh's are not known before
    // its voxels are assigned, so its count is scaled by the bisection's kept fraction.
    const double keptFraction = mesh.NumberOfCells() > 0
      ? static_cast<double>(mesh.CountedCells(ctl)) / static_cast<double>(mesh.NumberOfCells())
      : 1.0;
    LeafMesh tg;
    std::vector<std::int32_t> nbrs;
    for (int attempt = 0; attempt < 4; ++attempt)
    {
      if (!TetGenDelaunay(mesh.X, count, spacing, tg, nbrs, error))
      {
        return false;
      }
      const std::int64_t nt = std::max<std::int64_t>(1,
        std::llround(keptFraction * static_cast<double>(tg.NumberOfTets())));
      if (targetN <= 0 || std::llabs(nt - targetN) <= targetN / 50 || mon.Aborted())
      {
        break;
      }
      const double ratio = static_cast<double>(targetN) / static_cast<double>(nt);
      std::size_t want = static_cast<std::size_t>(std::llround(count * ratio));
      if (want > mesh.Value.size())
      {
        // Need more vertices than the bisection made: continue its greedy refinement.
        BisectionMesh::Control more = ctl;
        more.StopSSE = -1.0;
        more.MaxTets = static_cast<std::int64_t>(mesh.CountedCells(ctl) * ratio * 1.02);
        more.Mon = &mon;
        if (mesh.Refine(more) == BisectionMesh::Stop::Aborted)
        {
          break;
        }
        want = std::min(want, mesh.Value.size());
      }
      want = std::max<std::size_t>(want, coarseVertices);
      if (want == count)
      {
        break;
      }
      count = want;
    }
    if (mon.Aborted())
    {
      return aborted();
    }
    if (!AssignVoxels(tg, nbrs, vox, options.For, &mon))
    {
      return aborted();
    }
    warmValues.assign(mesh.Value.begin(), mesh.Value.begin() + std::min(count, mesh.Value.size()));
    warmValues.resize(tg.X.size() / 3, 0.0);
    leaves = std::move(tg);
    fitCurrent = false;
    mon.Progress(passStart);
  }
  // The refinement's topology (cells with moments, neighbour table, queue) is no longer needed:
  // free it before the fit and the output arrays are allocated (about 70 MB at 200k cells).
  const int deepestBisectionLevel = mesh.DeepestLevel();
  mesh.ReleaseTopology();

  // The L2 values of the current topology in fit.U (kept when they are current); false when
  // aborted.
  auto fitL2OfCurrentTopology = [&]()
  {
    if (!fitCurrent || fit.U.size() != leaves.X.size() / 3)
    {
      FitMesh(grid, leaves, FitMethod::LeastSquares, options.FitRegularization, fmin, invRange,
        haveWarm ? &warmValues : nullptr, options.For, mon, em, eb, ec, fit);
      return !fit.Aborted && !mon.Aborted();
    }
    return true;
  };

  // The L2 values of mesh @a m warm-started from @a values (into both @a values and fit.U, the
  // element systems refreshed as needed); false when aborted. The collapses and the relocation
  // call it between their rounds and sweeps.
  auto refitL2 = [&](LeafMesh& m, std::vector<double>& values)
  {
    FitMesh(grid, m, FitMethod::LeastSquares, options.FitRegularization, fmin, invRange,
      &values, options.For, mon, em, eb, ec, fit);
    if (fit.Aborted || mon.Aborted())
    {
      return false;
    }
    values = fit.U;
    return true;
  };

  // The collapses, flips and relocation on a sublattice of the voxels (OptimizationVoxelStride):
  // the element systems and the fit follow from its voxels; all voxels come back after them.
  const bool passesRun = coarsen || options.FlipRounds > 0 || options.OptimizationSweeps > 0;
  int voxelStride = passesRun ? options.OptimizationVoxelStride : 1;
  if (voxelStride == 0)
  {
    const double cells =
      static_cast<double>(targetN > 0 ? targetN : std::max<std::int64_t>(1, leaves.NumberOfTets()));
    voxelStride = AutoVoxelStride(static_cast<double>(nfinite) / cells,
      [&]() { return VoxelScaleRoughness(grid, invRange, options.For); });
  }
  result.OptimizationVoxelStride = voxelStride;
  VoxelSet allVoxels; // the positions' array of all voxels while the passes run
  if (voxelStride > 1)
  {
    SubsampleVoxels(leaves, vox, voxelStride, options.For, allVoxels, em, eb, ec);
    fitCurrent = false;
  }
  // Quality floors of the cells after the collapses or the flips (those of the bisection cells
  // they come from), passed on to later flips and the relocation, so that all together keep the
  // relocation's bound.
  std::vector<double> flipFloorQ, flipFloorS;
  // mesh.Value: the current values of the exported mesh (the last fit's; with
  // FitMethod::Sampling outside fit-driven refinement, its sampling).
  if (coarsen && KeptCells(leaves, mesh.Value, ctl) > targetN)
  {
    if (!fitL2OfCurrentTopology())
    {
      return aborted();
    }
    CollapseControl cc;
    cc.TargetCells = targetN;
    cc.OmitEmpty = ctl.OmitEmpty;
    cc.KeepLo = ctl.KeepLo;
    cc.KeepHi = ctl.KeepHi;
    cc.QualityFraction = options.QualityFraction;
    for (int a = 0; a < 3; ++a)
    {
      cc.Spacing[a] = grid.Spacing[a];
    }
    cc.Mon = &mon;
    cc.Progress0 = refineEnd;
    cc.Progress1 = passStart;
    cc.Refit = refitL2;
    std::vector<double> values = fit.U;
    CollapseStats cs = CollapseEdges(leaves, vox, values, em, eb, ec, cc, options.For);
    if (cs.Aborted || mon.Aborted())
    {
      return aborted();
    }
    result.Collapses = cs.Collapses;
    const std::int64_t kept = KeptCells(leaves, values, ctl);
    if (kept > targetN)
    {
      Append(result.Warning,
        "The edge collapses stopped at " + std::to_string(kept) +
          (options.OmitEmptyCells ? " kept" : "") +
          " cells, above the target: no further collapse was allowed within its rounds.");
    }
    if (cs.Rounds > 0)
    {
      // The count target is what the mesh was brought back to (the refinement past it may have
      // stopped by the error target first).
      stop = BisectionMesh::Stop::Count;
      // The values of the collapsed mesh (fit.Sampled is its sampling, from the last refit);
      // mesh.Value too, which the final step takes when no pass of flips or relocation runs.
      fit.U = values;
      mesh.Value = values;
      warmValues = values;
      haveWarm = true;
      fitCurrent = true;
      flipFloorQ.swap(cs.MeanRatioFloor);
      flipFloorS.swap(cs.SineFloor);
    }
  }


  // With flips, every relocation sweep follows a pass of flips: moved vertices open up new
  // flips, and flipped cells new moves. Measured (ratio of the RMS error to uniform downsampling
  // at equal count, 3 flip rounds): 2 sweeps alternating with flips (flips, sweep, flips,
  // sweep) vs. 2 sweeps after one pass of flips: MRI 46k 0.510 vs 0.527, CT head 46k 0.479 vs
  // 0.498; flips, sweep, flips (no second sweep) 0.529 / 0.504. No global fits within the
  // alternation, only after it: a sweep starts from the values its flips were judged with (the
  // flips keep the vertex values and update the element systems the relocation reads), and
  // later flips from the values the relocation left (fitted locally at the moved vertices; it
  // updates the systems of the cells it changed). With 2 sweeps, without / with the fit between
  // flips and sweep / also with the one between sweep and flips: MRI 46k 0.499 / 0.497 / 0.496,
  // CT head 46k 0.458 / 0.456 / 0.452, Colin27 200k 0.473 / 0.471 / 0.469; for 256^3 to 200k
  // the three fits cost about 1.3% of the reduction each (callgrind).
  // OptimizationTolerance ends the passes once a sweep lowered the error by less than that
  // fraction: measured drops of the first / second sweep (star SSE drops against the mesh's SSE
  // before the sweep), MRI 1.6k ... 357k 0.13 / 0.03, 0.15 / 0.05, 0.17 / 0.06, 0.22 / 0.07,
  // 0.26 / 0.08, 0.30 / 0.09, 0.36 / 0.11; CT head 1.6k ... 380k 0.12 / 0.04 ... 0.62 / 0.30;
  // ironProt 2.6k ... 320k 0.29 / 0.10 ... 0.93 / 0.61; the smooth synthetic 256^3 volume of the
  // report to 200k 0.12 / 0.04: the second sweep gains 15-45 % of the first's drop.
  const int passes = options.FlipRounds > 0 ? std::max(1, options.OptimizationSweeps) : 1;
  // The element systems match the current cells (the flips and the relocation keep them so)
  // and @a values has a value per vertex: no refit needed before the next step.
  auto systemsCurrent = [&](const std::vector<double>& values)
  {
    return leaves.Mom.empty() &&
      em.size() == static_cast<std::size_t>(10 * leaves.NumberOfTets()) &&
      values.size() == leaves.X.size() / 3;
  };
  const int sweepsPerPass =
    options.FlipRounds > 0 ? std::min(1, options.OptimizationSweeps) : options.OptimizationSweeps;
  for (int pass = 0; pass < passes; ++pass)
  {
    const double p0 = passStart + (0.9 - passStart) * pass / passes;
    const double p1 = passStart + (0.9 - passStart) * (pass + 1) / passes;
    bool converged = false; // the sweep of this pass gained less than OptimizationTolerance
    if (options.FlipRounds > 0)
    {
      // The flips are judged with the L2 values of the current topology (whatever options.Fit
      // says, as for the relocation); after a sweep, with the values it left (see above).
      const bool relocated = pass > 0 && sweepsPerPass > 0 && systemsCurrent(warmValues);
      if (relocated)
      {
        fit.U = warmValues;
      }
      else if (!fitL2OfCurrentTopology())
      {
        return aborted();
      }
      FlipControl fc;
      fc.Rounds = options.FlipRounds;
      fc.QualityFraction = options.QualityFraction;
      for (int a = 0; a < 3; ++a)
      {
        fc.Spacing[a] = grid.Spacing[a];
      }
      if (targetN > 0)
      {
        // No growth past the target (the bisection may overshoot it by a few cells): 2-3 flips
        // only as far as 3-2 flips or the remaining budget make room.
        fc.MaxCellGrowth = std::max<std::int64_t>(0, targetN - KeptCells(leaves, fit.U, ctl));
      }
      if (!flipFloorQ.empty())
      {
        // The floors of the cells' origins (the relocation keeps the topology and the floors).
        fc.MeanRatioFloor = &flipFloorQ;
        fc.SineFloor = &flipFloorS;
      }
      fc.Mon = &mon;
      fc.Progress0 = p0;
      fc.Progress1 = sweepsPerPass > 0 ? 0.4 * p0 + 0.6 * p1 : p1;
      FlipStats fs = FlipEdges(leaves, vox, fit.U, fc, options.For, &em, &eb, &ec);
      if (fs.Failed)
      {
        error = "internal error: the edge flips lost conformity";
        return false;
      }
      if (fs.Aborted || mon.Aborted())
      {
        return aborted();
      }
      flipFloorQ.swap(fs.MeanRatioFloor);
      flipFloorS.swap(fs.SineFloor);
      warmValues = fit.U; // the vertices and their values are unchanged
      haveWarm = true;
      fitCurrent = false;
    }

    if (sweepsPerPass > 0)
    {
      // Vertex relocation needs the L2 values of the final topology (whatever options.Fit says,
      // so that the mesh does not depend on it); the final fit below then refits the moved mesh.
      // Straight after flips that updated the element systems, the values they were judged
      // with are used as they are (see above).
      const bool flipped = options.FlipRounds > 0 && systemsCurrent(fit.U);
      if (!flipped && !fitL2OfCurrentTopology())
      {
        return aborted();
      }
      RelocationControl rc;
      rc.Sweeps = sweepsPerPass;
      rc.QualityFraction = options.QualityFraction;
      rc.Regularization = options.FitRegularization;
      for (int a = 0; a < 3; ++a)
      {
        rc.Spacing[a] = grid.Spacing[a];
      }
      rc.Prior = [&](const double* x) { return SampleTrilinear(grid, x, fmin, invRange); };
      // Empty without flips and collapses: QualityFraction of the start.
      rc.MeanRatioFloor = &flipFloorQ;
      rc.SineFloor = &flipFloorS;
      rc.Mon = &mon;
      rc.Progress0 = options.FlipRounds > 0 ? 0.4 * p0 + 0.6 * p1 : p0;
      rc.Progress1 = p1;
      warmValues = fit.U;
      // Between sweeps a global refit, so that each sweep works from values consistent with the
      // moved mesh (measured: 3 sweeps with refits lower the error clearly more than without).
      rc.Refit = refitL2;
      const RelocationStats rs =
        RelocateVertices(leaves, vox, warmValues, em, eb, ec, rc, options.For);
      if (rs.Aborted)
      {
        return aborted();
      }
      haveWarm = true;
      fitCurrent = false;
      // The sweep's drop against the mesh's L2 error before it (summed in cell order by the
      // relocation: the same for any thread count).
      converged = options.OptimizationTolerance > 0.0 && pass + 1 < passes &&
        !(rs.StarSSEDrop >= options.OptimizationTolerance * rs.StartSSE);
    }
    result.OptimizationPasses = options.FlipRounds > 0 || sweepsPerPass > 0 ? pass + 1 : 0;
    if (converged)
    {
      break;
    }
  }
  if (voxelStride > 1)
  {
    if (!PartitionAllVoxels(
          grid, fmin, invRange, voxelStride, leaves, vox, allVoxels, options.For, em, eb, ec))
    {
      error = "internal error: a voxel that no cell of the optimized mesh holds";
      return false;
    }
    fitCurrent = false; // the final fit below: from all voxels, warm from the passes' values
  }
  if (!fitCurrent)
  {
    FitMesh(grid,
      leaves,
      options.Fit,
      options.FitRegularization,
      fmin,
      invRange,
      haveWarm ? &warmValues : nullptr,
      options.For,
      mon,
      em,
      eb,
      ec,
      fit);
    if (fit.Aborted || mon.Aborted())
    {
      return aborted();
    }
  }
  else if (options.Fit == FitMethod::LeastSquares)
  {
    fit.U = mesh.Value; // unchanged since the last check
  }
  mon.Progress(0.9);
  const std::vector<double>& u = options.Fit == FitMethod::LeastSquares ? fit.U : fit.Sampled;
  const bool haveL2 = options.Fit == FitMethod::LeastSquares;

  // --- Exact errors over all voxels, per cell -----------------------------------------------
  const std::int64_t nt = leaves.NumberOfTets();
  std::vector<double> cellSSE(nt, 0.0), cellMax(nt, 0.0), cellSSES(nt, 0.0), cellSSEL2(nt, 0.0);
  RunFor(options.For,
    nt,
    64,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        const double* P[4];
        double ut[4], st[4];
        for (int i = 0; i < 4; ++i)
        {
          const std::int32_t v = leaves.Tets[4 * t + i];
          P[i] = &leaves.X[3 * static_cast<std::size_t>(v)];
          ut[i] = u[v];
          st[i] = fit.Sampled[v];
        }
        double R[12];
        BarycentricMap(P, R);
        double sse = 0.0, ses = 0.0, mx = 0.0;
        for (std::uint32_t q = leaves.Begin[t]; q < leaves.End[t]; ++q)
        {
          int x, y, z;
          vox.Decode(vox.Pos[q], x, y, z);
          const double qx = x - R[9], qy = y - R[10], qz = z - R[11];
          const double l1 = R[0] * qx + R[1] * qy + R[2] * qz;
          const double l2 = R[3] * qx + R[4] * qy + R[5] * qz;
          const double l3 = R[6] * qx + R[7] * qy + R[8] * qz;
          const double l0 = 1.0 - l1 - l2 - l3;
          const double f = vox.Val[q];
          const double eu = l0 * ut[0] + l1 * ut[1] + l2 * ut[2] + l3 * ut[3] - f;
          const double es = l0 * st[0] + l1 * st[1] + l2 * st[2] + l3 * st[3] - f;
          sse += eu * eu;
          ses += es * es;
          mx = std::max(mx, std::fabs(eu));
        }
        cellSSE[t] = sse;
        cellSSES[t] = ses;
        cellMax[t] = mx;
      }
    });
  mon.Progress(0.95);

  // --- Omit empty cells ------------------------------------------------------------------------
  std::vector<char> keep(nt, 1);
  if (options.OmitEmptyCells)
  {
    // The rule the count target counted with (CountedCells), in normalised values.
    for (std::int64_t t = 0; t < nt; ++t)
    {
      const bool hasVox = leaves.End[t] > leaves.Begin[t];
      double ut[4];
      CellValues(leaves, u, t, ut);
      if (DroppedCell(hasVox ? leaves.FLo[t] : 1e30f, hasVox ? leaves.FHi[t] : -1e30f, ut,
            ctl.KeepLo, ctl.KeepHi))
      {
        keep[t] = 0;
      }
    }
  }

  // --- Output ---------------------------------------------------------------------------------
  const std::int64_t nv = static_cast<std::int64_t>(leaves.X.size() / 3);
  std::vector<std::int64_t> newId(nv, -1);
  for (std::int64_t t = 0; t < nt; ++t)
  {
    if (keep[t])
    {
      for (int i = 0; i < 4; ++i)
      {
        newId[leaves.Tets[4 * t + i]] = 0;
      }
    }
  }
  std::int64_t nOut = 0;
  for (std::int64_t v = 0; v < nv; ++v)
  {
    if (newId[v] == 0)
    {
      newId[v] = nOut++;
    }
  }
  result.Points.resize(3 * nOut);
  result.PointValues.resize(nOut);
  const double flo = -static_cast<double>(std::numeric_limits<float>::max());
  const double fhi = static_cast<double>(std::numeric_limits<float>::max());
  for (std::int64_t v = 0; v < nv; ++v)
  {
    if (newId[v] >= 0)
    {
      const std::int64_t o = newId[v];
      for (int a = 0; a < 3; ++a)
      {
        result.Points[3 * o + a] = grid.Origin[a] + grid.Spacing[a] * leaves.X[3 * v + a];
      }
      const double val = fmin + u[v] * range;
      result.PointValues[o] = static_cast<float>(std::min(fhi, std::max(flo, val)));
    }
  }
  double sse = 0.0, ses = 0.0, mx = 0.0, nKept = 0.0;
  levels = 0;
  for (std::int64_t t = 0; t < nt; ++t)
  {
    if (!keep[t])
    {
      continue;
    }
    std::int64_t v[4];
    for (int i = 0; i < 4; ++i)
    {
      v[i] = newId[leaves.Tets[4 * t + i]];
    }
    // Positive orientation in world space (spacing is positive, so index space has the same
    // sign); Maubach's children alternate orientation, TetGen's are fixed already.
    const double* P[4];
    for (int i = 0; i < 4; ++i)
    {
      P[i] = &leaves.X[3 * static_cast<std::size_t>(leaves.Tets[4 * t + i])];
    }
    const double a[3] = { P[1][0] - P[0][0], P[1][1] - P[0][1], P[1][2] - P[0][2] };
    const double b[3] = { P[2][0] - P[0][0], P[2][1] - P[0][1], P[2][2] - P[0][2] };
    const double c[3] = { P[3][0] - P[0][0], P[3][1] - P[0][1], P[3][2] - P[0][2] };
    const double det = a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0]) +
      a[2] * (b[0] * c[1] - b[1] * c[0]);
    if (det < 0.0)
    {
      std::swap(v[2], v[3]);
    }
    for (int i = 0; i < 4; ++i)
    {
      result.Tets.push_back(v[i]);
    }
    result.CellLevel.push_back(leaves.Level[t]);
    levels = std::max(levels, leaves.Level[t]);
    const double n = static_cast<double>(leaves.End[t] - leaves.Begin[t]);
    // In data units, like the point values; a data range beyond FLT_MAX (e.g. +-3e38) gives
    // errors no float can hold: saturate as the point values do instead of storing +inf.
    result.CellError.push_back(
      n > 0.0 ? static_cast<float>(std::min(fhi, std::sqrt(cellSSE[t] / n) * range)) : 0.0f);
    sse += cellSSE[t];
    ses += cellSSES[t];
    mx = std::max(mx, cellMax[t]);
    nKept += n;
  }
  result.NumberOfFiniteVoxels = static_cast<std::int64_t>(nKept);
  const double denom = nKept > 0.0 ? nKept : 1.0;
  result.RelativeRmsError = range > 0.0 ? std::sqrt(sse / denom) : 0.0;
  result.RelativeMaxError = range > 0.0 ? mx : 0.0;
  result.SamplingRelativeRmsError = range > 0.0 ? std::sqrt(ses / denom) : 0.0;
  result.L2RelativeRmsError = haveL2 ? result.RelativeRmsError : 0.0;
  result.Levels =
    options.Strategy == MeshStrategy::TetGenDelaunay ? deepestBisectionLevel : levels;
  result.FitIterations = fit.Iterations;
  if (targetE > 0.0 && result.RelativeRmsError > targetE * 1.0001 &&
    stop == BisectionMesh::Stop::Error)
  {
    std::ostringstream os;
    os << "Reached relative RMS error " << result.RelativeRmsError << " above the target "
       << targetE << ".";
    Append(result.Warning, os.str());
  }
  if (!exhaustedBeforeError.empty() && result.RelativeRmsError > targetE * 1.0001)
  {
    Append(result.Warning,
      exhaustedBeforeError + " Relative RMS error " + std::to_string(result.RelativeRmsError) +
        ", above the target " + std::to_string(targetE) + ".");
  }
  mon.Progress(1.0);
  return true;
}
} // namespace

//------------------------------------------------------------------------------------------------
FloatBuffer::~FloatBuffer()
{
  this->Release();
}

void FloatBuffer::Release()
{
  if (this->Values)
  {
    detail::FreeLarge(this->Values, this->Size * sizeof(float));
    this->Values = nullptr;
    this->Size = 0;
  }
}

bool FloatBuffer::Allocate(std::size_t n)
{
  this->Release();
  if (n == 0 || n > std::numeric_limits<std::size_t>::max() / sizeof(float))
  {
    return n == 0;
  }
  try
  {
    this->Values = static_cast<float*>(detail::AllocateLarge(n * sizeof(float)));
  }
  catch (const std::bad_alloc&)
  {
    return false;
  }
  this->Size = n;
  return true;
}

namespace
{
/// Error target search (ReduceToError): the pilot refinement stops at this multiple of the error
/// target, about the error that the collapses, flips and relocation at its count bring down to
/// the target (its ratio on the benchmark data: 1.4-2.6).
constexpr double PilotErrorFactor = 2.5;
/// At most this many reductions with a count target after the pilot.
constexpr int MaxSearchReductions = 6;
/// A reduction whose error is at least this fraction of the target ends the search.
constexpr double SearchCloseEnough = 0.9;
/// The next count is aimed at this fraction of the target, so that it meets the target when the
/// error falls a little slower than predicted.
constexpr double SearchAim = 0.97;

/**
 * An error target without a count target, when the pipeline lowers the error after the
 * refinement (collapses, flips, relocation): the refinement alone stops where its fit meets the
 * target and the later steps then take the error 2-3x below it, with several times the cells a
 * count target needs for the same error (CT head, target 0.02: 145,923 cells at 0.0079; the count
 * target reaches 0.0192 with 30,000). Instead: a pilot refinement without those steps to
 * PilotErrorFactor times the target gives a first count; reductions with count targets then
 * search (safeguarded secant on log count against log error, bracketed by the counts that met
 * and missed the target) for a small count whose error meets the target, and the smallest that
 * met it is returned. When none did (the error stopped falling, or the count cannot grow), the
 * reduction without a count target (the refinement to the target, then the passes, which may
 * grow the mesh) is made too, and the better of the two returned.
 */
bool ReduceToError(const VolumeGrid& grid,
  const ReductionOptions& options,
  double targetE,
  ReductionResult& result,
  std::string& error)
{
  result = ReductionResult();
  auto sub = [&](ReductionOptions o, double p0, double p1, ReductionResult& r)
  {
    if (options.Progress)
    {
      o.Progress = [&options, p0, p1](double f) { options.Progress(p0 + (p1 - p0) * f); };
    }
    if (!ReduceVolumeUnguarded(grid, o, r, error))
    {
      result = ReductionResult();
      return false;
    }
    return true;
  };
  constexpr double pilotEnd = 0.1;
  std::int64_t coarse = 0, n = 0;
  {
    ReductionOptions pilotOptions = options;
    pilotOptions.TargetNumberOfTetrahedra = 0;
    pilotOptions.TargetRelativeError = PilotErrorFactor * targetE;
    pilotOptions.CoarseningFraction = 0.0;
    pilotOptions.FlipRounds = 0;
    pilotOptions.OptimizationSweeps = 0;
    ReductionResult pilot;
    if (!sub(pilotOptions, 0.0, pilotEnd, pilot))
    {
      return false;
    }
    if (pilot.Aborted)
    {
      result = std::move(pilot);
      return true;
    }
    coarse = pilot.CoarseNumberOfTetrahedra;
    n = static_cast<std::int64_t>(pilot.Tets.size() / 4);
    if (pilot.RelativeRmsError > pilotOptions.TargetRelativeError)
    {
      // The pilot ran out of refinable cells before its own, looser target (sharp data: the
      // binary sphere's fit stays at 0.034): the passes lower such errors most, start lower.
      n /= 8;
    }
    n = std::max(coarse, n);
  } // the pilot's mesh is freed here

  ReductionResult best;   // the smallest reduction that met the target
  ReductionResult closest; // without one: the lowest error so far (fewer cells on ties)
  bool haveBest = false, haveClosest = false;
  std::int64_t lo = 0, hi = 0; // largest count that missed, smallest that met the target
  double nLast = 0.0, eLast = 0.0;
  bool stalled = false; // the error stopped falling with more cells, or the count cannot grow
  int runs = 0;
  for (int k = 0; k < MaxSearchReductions; ++k)
  {
    ReductionOptions o = options;
    o.TargetNumberOfTetrahedra = n;
    o.TargetRelativeError = 0.0;
    ReductionResult r;
    const double p0 = pilotEnd + (0.9 - pilotEnd) * k / MaxSearchReductions;
    const double p1 = pilotEnd + (0.9 - pilotEnd) * (k + 1) / MaxSearchReductions;
    if (!sub(o, p0, p1, r))
    {
      return false;
    }
    if (r.Aborted)
    {
      result = std::move(r);
      return true;
    }
    ++runs;
    const std::int64_t cells = static_cast<std::int64_t>(r.Tets.size() / 4);
    const double e = r.RelativeRmsError;
    const bool met = e <= targetE;
    // The count cannot grow (clamped target, or the refinement ran out of refinable cells).
    const bool capped = r.CountTargetUnreachable || r.RefinementExhausted;
    const bool rising = nLast > 0.0 && static_cast<double>(n) > nLast && !(e < eLast);
    if (met)
    {
      hi = n;
    }
    else
    {
      lo = std::max(lo, n);
      stalled = stalled || capped || rising;
    }
    double next = 0.0;
    if (e > 0.0 && std::isfinite(e))
    {
      // e ~ N^-alpha: alpha from the last two reductions (measured 0.15-1: low on noisy data
      // at low counts, high on sharp data at high counts).
      double alpha = 0.5;
      if (nLast > 0.0 && eLast > 0.0 && static_cast<double>(n) != nLast && e != eLast)
      {
        alpha = std::log(eLast / e) / std::log(static_cast<double>(n) / nLast);
        alpha = std::min(1.5, std::max(0.1, alpha));
      }
      next = static_cast<double>(n) * std::pow(e / (SearchAim * targetE), 1.0 / alpha);
    }
    nLast = static_cast<double>(n);
    eLast = e;
    if (met)
    {
      if (!haveBest || cells < static_cast<std::int64_t>(best.Tets.size() / 4))
      {
        best = std::move(r);
        haveBest = true;
      }
      closest = ReductionResult(); // no longer needed
      haveClosest = false;
    }
    else if (!haveBest &&
      (!haveClosest || e < closest.RelativeRmsError ||
        (e == closest.RelativeRmsError && r.Tets.size() < closest.Tets.size())))
    {
      closest = std::move(r);
      haveClosest = true;
    }
    if ((met && e >= SearchCloseEnough * targetE) || (!met && stalled) || !(next > 0.0))
    {
      break;
    }
    // Strictly inside the bracket, by at least 3 % (and one cell).
    const double upper = hi > 0
      ? static_cast<double>(hi) - std::max(1.0, 0.03 * static_cast<double>(hi))
      : 1e18;
    const double lower = lo > 0
      ? static_cast<double>(lo) + std::max(1.0, 0.03 * static_cast<double>(lo))
      : static_cast<double>(coarse);
    if (hi > 0 && lo > 0)
    {
      next = std::min(upper, std::max(lower, next));
    }
    else if (met)
    {
      next = std::max(static_cast<double>(coarse),
        std::min(upper, std::max(next, 0.125 * static_cast<double>(n))));
    }
    else
    {
      next = std::max(lower, std::min(next, 4.0 * static_cast<double>(n)));
    }
    if (!(lower <= upper) || std::llround(next) == n)
    {
      break;
    }
    n = std::llround(next);
  }
  if (!haveBest)
  {
    // No count met the target: the reduction without a count target, whose passes may grow the
    // mesh past what the search's count targets allow (2-3 flips), and the better of the two.
    ReductionOptions o = options;
    o.SearchErrorTarget = false;
    ReductionResult r;
    if (!sub(o, 0.9, 1.0, r))
    {
      return false;
    }
    if (r.Aborted)
    {
      result = std::move(r);
      return true;
    }
    if (r.RelativeRmsError <= targetE || !haveClosest ||
      r.RelativeRmsError < closest.RelativeRmsError)
    {
      closest = std::move(r);
      haveClosest = true;
    }
  }
  result = haveBest ? std::move(best) : std::move(closest);
  result.EffectiveTargetRelativeError = targetE;
  result.ErrorTargetReductions = runs;
  // The remarks of the reductions concern the search's own count targets: only the input's and
  // the search's are passed on.
  result.Warning.clear();
  const bool atLimit = result.RefinementExhausted || result.CountTargetUnreachable;
  result.CountTargetUnreachable = false;
  if (result.IgnoredVoxels > 0)
  {
    Append(result.Warning, IgnoredRemark(result.IgnoredVoxels));
  }
  if (options.TargetRelativeError == 0.0)
  {
    Append(result.Warning, DefaultErrorRemark);
  }
  if (result.RelativeRmsError > targetE)
  {
    Append(result.Warning,
      "The error target " + std::to_string(targetE) + " was not met: the best mesh found (" +
        std::to_string(result.Tets.size() / 4) + " cells) has a relative RMS error of " +
        std::to_string(result.RelativeRmsError) +
        (atLimit
            ? "; every cell is at the finest useful level (MaximumLevel, or the voxel size) or "
              "fits its voxels exactly."
            : "."));
  }
  if (options.Progress)
  {
    options.Progress(1.0);
  }
  return true;
}

bool ReduceVolumeDispatch(const VolumeGrid& grid,
  const ReductionOptions& options,
  ReductionResult& result,
  std::string& error)
{
  const bool errorOnly = options.TargetNumberOfTetrahedra == 0;
  const double targetE = options.TargetRelativeError > 0.0 ? options.TargetRelativeError
                                                          : DefaultTargetRelativeError;
  const bool lowersAfterRefinement = options.FlipRounds > 0 || options.OptimizationSweeps > 0 ||
    (options.CoarseningFraction > 0.0 && options.Strategy == MeshStrategy::Bisection);
  if (errorOnly && options.SearchErrorTarget && lowersAfterRefinement)
  {
    // Bad input fails before the pilot (whose options differ from the caller's).
    if (!ValidateInput(grid, options, error))
    {
      result = ReductionResult();
      return false;
    }
    return ReduceToError(grid, options, targetE, result, error);
  }
  return ReduceVolumeUnguarded(grid, options, result, error);
}
} // namespace

bool ReduceVolume(const VolumeGrid& grid,
  const ReductionOptions& options,
  ReductionResult& result,
  std::string& error)
{
  // An exception (std::bad_alloc above all: the voxel partition and the fit's systems of a
  // large volume) becomes an error; escaping into VTK's pipeline or Python, it would end the
  // process. What was built is freed.
  try
  {
    return ReduceVolumeDispatch(grid, options, result, error);
  }
  catch (const std::bad_alloc&)
  {
    error = "out of memory";
  }
  catch (const std::exception& e)
  {
    error = e.what();
  }
  result = ReductionResult();
  return false;
}

} // namespace tetracast
