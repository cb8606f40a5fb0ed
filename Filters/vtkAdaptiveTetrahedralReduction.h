// SPDX-License-Identifier: BSD-3-Clause
/**
 * @class   vtkAdaptiveTetrahedralReduction
 * @brief   reduce a regular volume to an adaptive tetrahedral grid, the L2-best linear fit
 *
 * vtkAdaptiveTetrahedralReduction turns a vtkImageData into a conforming, adaptively refined
 * vtkUnstructuredGrid of VTK_TETRA cells whose vertex values give the least-squares (L2) best
 * piecewise-linear approximation of the voxel data for a given number of tetrahedra or a
 * given error. This is the preprocessing of Lürig, Grosso, Ertl, "Implicit Adaptive Volume
 * Ray-Casting" (section 1, after Grosso et al. [GLE96]):
 *
 * 1. the box is split into a coarse Kuhn (Freudenthal) tetrahedrization;
 * 2. a local error estimator marks the cells where the current fit is worst, and those are
 *    refined by conforming newest-vertex bisection (no hanging vertices), level by level;
 * 3. the vertex values are fitted in the L2 sense (a sparse SPD system solved by
 *    preconditioned conjugate gradients, warm-started from the previous level);
 * 3b. with a target number of tetrahedra (CoarseningFraction), refinement runs past the target
 *    and the edges whose collapse costs the least error are collapsed back down to it, so that
 *    cells that conformity alone created move to where the data needs them;
 * 4. optionally (FlipRounds) groups of two to four cells are re-triangulated (2-3, 3-2 and 4-4
 *    flips) where another triangulation of the same vertices fits the data better;
 * 5. optionally (OptimizationSweeps) the vertices move so that faces follow edges in the data
 *    (r-adaptivity at a fixed cell count), and the values are refitted; with flips, 4 and one
 *    sweep of 5 alternate (flips, sweep, flips, sweep for the default 2 sweeps).
 *
 * Refinement stops at whichever comes first: TargetNumberOfTetrahedra, TargetRelativeError
 * (RMS error divided by the data range) or MaximumLevel. An error target alone is met by
 * searching for a small count whose reduction meets it (SearchErrorTarget). Fine cells end up where the data
 * varies fast, coarse ones where it is smooth; with OmitEmptyCells, none where the data lies
 * outside KeepRange (the output is then possibly non-convex).
 *
 * The output carries the fitted point scalars under the input array's name, plus the cell
 * arrays "RefinementLevel" and "LocalError" (local RMS error, data units). After an update,
 * GetRelativeRMSError(), GetRelativeMaximumError() and GetSamplingRelativeRMSError() report
 * the achieved error of the fit and, for comparison, of plain vertex sampling on the same mesh.
 *
 * The scalars are chosen with SetInputArrayToProcess() (default: the active point scalars, else
 * the active cell scalars); any scalar type, one component. A cell array is taken as samples at
 * the cell centres: the mesh then spans the box of the centres, half a spacing inside the
 * image's (for an image piece, with a warning: neighbouring pieces leave a gap of one spacing).
 *
 * @warning
 * The image needs at least two samples along every axis. NaN/Inf voxels are ignored by the fit.
 * Work is threaded with vtkSMPTools; the output does not depend on the number of threads.
 * Progress (UpdateProgress) follows the time spent: the refinement runs to 0.3, the edge
 * collapses to 0.4 and the optimization passes to 0.9 (the refinement to 0.8 without them);
 * AbortExecute, checked between progress steps and within the fits, returns an empty output.
 * The optimization is most of the time on a large volume: vtkRTAnalyticSource's 256^3 wavelet
 * to 200,000 tetrahedra took 5.9 / 5.9 s with the defaults on two threads of a shared 2-core
 * machine, 4.4 s with CoarseningFraction 0 (relative RMS error 0.00243 / 0.00252; 2.2 s
 * with neither collapses, sweeps nor flips, 0.0043 in an earlier measurement); Colin27
 * resampled to 256^3 5.9-6.2 s against 4.5 s (0.01822 / 0.02069); the benchmark report's
 * smooth synthetic volume 3.4-4.2 s (peak memory about 590 MB).
 *
 * @sa
 * vtkTetraRayCastMapper vtkAdaptiveVolumeMapper vtkDataSetTriangleFilter
 */
