// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file AdaptiveReduction.h
 * @brief VTK-free core of vtkAdaptiveTetrahedralReduction.
 *
 * Turns a regular volume into an adaptively refined, conforming tetrahedral mesh whose vertex
 * values are the least-squares (L2) best piecewise-linear approximation of the voxel data
 * (Lürig, Grosso, Ertl, "Implicit Adaptive Volume Ray-Casting", section 1, after [GLE96]).
 *
 * The VTK class converts the input array to float, fills VolumeGrid, calls ReduceVolume() and
 * wraps the result into a vtkUnstructuredGrid. Nothing here includes a VTK header.
 */
#ifndef tetracast_AdaptiveReduction_h
#define tetracast_AdaptiveReduction_h

#include <cstddef>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace tetracast
{

/// A regular grid of samples, x fastest. Values may hold NaN/Inf (see ReduceVolume()).
struct VolumeGrid
{
  int Dims[3] = { 0, 0, 0 };
  double Origin[3] = { 0.0, 0.0, 0.0 };
  double Spacing[3] = { 1.0, 1.0, 1.0 };
  const float* Values = nullptr; // Dims[0]*Dims[1]*Dims[2] values
};

enum class MeshStrategy
{
  Bisection = 0,     ///< conforming newest-vertex bisection of a Kuhn subdivision of the box
  TetGenDelaunay = 1 ///< error-driven vertex selection, then a TetGen tetrahedralization
};

enum class FitMethod
{
  LeastSquares = 0, ///< vertex values minimise the L2 error against the voxels
  Sampling = 1      ///< vertex values are the data sampled (trilinearly) at the vertices
};

/// Runs body(begin, end) over [0, n) in chunks, possibly on several threads. The VTK layer
/// passes a vtkSMPTools-backed implementation; the default runs serially. Results must not
/// depend on how the range is split. An exception thrown by body must reach the caller (not
/// end a worker thread): ReduceVolume() turns it into an error.
using ParallelFor = std::function<void(
  std::int64_t n, std::int64_t grain, const std::function<void(std::int64_t, std::int64_t)>& body)>;

struct ReductionOptions
{
  std::int64_t TargetNumberOfTetrahedra = 0; ///< 0: not used
  double TargetRelativeError = 0.0;          ///< RMS error / data range; 0: not used
  int MaximumLevel = 30;                     ///< bisection levels below the coarse mesh
  FitMethod Fit = FitMethod::LeastSquares;
  MeshStrategy Strategy = MeshStrategy::Bisection;
  /// Refine by the error of the continuous L2 fit in rounds (fit, refine the worst cells, refit)
  /// after a start by the local best-fit error; false: the local best-fit error throughout
  /// (faster, larger error). The rounds use the L2 fit also when Fit is Sampling, so the mesh
  /// does not depend on Fit for a count target.
  bool FitDrivenRefinement = true;
  /// Pull of each vertex towards the data sampled there, relative to the mean voxel weight of a
  /// vertex (0: the pure discrete L2 fit). Holds vertices of cells smaller than a voxel, which
  /// the voxels barely constrain, inside the data's range (see L2Fit.h).
  double FitRegularization = 2e-2;
  /// Sweeps of data-driven vertex relocation of the final mesh (either strategy; see
  /// VertexRelocation.h): vertices move so that faces follow the data's edges, each move
  /// accepted only when it lowers the L2 error of the vertex star and keeps the cells' quality,
  /// with a global refit after each sweep. 0: off. The topology and cell count are unchanged.
  /// With FlipRounds, every sweep follows a pass of flips (flips, sweep, flips, sweep, ...), and
  /// the global refit comes only after the last sweep (see AdaptiveReduction.cxx).
  /// See the VTK class for the measured gains and cost.
  int OptimizationSweeps = 2;
  /// With FlipRounds: the passes of flips and a sweep stop early once a sweep has lowered the
  /// L2 error of the mesh by less than this fraction of the error before it (the next pass
  /// would gain a fraction of that again; see the VTK class). 0: always OptimizationSweeps.
  double OptimizationTolerance = 0.15;
  /// Rounds of data-dependent flips of the final mesh before each relocation sweep (either
  /// strategy; see EdgeFlips.h): 2-3, 3-2 and 4-4 flips replace a few cells by another
  /// triangulation of the same vertices, each made only when it lowers the exact L2 error of its
  /// region with the fitted vertex values fixed and keeps every new cell at QualityFraction of
  /// the quality of the cells it comes from (a bound the relocation then keeps as well). With a
  /// count target the cell count does not grow past it (2-3 flips add a cell, 3-2 flips remove
  /// one). 0: off.
  /// See the VTK class for the measured gains and cost.
  int FlipRounds = 3;
  /// With a count target and the bisection strategy: refine to (1 + CoarseningFraction) times
  /// the target, then collapse the edges whose removal costs the least error down to the target
  /// (see EdgeCollapse.h), before the flips and the relocation. 0: off. See the VTK class for
  /// the measured gains and cost.
  double CoarseningFraction = 0.5;
  /// The mesh-quality bound of the collapses, the flips and the relocation: every cell they
  /// make keeps at least this fraction of the mean-ratio quality and of the smallest dihedral
  /// sine (world space) of the bisection cell it comes from. In (0, 1]; lower lets the cells
  /// follow the data more closely (lower error at equal count), higher keeps them rounder. See
  /// the VTK class for the measured trade-off.
  double QualityFraction = 0.1;
  /// The collapses, flips and relocation judge their changes on every voxel (1) or on a regular
  /// sublattice of the voxels, one in 2 or one in 4 (see VoxelSubsample.h); the final fit, the
  /// errors and the output use all voxels. 0: automatic, a sublattice only for volumes smooth
  /// at the voxel scale with many voxels per cell (AutoVoxelStride in the .cxx); see the VTK
  /// class for the rule and the measured errors and times.
  int OptimizationVoxelStride = 0;

  /// With an error target and no count target, when collapses, flips or relocation run: search
  /// for a small count whose reduction meets the error (a pilot refinement, then at most 6
  /// reductions with count targets; the smallest that met the target among those tried; see
  /// ReduceToError in the .cxx). false: refine until the refinement's fit meets the target, then
  /// optimise that mesh (its error ends 2-3x below the target, with several times the cells).
  bool SearchErrorTarget = true;

  /// Leave out cells where the data is empty: every voxel covered by the cell and every vertex
  /// value lies outside [KeepRange[0], KeepRange[1]], all on the same side (below or above), so
  /// the linear interpolant cannot cross the range inside the cell. Such regions are not refined.
  bool OmitEmptyCells = false;
  double KeepRange[2] = { 0.0, 0.0 };

  ParallelFor For;                         ///< empty: serial
  std::function<void(double)> Progress;    ///< fraction in [0,1]; may be empty
  std::function<bool()> Abort;             ///< returns true to stop early; may be empty
};

struct ReductionResult
{
  std::vector<double> Points;        ///< 3 per vertex
  std::vector<std::int64_t> Tets;    ///< 4 vertex ids per tetrahedron, positive orientation
  std::vector<float> PointValues;    ///< fitted value per vertex
  std::vector<int> CellLevel;        ///< refinement level per tetrahedron
  std::vector<float> CellError;      ///< local RMS error per tetrahedron (data units)

  double DataRange[2] = { 0.0, 0.0 }; ///< finite range of the input
  double RelativeRmsError = 0.0;      ///< RMS over voxels / range, of the returned mesh
  double RelativeMaxError = 0.0;      ///< max over voxels / range
  double SamplingRelativeRmsError = 0.0; ///< same mesh, values sampled at vertices
  int Levels = 0;                     ///< deepest refinement level reached
  int FitIterations = 0;              ///< CG iterations of the last fit
  bool Aborted = false;
  std::string Warning;                ///< non-fatal remarks (e.g. target clamped)

  // Additional diagnostics (all errors above are over the finite voxels of the returned cells;
  // with OmitEmptyCells that is the kept region only).
  std::int64_t CoarseNumberOfTetrahedra = 0; ///< cells of the Kuhn start mesh
  std::int64_t NumberOfFiniteVoxels = 0;     ///< voxels the errors are measured over
  double L2RelativeRmsError = 0.0;           ///< same mesh, L2-fitted values
  double EffectiveTargetRelativeError = 0.0; ///< the error target used (default when none set)
  int MaximumUsefulLevel = 0;                ///< level limit from MaximumLevel and voxel size
  /// Passes of flips and relocation made (at most OptimizationSweeps with flips; fewer when
  /// OptimizationTolerance ended them); 0 when neither ran.
  int OptimizationPasses = 0;
  /// The voxel sublattice the collapses, flips and relocation used (OptimizationVoxelStride;
  /// the automatic choice when 0): 1 every voxel (also when none of them ran), 2 or 4.
  int OptimizationVoxelStride = 1;
  std::int64_t Collapses = 0; ///< edge collapses made (CoarseningFraction)
  /// Reductions with a count target made by the error target's search (SearchErrorTarget); 0
  /// when there was no search.
  int ErrorTargetReductions = 0;
  /// The count target could not be reached: above what the finest useful level allows
  /// (clamped), or every cell was at that level or exact first (both with a warning).
  bool CountTargetUnreachable = false;
  /// The refinement stopped because every cell was at the finest useful level or exact.
  bool RefinementExhausted = false;
  std::int64_t IgnoredVoxels = 0; ///< NaN/Inf voxels of the input
};

/**
 * A float array for VolumeGrid::Values when the input must be converted, uninitialised. Large
 * ones (from 1 MB, on Linux) lie in whole 2 MB pages advised for transparent huge pages, as the
 * reduction's own arrays: converting a 256^3 uint8 volume then faults in a few dozen pages
 * instead of 16k (Colin27 at 255x256x255 through the VTK filter: 45k -> 29k minor faults for
 * the whole reduction; a fault costs ~20 us of system time on this virtual machine).
 */
class FloatBuffer
{
public:
  FloatBuffer() = default;
  ~FloatBuffer();
  FloatBuffer(const FloatBuffer&) = delete;
  FloatBuffer& operator=(const FloatBuffer&) = delete;
  /// Frees the old contents; false when @a n floats cannot be allocated (the buffer is empty).
  bool Allocate(std::size_t n);
  float* Data() const { return this->Values; }

private:
  void Release();

  float* Values = nullptr;
  std::size_t Size = 0;
};

/**
 * Reduce @a grid. Returns false and sets @a error for input that cannot give a mesh (no
 * samples, not 3-D, conflicting options) and when memory runs out; never throws. NaN/Inf
 * voxels are ignored by the fit and the error estimator.
 */
bool ReduceVolume(const VolumeGrid& grid, const ReductionOptions& options,
  ReductionResult& result, std::string& error);

} // namespace tetracast

#endif