#ifndef vtkAdaptiveTetrahedralReduction_h
#define vtkAdaptiveTetrahedralReduction_h

#include "TetraCastFiltersModule.h" // for export macro
#include "vtkUnstructuredGridAlgorithm.h"

class TETRACASTFILTERS_EXPORT vtkAdaptiveTetrahedralReduction : public vtkUnstructuredGridAlgorithm
{
public:
  static vtkAdaptiveTetrahedralReduction* New();
  vtkTypeMacro(vtkAdaptiveTetrahedralReduction, vtkUnstructuredGridAlgorithm);
  void PrintSelf(ostream& os, vtkIndent indent) override;

  ///@{
  /**
   * Stop refining once the mesh has this many tetrahedra (0: no count target). The final count
   * is close to, and not above, the target by more than one refinement step. With
   * OmitEmptyCells the target counts the cells that are kept (the dropped ones do not use it
   * up, so the kept region gets all of them); the edge flips and the vertex relocation then
   * move faces onto the kept region's boundary, which can leave a few percent fewer kept cells
   * (25,047 for 25,000 on the CT head above 20 % of its range, 7,236 for 8,000 on a binary
   * sphere). With FitMethod SAMPLING the cells are counted with the L2 values that drive the
   * refinement, while the output keeps cells by the sampled values: the count can then also be
   * above the target on sharp data (8,341 for 8,000, 6,519 for 6,000 on the sphere). Without
   * FitDrivenRefinement the local estimator may find every remaining cell exact before the
   * target is reached (a warning says so). Default 0.
   */
  vtkSetClampMacro(TargetNumberOfTetrahedra, vtkIdType, 0, VTK_ID_MAX);
  vtkGetMacro(TargetNumberOfTetrahedra, vtkIdType);
  ///@}

  ///@{
  /**
   * Stop refining once the RMS error over all voxels, divided by the data range, is at most
   * this (0: no error target). When neither target is set, 0.01 is used. Without a count target
   * see SearchErrorTarget. Default 0.
   */
  vtkSetClampMacro(TargetRelativeError, double, 0.0, 1.0);
  vtkGetMacro(TargetRelativeError, double);
  ///@}

  ///@{
  /**
   * With an error target and no count target: search for a small number of tetrahedra whose
   * reduction meets the error (on). The collapses, flips and relocation after the refinement
   * take the error 2-3x below what the refinement stopped at, so refining until the fit meets
   * the target (off) returns several times the cells the target needs. Measured (cells at
   * relative RMS error in seconds, off -> on): CT head, target 0.02 / 0.01 / 0.005: 145,923 at
   * 0.0079 in 1.7 s / 366,855 at 0.0028 in 4.6 s / 1,552,499 at 0.0010 in 18.2 s -> 31,601 at
   * 0.0187 in 1.2 s / 94,916 at 0.0094 in 3.1 s / 191,300 at 0.0048 in 9.6 s; MRI (brainsmall),
   * 0.05 / 0.03: 8,785 at 0.0349 in 0.29 s / 91,902 at 0.0174 in 1.3 s -> 1,753 at 0.0491 in
   * 0.88 s / 15,885 at 0.0284 in 1.1 s; Colin27 resampled to 256^3, 0.02: 1,043,445 at 0.0084
   * in 23.5 s -> 169,264 at 0.0199 in 13.0 s. Small meshes can take longer than without the
   * search (the MRI at 0.05: 3x). The search makes a pilot refinement without those steps to
   * 2.5 times the target, then at most 6 reductions with count targets (a secant on log count
   * against log error, bracketed by the counts that met and missed the target, ending at one
   * within 0.9 of the target) and returns the smallest that met it. When none did (a level
   * limit, or sampled values that the passes do not lower), the reduction without the search is
   * made too and the better of the two returned, with a warning if it misses the target.
   * GetNumberOfErrorTargetReductions() tells how many reductions with count targets ran.
   * Without collapses, flips and relocation there is nothing to search for (the refinement's
   * error is the result's). Default on.
   */
  vtkSetMacro(SearchErrorTarget, bool);
  vtkGetMacro(SearchErrorTarget, bool);
  vtkBooleanMacro(SearchErrorTarget, bool);
  ///@}

  ///@{
  /**
   * Maximum number of bisection levels below the coarse mesh (three levels halve every edge).
   * Refinement never goes below about one voxel per tetrahedron. Default 30.
   */
  vtkSetClampMacro(MaximumLevel, int, 0, 60);
  vtkGetMacro(MaximumLevel, int);
  ///@}

  enum FitMethods
  {
    LEAST_SQUARES = 0, ///< vertex values minimise the L2 error (the paper's "best" fit)
    SAMPLING = 1       ///< vertex values are the data sampled at the vertices
  };

  ///@{
  /**
   * How vertex values are computed. Default LEAST_SQUARES.
   */
  vtkSetClampMacro(FitMethod, int, LEAST_SQUARES, SAMPLING);
  vtkGetMacro(FitMethod, int);
  void SetFitMethodToLeastSquares() { this->SetFitMethod(LEAST_SQUARES); }
  void SetFitMethodToSampling() { this->SetFitMethod(SAMPLING); }
  ///@}

  enum MeshingStrategies
  {
    BISECTION = 0,      ///< conforming newest-vertex bisection of a Kuhn mesh
    TETGEN_DELAUNAY = 1 ///< error-driven vertices tetrahedralized by TetGen
  };

  ///@{
  /**
   * How the mesh is built. Default BISECTION. TETGEN_DELAUNAY tetrahedralizes the vertices the
   * error-driven bisection chose with TetGen (Delaunay), then fits and optimizes them the same
   * way: measured (BenchAdaptiveReductionCore, voxel RMS against uniform downsampling) 2-7 %
   * lower error from 14k cells up on the CT head, 46k up on the MRI, 8.6k-69k on the iron
   * protein, up to 3 % higher at the smallest counts, for 1.2-1.7x the time from 46k up (256^3
   * to 200k: 1.6x, same error), so bisection, which alone meets the 5 s target there, stays
   * the default.
   */
  vtkSetClampMacro(MeshingStrategy, int, BISECTION, TETGEN_DELAUNAY);
  vtkGetMacro(MeshingStrategy, int);
  void SetMeshingStrategyToBisection() { this->SetMeshingStrategy(BISECTION); }
  void SetMeshingStrategyToTetGenDelaunay() { this->SetMeshingStrategy(TETGEN_DELAUNAY); }
  ///@}

  ///@{
  /**
   * Refine by the error of the continuous L2 fit (rounds of fit, refine the worst cells, refit)
   * after a start by the local best-fit error. Off: the local best-fit error only (somewhat
   * faster, larger error, much larger on sharp data at high counts). Default on.
   */
  vtkSetMacro(FitDrivenRefinement, bool);
  vtkGetMacro(FitDrivenRefinement, bool);
  vtkBooleanMacro(FitDrivenRefinement, bool);
  ///@}

  ///@{
  /**
   * Pull of each vertex towards the data sampled there, relative to the mean voxel weight of
   * a vertex; 0 gives the pure discrete L2 fit. Cells smaller than a voxel leave some vertices
   * barely constrained by the voxels, and rays sample the field between voxels too: without
   * the pull those values swing far outside the data range (CT head, 200,000 cells:
   * -12,796..16,288 for data 0..3,926), which shows as speckles in every renderer. Measured at
   * 250x250 against the full-resolution reference image, RMSE in 8-bit levels for 0 / 0.01 /
   * 0.03: CT head 200k 8.86 / 4.70 / 4.06, MRI 200k 3.84 / 2.58 / 2.59, for +2.6 % / +6.3 %
   * RMS error over the voxels. Default 0.02.
   */
  vtkSetClampMacro(FitRegularization, double, 0.0, 1.0);
  vtkGetMacro(FitRegularization, double);
  ///@}

  ///@{
  /**
   * Sweeps of data-driven vertex relocation of the final mesh (either strategy; 0: off).
   * Isotropic refinement resolves an edge in the data only by shrinking cells; a sweep moves
   * every vertex whose cells hold more than half the mean error per voxel by steepest descent of
   * the L2 error of its cells (value re-fitted; boundary vertices within their box face), so that
   * faces follow the data's edges. Without flips a global fit follows each sweep. With
   * FlipRounds, a pass of edge flips precedes every sweep (the moved vertices open up new flips,
   * the flips new moves), and the values are refitted globally only after the last sweep: each
   * sweep starts from the values its flips were judged with, later flips from those the sweep
   * left (refitted locally at the moved vertices).
   * Every cell keeps at least QualityFraction of its mean-ratio quality and of the sine of its
   * smallest dihedral angle (CT head, 112k, at 0.5: dihedral angles 36-144 degrees become
   * 17-163; at the default 0.1 the smallest is about 3.4 degrees). Cells and count
   * are unchanged, the output is independent of the thread count. Measured ratio of the RMS
   * error to uniform downsampling at equal count (vtkImageResample + vtkDataSetTriangleFilter)
   * for 0 / 1 / 2 sweeps without flips (an earlier version): CT head 112k 0.61 / 0.44 / 0.41,
   * 46k 0.71 / 0.58 / 0.56; MRI 107k 0.67 / 0.53 / 0.51; ironProt 164k 0.31 / 0.15 / 0.13
   * (TETGEN_DELAUNAY, 1 sweep: about the same). Rendered (250x250, against the full-resolution
   * reference) the CT head at 200k goes from RMSE 4.31 to 3.60 / 3.52 8-bit levels. Cost: 1.54x /
   * 1.95x the reduction's instructions without (callgrind, 128^3 to 50k); 256^3 to 200k took
   * 2.9-3.1 s on one thread, 2.5-2.7 s on two (2.1-2.4 / 1.4-2.1 s without) on a shared 2-core
   * machine. With the default 3 flip
   * rounds, 1 / 2 sweeps alternating with flips: MRI 46k 0.527 / 0.496, 107k 0.476 / 0.445; CT
   * head 46k 0.494 / 0.452, 112k 0.363 / 0.322; Colin27 (MRI, 181x217x181) 200k 0.512 / 0.469
   * (report's uniform grid), then with a global fit between every pass of flips and its sweep
   * and between the passes; the second pass cost 1.33x the instructions of one pass (callgrind,
   * 128^3 to 50k), over the time budget. Since the relocation updates the element systems of the
   * cells it changes in place instead of summing the moments of all voxels again, the flips pair
   * faces by a radix sort and the fits within the alternation are left out, 2 sweeps give MRI 46k
   * 0.499, 107k 0.449, 208k 0.387; CT head 46k 0.458, 112k 0.329, 216k 0.211; ironProt 164k
   * 0.109; Colin27 200k 0.473 (1 sweep now: MRI 46k 0.529, CT head 46k 0.498, Colin27 0.515),
   * at 1.14x the instructions of the former 1-sweep default for 256^3 to 200k (callgrind, one
   * thread: 28.1 G against 24.6 G); it took 3.3-4.0 s on two threads against 2.7-3.7 s (6 runs
   * each, alternated, on a shared 2-core machine), 4.4 against 3.7 s on one; peak memory 410 ->
   * 387 MB. Default 2.
   */
  vtkSetClampMacro(OptimizationSweeps, int, 0, 100);
  vtkGetMacro(OptimizationSweeps, int);
  ///@}

  ///@{
  /**
   * With FlipRounds: the passes of flips and a relocation sweep stop early once a sweep has
   * lowered the L2 error of the mesh by less than this fraction of the error before it; 0 runs
   * all OptimizationSweeps. The second sweep gains 15-45 % of the first's drop (measured drops of
   * the first / second sweep: MRI 1.6k 0.13 / 0.03 ... 357k 0.36 / 0.11; CT head 1.6k 0.12 /
   * 0.04 ... 380k 0.62 / 0.30; ironProt 2.6k 0.29 / 0.10 ... 320k 0.93 / 0.61), so where the
   * first gains little the second, at the cost of the first, is skipped: with the default 0.15
   * the MRI and the CT head at 1.6k and the report's smooth synthetic 256^3 volume to 200k (first
   * sweep 0.12: 4.3 s instead of 6.3-6.8 s for two, on two threads of a quiet 2-core machine)
   * stop after one pass. GetNumberOfOptimizationPasses() tells how many ran. Default 0.15.
   */
  vtkSetClampMacro(OptimizationTolerance, double, 0.0, 1.0);
  vtkGetMacro(OptimizationTolerance, double);
  ///@}

  ///@{
  /**
   * Rounds of data-dependent edge flips of the final mesh, before each relocation sweep (either
   * strategy; 0: off). Bisection splits only along the Kuhn lattice, so an oblique edge in the
   * data is crossed by cell edges another triangulation of the same vertices would avoid. A
   * flip re-triangulates two to four cells: 2-3 (a face becomes an edge), 3-2 (the inverse) and
   * 4-4 (the octahedron around an edge takes another diagonal; most flips on real data). It is
   * made only when it lowers the exact L2 error of its cells with the fitted vertex values
   * fixed, and every new cell keeps at least QualityFraction of the mean-ratio quality and of
   * the smallest dihedral-angle sine of the cells it comes from (the relocation then keeps that
   * same bound, so both together are never worse than that fraction of the bisection's
   * quality). Per round the best
   * non-overlapping flips are applied, ordered by their gain; the output is independent of the
   * thread count. With TargetNumberOfTetrahedra the count does not grow past the target (2-3
   * flips add a cell, 3-2 flips remove one). Measured ratio of the RMS error to uniform
   * downsampling at equal count (vtkImageResample + vtkDataSetTriangleFilter), with one
   * relocation sweep, without / with 3 rounds (an earlier version; the current defaults: see
   * OptimizationSweeps): MRI 107k 0.532 / 0.488, 46k 0.580 / 0.540; CT head 112k 0.443 / 0.384,
   * 46k 0.584 / 0.518; ironProt 164k 0.149 / 0.129. Most flips are 4-4 flips. Cost: 1.29x the
   * reduction's instructions without flips (callgrind, MRI to 107k); 256^3 to 200k took
   * 3.7-4.6 s on one thread, 2.6-3.8 s on two (2.8-4.1 / 1.9-2.6 s without) on a shared
   * 2-core machine, peak memory unchanged (408-422 MB). Default 3.
   */
  vtkSetClampMacro(FlipRounds, int, 0, 100);
  vtkGetMacro(FlipRounds, int);
  ///@}

  ///@{
  /**
   * With a target number of tetrahedra (BISECTION strategy): refine to (1 + CoarseningFraction)
   * times the target, then collapse edges back down to it, in rounds: every vertex evaluates its
   * three shortest edges (the exact increase of its star's L2 error with the values fixed, from
   * about 8 voxels per cell), the cheapest collapses per removed cell with disjoint stars are
   * made (half of the cells still to remove per round, all in the fourth), and the values are
   * refitted. A collapse keeps every changed cell at QualityFraction of the quality of the
   * cell it comes from, as the flips and the relocation do. Conformity of bisection makes cells
   * around every refined edge; the collapses take back those the data does not need. 0 turns
   * them off; TETGEN_DELAUNAY does not use them, an error target alone only through the
   * reductions of its search (SearchErrorTarget).
   *
   * Measured with the defaults otherwise, before QualityFraction went from 0.5 to 0.1 (ratio of the
   * RMS error to uniform downsampling at equal count, the benchmark report's grids, 12.5k / 25k /
   * 50k / 100k / 200k tetrahedra; CoarseningFraction 0 -> 0.5): CT head 0.560 / 0.500 / 0.425 /
   * 0.322 / 0.210 -> 0.522 / 0.451 / 0.381 / 0.270 / 0.163; MRI 0.585 / 0.544 / 0.487 / 0.441 /
   * 0.390 -> 0.548 / 0.515 / 0.455 / 0.406 / 0.347; Colin27 0.625 / 0.569 / 0.546 / 0.512 / 0.469
   * -> 0.582 / 0.542 / 0.512 / 0.476 / 0.429. At 5,000 tetrahedra of the CT head the gain is 2 %;
   * the smooth synthetic 256^3 volume of the report gains 15 % (relative RMS 0.000293 -> 0.000250),
   * the 256^3 wavelet nothing (0.002541 -> 0.002558). 0.25 gains about half as much, 1.0 little
   * more than 0.5 (CT head 12.5k 0.514, 50k 0.378). Cost, two threads of a shared 2-core machine:
   * Colin27 resampled to 256^3, to 200k, 4.0-4.6 -> 5.9-6.2 s (about 1.8 s in the collapses, the
   * rest in refining to 300k), peak memory about +65 MB; the wavelet 4.6-4.9 -> 6.2-6.4 s; the CT
   * head to 60k 0.55 -> 1.13 s. With QualityFraction 0.1 (the default now), 0 -> 0.5: CT head 0.512
   * / 0.447 / 0.367 / 0.271 / 0.176 -> 0.461 / 0.387 / 0.312 / 0.221 / 0.133; MRI 0.533 / 0.498 /
   * 0.441 / 0.394 / 0.343 -> 0.493 / 0.461 / 0.405 / 0.357 / 0.302; Colin27 0.550 / 0.506 / 0.489 /
   * 0.460 / 0.412 -> 0.4999 / 0.472 / 0.451 / 0.416 / 0.369; Colin27 at 256^3 to 200k 4.7-5.0 ->
   * 7.2-7.4 s (alternating, a fast phase of the machine; 5.1-5.5 -> 7.8-8.1 s in a slow one). Set 0
   * where time matters more than error (before the automatic voxel sublattice of
   * OptimizationVoxelStride, the 5 s target for 256^3 to 200k held only then; with it the
   * defaults meet it on the resampled data sets, see there). Default 0.5.
   */
  vtkSetClampMacro(CoarseningFraction, double, 0.0, 1.0);
  vtkGetMacro(CoarseningFraction, double);
  ///@}

  ///@{
  /**
   * The shape bound of the edge collapses, the flips and the vertex relocation: every cell they
   * make keeps at least this fraction of the mean-ratio quality and of the smallest
   * dihedral-angle sine (world space) of the bisection cell it comes from (for TETGEN_DELAUNAY,
   * of the TetGen cell). The floors stop slivers, caps and needles; lower floors let cells
   * stretch along the data's edges and layers. Measured with the defaults otherwise (ratio of
   * the RMS error to uniform downsampling at equal count, the benchmark report's grids, 12.5k /
   * 25k / 50k / 100k / 200k tetrahedra; QualityFraction 0.5 -> 0.1): CT head 0.522 / 0.451 /
   * 0.381 / 0.270 / 0.163 -> 0.461 / 0.387 / 0.312 / 0.221 / 0.133; MRI 0.548 / 0.515 / 0.455 /
   * 0.406 / 0.347 -> 0.493 / 0.461 / 0.405 / 0.357 / 0.302; Colin27 0.582 / 0.542 / 0.512 /
   * 0.476 / 0.429 -> 0.4999 / 0.472 / 0.451 / 0.416 / 0.369 (10-18 % lower). 0.25 gains about
   * three quarters of that (12.5k: 0.478 / 0.508 / 0.516), 0.05 little more (0.458 / 0.490 /
   * 0.496). The smallest dihedral angle of the CT head's meshes goes from 17.2 to 3.4 degrees
   * (1st percentile 17.4-17.6 -> 4.4-5.1); rendered against the full-resolution reference
   * (stiff-aware default) the CT head's image RMSE goes 5.79 -> 4.38/255 at 12.5k, 3.26 -> 3.18
   * at 200k, at 3-6 % more render time (68.9 instead of 65.4 cell steps per ray at 200k). Cost,
   * two threads of a shared 2-core machine: Colin27 resampled to 256^3, to 200k, 6.2-6.5 ->
   * 7.7-7.8 s (relative RMS 0.02153 -> 0.01840; with CoarseningFraction 0 4.1-4.3 s, 0.02373 ->
   * 4.7-5.0 s, 0.02075); the wavelet 7.2-8.1 s in two runs each, 0.5 / 0.1 (0.00256 ->
   * 0.00242); the CT head to 200k 2.7 -> 2.9 s. Default 0.1.
   */
  vtkSetClampMacro(QualityFraction, double, 0.01, 1.0);
  vtkGetMacro(QualityFraction, double);
  ///@}

  ///@{
  /**
   * The edge collapses, flips and relocation judge every change by the voxels of the cells it
   * touches (1), or by a regular sublattice of them: one voxel in 2 (i + j + k even) or one in
   * 4 (i + 2j + 3k a multiple of 4); the final fit, the errors and the output come from all
   * voxels again (each voxel is located in the optimized mesh by a walk from its neighbour's
   * cell; the result does not depend on the thread count). 0 (the default) chooses: a
   * sublattice only for a volume smooth at the voxel scale, the RMS difference between a voxel
   * and the mean of its six neighbours at most 0.8 % of the data range (measured: the CT head,
   * MRI and Colin27 resampled to 256^3 0.19 / 0.40 / 0.56 %, the same scans at their native
   * resolution 2.3 / 1.9 / 1.2 %), whose cells will hold on average at least 40 voxels (one in
   * 2) or 80 (one in 4); else every voxel. GetEffectiveOptimizationVoxelStride() tells which
   * ran. Other values are an error. Where the data has detail at the voxel scale a sublattice
   * costs error, and with few voxels per cell it neither saves time nor keeps the error.
   * Measured (relative RMS over all voxels for 1 / 2 / 4, two threads of a shared 2-core
   * machine): Colin27 resampled to 256^3, to 200k, 0.01829 / 0.01828 / 0.01826 in 6.9 / 6.0 /
   * 5.5 s (one alternation in a slow stretch; the benchmark report has the medians); the CT
   * head resampled to 256^3, 200k, 0.00565 / 0.00565 / 0.00575 in 4.8 / 4.4 / 4.1 s; native
   * Colin27 (181x217x181) 12.5k 0.05122 / 0.05128 / 0.05102 in 1.21 / 0.88 / 0.69 s, 200k
   * 0.02148 / 0.02153 / 0.02202; the native MRI (brainsmall, 128x128x84) 12.5k 0.02992 / 0.03026
   * / 0.03032, 25k 0.02490 / 0.02522 / 0.02641; the native CT head (64x64x93) 12.5k 0.02829 /
   * 0.02831 / 0.02981; at 200k cells of the native CT head and MRI (2-7 voxels per cell) 0.00461
   * / 0.00885 / 0.01394 and 0.01135 / 0.01429 / 0.01782 at about the same time. The automatic
   * choice keeps every voxel for all the native data above. Default 0.
   */
  vtkSetClampMacro(OptimizationVoxelStride, int, 0, 4);
  vtkGetMacro(OptimizationVoxelStride, int);
  /// The stride the last update used (1 also when no collapse, flip or relocation ran).
  vtkGetMacro(EffectiveOptimizationVoxelStride, int);
  ///@}

  ///@{
  /**
   * Leave out cells where the data is empty: all voxels they cover and all their vertex values
   * lie outside KeepRange. The count target (SetTargetNumberOfTetrahedra) counts the kept cells
   * only, so at the same target the kept region is meshed more finely than in the whole box.
   * Default off.
   */
  vtkSetMacro(OmitEmptyCells, bool);
  vtkGetMacro(OmitEmptyCells, bool);
  vtkBooleanMacro(OmitEmptyCells, bool);
  ///@}

  ///@{
  /**
   * Scalar range of interest used by OmitEmptyCells. Default [1, VTK_DOUBLE_MAX]: cells where
   * the data is below 1 everywhere are dropped.
   */
  vtkSetVector2Macro(KeepRange, double);
  vtkGetVector2Macro(KeepRange, double);
  ///@}

  ///@{
  /**
   * Results of the last update: RMS and maximum error over the voxels divided by the data
   * range, the same RMS error with vertex sampling instead of the fit, the deepest level
   * reached, the conjugate-gradient iterations of the final fit, the passes of flips and
   * relocation made (OptimizationTolerance may end them before OptimizationSweeps), the edge
   * collapses made (CoarseningFraction) and the reductions with a count target made by the
   * error target's search (SearchErrorTarget; 0 without a search).
   */
  vtkGetMacro(RelativeRMSError, double);
  vtkGetMacro(RelativeMaximumError, double);
  vtkGetMacro(SamplingRelativeRMSError, double);
  vtkGetMacro(NumberOfLevels, int);
  vtkGetMacro(NumberOfFitIterations, int);
  vtkGetMacro(NumberOfOptimizationPasses, int);
  vtkGetMacro(NumberOfCollapses, vtkIdType);
  vtkGetMacro(NumberOfErrorTargetReductions, int);
  ///@}

protected:
  vtkAdaptiveTetrahedralReduction();
  ~vtkAdaptiveTetrahedralReduction() override = default;

  int FillInputPortInformation(int port, vtkInformation* info) override;
  int RequestData(vtkInformation* request, vtkInformationVector** inputVector,
    vtkInformationVector* outputVector) override;

  vtkIdType TargetNumberOfTetrahedra = 0;
  double TargetRelativeError = 0.0;
  bool SearchErrorTarget = true;
  int MaximumLevel = 30;
  int FitMethod = LEAST_SQUARES;
  int MeshingStrategy = BISECTION;
  bool FitDrivenRefinement = true;
  double FitRegularization = 0.02;
  int OptimizationSweeps = 2;
  double OptimizationTolerance = 0.15;
  int FlipRounds = 3;
  double CoarseningFraction = 0.5;
  double QualityFraction = 0.1;
  int OptimizationVoxelStride = 0;
  int EffectiveOptimizationVoxelStride = 1;
  bool OmitEmptyCells = false;
  double KeepRange[2] = { 1.0, VTK_DOUBLE_MAX };

  double RelativeRMSError = 0.0;
  double RelativeMaximumError = 0.0;
  double SamplingRelativeRMSError = 0.0;
  int NumberOfLevels = 0;
  int NumberOfFitIterations = 0;
  int NumberOfOptimizationPasses = 0;
  vtkIdType NumberOfCollapses = 0;
  int NumberOfErrorTargetReductions = 0;

private:
  vtkAdaptiveTetrahedralReduction(const vtkAdaptiveTetrahedralReduction&) = delete;
  void operator=(const vtkAdaptiveTetrahedralReduction&) = delete;
};

#endif
