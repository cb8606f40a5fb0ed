// SPDX-License-Identifier: BSD-3-Clause
/**
 * @class   vtkTetraRayCastMapper
 * @brief   ray casts tetrahedral grids cell to cell through the neighbour table
 *
 * vtkTetraRayCastMapper is a vtkUnstructuredGridVolumeMapper for linear tetrahedral grids that
 * needs no search inside the mesh: it implements Lürig, Grosso, Ertl, "Implicit Adaptive Volume
 * Ray-Casting" (sections 2 and 3).
 *
 * - Preprocessing (cached; redone only when the input, the scalars or the needed render mode
 *   change): per tetrahedron the coefficients of the linear interpolant (eq. 1-2), the four
 *   face planes and the neighbour across each face; gradient interpolants only when shading or
 *   iso-surfaces need them.
 * - Each ray enters the mesh through a boundary face (non-convex meshes and several
 *   entry/exit points per ray are handled), then walks from face to face; every cell segment
 *   is integrated, so the step size is the cell itself ("implicit adaptivity").
 * - Integration follows vtkVolumeProperty: colour (or gray) and scalar opacity transfer
 *   functions, ScalarOpacityUnitDistance with the image ray casters' convention
 *   tau = -ln(1 - alpha) / unitDistance (SetOpacityConventionToLinear() gives the
 *   unstructured integrators' tau = alpha / unitDistance), front-to-back compositing, early
 *   ray termination, the depth of opaque geometry already rendered, and the gradient opacity
 *   function (when enabled; see SetGradientOpacitySpacing(); VTK's unstructured-grid mappers
 *   ignore it). A 2-D transfer function is not applied and gets a warning, once until it is
 *   removed.
 *   SetIntegrationModeToStiffAware() (default) splits each segment at the transfer function's
 *   nodes and integrates the optical depth exactly; SetIntegrationModeToTrapezoid() is the
 *   paper's plain trapezoid rule (fastest); SetIntegrationModeToReference() sub-steps finely
 *   and serves as the converged reference for error measurements.
 * - Blend modes: composite, maximum intensity (exact on linear cells) and iso-surfaces
 *   (values from vtkVolumeProperty::GetIsoSurfaceValues(), hit exactly inside each cell,
 *   colour from the colour transfer function and opacity from the scalar opacity function at
 *   the iso-value, shaded with smoothed volume-weighted vertex gradients; always shaded,
 *   whatever vtkVolumeProperty::GetShade() says, since unlit surfaces show no shape).
 * - A vtkVolume's matrix (position, orientation, scale) is honoured: optical depth over
 *   ScalarOpacityUnitDistance and the angles of shading are measured in world coordinates.
 * - Clipping planes (vtkAbstractMapper::AddClippingPlane, any number) are honoured exactly:
 *   each ray is cut to the part on the side every plane's normal points to (VTK's
 *   unstructured-grid volume mappers ignore them). A ray that starts inside the mesh there is
 *   located as for a camera inside the mesh.
 *
 * RenderToImage() renders without any window (camera + volume + size -> float RGBA image),
 * for tests, benchmarks and batch use; Render() draws the same image into the renderer.
 * After each render the statistics (rays, cell steps, entries, lost and recovered rays) and
 * GetTimeToDraw() describe what was done.
 *
 * @warning
 * Non-tetrahedral cells are tetrahedralized (vtkDataSetTriangleFilter) with a warning, once per
 * change of the points or cells: new scalars (time steps) are mapped through it. The
 * scalars (SetScalarMode / SelectScalarArray, as for VTK's other volume mappers) need one
 * component. Cell scalars are rendered constant in every cell, as vtkProjectedTetrahedraMapper
 * renders them (composite and maximum intensity exactly; shading with the gradients of the
 * vertex means of the cell values, weighted by cell volume); iso-surfaces need point scalars.
 * Field-data scalars (SetScalarModeToUseFieldData) are point or cell values by their count. Threads come from vtkSMPTools; images do not depend on the number of threads.
 *
 * @sa
 * vtkUnstructuredGridVolumeRayCastMapper vtkProjectedTetrahedraMapper
 * vtkAdaptiveTetrahedralReduction vtkAdaptiveVolumeMapper
 */
#ifndef vtkTetraRayCastMapper_h
#define vtkTetraRayCastMapper_h

#include "TetraCastRenderingModule.h" // for export macro
#include "vtkUnstructuredGridVolumeMapper.h"

#include <memory> // for std::unique_ptr

class vtkCamera;
class vtkImageData;

class TETRACASTRENDERING_EXPORT vtkTetraRayCastMapper : public vtkUnstructuredGridVolumeMapper
{
public:
  static vtkTetraRayCastMapper* New();
  vtkTypeMacro(vtkTetraRayCastMapper, vtkUnstructuredGridVolumeMapper);
  void PrintSelf(ostream& os, vtkIndent indent) override;

  /// Same value as vtkVolumeMapper::ISOSURFACE_BLEND.
  static constexpr int ISOSURFACE_BLEND = 5;
  void SetBlendModeToIsoSurface() { this->SetBlendMode(ISOSURFACE_BLEND); }

  ///@{
  /**
   * Stop a ray once its accumulated opacity reaches this value (the paper used 0.8); 1
   * disables early ray termination. Default 0.99.
   */
  vtkSetClampMacro(EarlyRayTerminationThreshold, double, 0.0, 1.0);
  vtkGetMacro(EarlyRayTerminationThreshold, double);
  ///@}

  enum IntegrationModes
  {
    TRAPEZOID = 0,   ///< paper: transfer function at the faces only
    STIFF_AWARE = 1, ///< split at transfer-function nodes, exact optical depth
    REFERENCE = 2    ///< fine sub-stepping, the converged reference
  };

  ///@{
  /**
   * How each cell segment is integrated. Default STIFF_AWARE.
   */
  vtkSetClampMacro(IntegrationMode, int, TRAPEZOID, REFERENCE);
  vtkGetMacro(IntegrationMode, int);
  void SetIntegrationModeToTrapezoid() { this->SetIntegrationMode(TRAPEZOID); }
  void SetIntegrationModeToStiffAware() { this->SetIntegrationMode(STIFF_AWARE); }
  void SetIntegrationModeToReference() { this->SetIntegrationMode(REFERENCE); }
  ///@}

  enum OpacityConventions
  {
    EXPONENTIAL = 0, ///< vtkVolumeProperty / image ray casters: tau = -ln(1-a)/unit
    LINEAR = 1       ///< VTK's unstructured ray integrators: tau = a/unit
  };

  ///@{
  /**
   * Meaning of ScalarOpacityUnitDistance. Default EXPONENTIAL, so a reduced mesh looks like the
   * original volume in vtkFixedPointVolumeRayCastMapper / vtkGPUVolumeRayCastMapper.
   */
  vtkSetClampMacro(OpacityConvention, int, EXPONENTIAL, LINEAR);
  vtkGetMacro(OpacityConvention, int);
  void SetOpacityConventionToExponential() { this->SetOpacityConvention(EXPONENTIAL); }
  void SetOpacityConventionToLinear() { this->SetOpacityConvention(LINEAR); }
  ///@}

  ///@{
  /**
   * Shading normals from volume-weighted vertex gradients interpolated linearly (true,
   * the paper's section 3) or the flat per-cell gradient (false). Default true.
   */
  vtkSetMacro(SmoothGradients, bool);
  vtkGetMacro(SmoothGradients, bool);
  vtkBooleanMacro(SmoothGradients, bool);
  ///@}

  ///@{
  /**
   * Cast one ray per ImageSampleDistance x ImageSampleDistance pixels (1: one per pixel);
   * larger values for interactive use. Default 1.
   */
  vtkSetClampMacro(ImageSampleDistance, double, 0.1, 32.0);
  vtkGetMacro(ImageSampleDistance, double);
  ///@}

  ///@{
  /**
   * Adaptive image refinement (after Levoy 1990). 0 (default): one ray per (sampled) pixel.
   * A positive tolerance first casts rays on every 4th pixel of every 4th row, then refines
   * at spacing 2 and 1: a pixel whose computed neighbours at that spacing (2 along a row or
   * column, or 4 diagonal ones) differ by at most the tolerance (a quarter of it at spacing 2)
   * in every RGBA channel
   * (premultiplied, range [0,1]) is their mean instead of a ray. Fewer rays where the image is
   * smooth (background included), traced rays wherever neighbours disagree. Details narrower
   * than 4 pixels between agreeing rays can be missed; `python3 -m tetracast report` measures
   * the time and the image error of 4/255 and 16/255 beside one ray per pixel. Independent of
   * the thread count.
   */
  vtkSetClampMacro(ImageRefinementTolerance, double, 0.0, 1.0);
  vtkGetMacro(ImageRefinementTolerance, double);
  ///@}

  ///@{
  /**
   * Interactive renders. Render() counts as interactive when the render window's
   * DesiredUpdateRate is at or above InteractiveUpdateRate (the rule of vtkSmartVolumeMapper;
   * vtkRenderWindowInteractor raises the rate to its DesiredUpdateRate, 15 by default, while the
   * user drags, and lowers it to its StillUpdateRate for the render after). An interactive
   * render uses adaptive image refinement with at least InteractiveImageRefinementTolerance
   * (see ImageRefinementTolerance); still renders and RenderToImage() are not affected.
   * 0 turns it off. Defaults: tolerance 16/255 (frames 3.0-3.9x faster at 500x500 on the
   * report's 200k meshes in the default integration mode, within 0.56-0.92/255 RMS of the
   * mesh's converged image there), rate 1.
   */
  vtkSetClampMacro(InteractiveImageRefinementTolerance, double, 0.0, 1.0);
  vtkGetMacro(InteractiveImageRefinementTolerance, double);
  vtkSetClampMacro(InteractiveUpdateRate, double, 1.0e-10, 1.0e10);
  vtkGetMacro(InteractiveUpdateRate, double);
  /// Whether the last Render() was interactive (see InteractiveUpdateRate).
  vtkGetMacro(LastRenderWasInteractive, bool);
  ///@}

  ///@{
  /**
   * Gradient opacity (vtkVolumeProperty::SetGradientOpacity, enabled unless
   * DisableGradientOpacity is on): every cell's gradient is constant, so its factor is exact.
   * As VTK's image mappers do, the function is evaluated at the gradient magnitude (scalar
   * units per length of the data's coordinates; the vtkVolume's matrix is not applied, as
   * there) times this length, clamped at a quarter of the scalar range; beyond its last node
   * it follows the function's Clamping. The image mappers measure per mean voxel spacing: set
   * that spacing here to render a tetrahedrized or reduced image as they render the image
   * (vtkAdaptiveVolumeMapper sets it from its input at every update). The factor scales the
   * cell's extinction: the image mappers' product of each sample's opacity with it, for short
   * samples, without their dependence on the sample distance. Cell scalars have no gradient
   * inside a cell (every cell takes the value at 0; a warning says so). Not used by maximum
   * intensity and iso-surfaces. Default 1; clamped to [1e-30, 1e30].
   */
  vtkSetClampMacro(GradientOpacitySpacing, double, 1e-30, 1e30);
  vtkGetMacro(GradientOpacitySpacing, double);
  ///@}

  ///@{
  /**
   * The scalar range whose quarter clamps the gradient magnitude (see
   * SetGradientOpacitySpacing). Default (0, 0): the range of the rendered scalars.
   * vtkAdaptiveVolumeMapper sets its image's range, which the image mappers use (the reduced
   * mesh's range can be a little narrower).
   */
  vtkSetVector2Macro(GradientOpacityScalarRange, double);
  vtkGetVector2Macro(GradientOpacityScalarRange, double);
  ///@}

  ///@{
  /**
   * Stop rays at the depth of opaque geometry rendered before the volume. Default true.
   */
  vtkSetMacro(IntermixIntersectingGeometry, bool);
  vtkGetMacro(IntermixIntersectingGeometry, bool);
  vtkBooleanMacro(IntermixIntersectingGeometry, bool);
  ///@}

  ///@{
  /**
   * Empty-space skipping (default true): cells that the transfer function makes invisible
   * (opacity zero over the cell's whole scalar range; for iso-surfaces, no iso value in it;
   * always cells without data) are not integrated. A ray crosses a short gap of invisible
   * cells (up to 16) by walking on; past that it leaves the walk and re-enters through a
   * hierarchy over the visible region's boundary faces, rebuilt (and counted as
   * preprocessing) when the opacity function, the iso values, the blend mode or the mesh
   * change. The image is the same up to rounding; the statistics then count entries into the
   * visible region through that hierarchy. Not used for maximum intensity projection or on
   * meshes with zero-volume cells.
   */
  vtkSetMacro(SkipEmptySpace, bool);
  vtkGetMacro(SkipEmptySpace, bool);
  vtkBooleanMacro(SkipEmptySpace, bool);
  ///@}

  /**
   * Render @a volume (its property and matrix, this mapper's input) seen by @a camera into
   * @a output: a width x height image with a float RGBA point array "RGBA" (premultiplied
   * colour, alpha = accumulated opacity) over a transparent background. Needs no window or
   * OpenGL. Lights: a headlight. Returns false (with an error) when nothing could be rendered.
   */
  bool RenderToImage(vtkCamera* camera, vtkVolume* volume, int width, int height,
    vtkImageData* output);

  ///@{
  /**
   * Statistics of the last render: rays cast, rays that met the mesh, cell segments
   * integrated, mesh entries (several per ray for non-convex meshes), rays stopped by early
   * termination, rays that lost the mesh and were recovered, and rays that lost it for good
   * (should be 0), rays stopped by the hard per-ray step bound.
   */
  vtkGetMacro(NumberOfRays, vtkIdType);
  vtkGetMacro(NumberOfRaysHit, vtkIdType);
  vtkGetMacro(NumberOfCellSteps, vtkIdType);
  vtkGetMacro(NumberOfEntries, vtkIdType);
  vtkGetMacro(NumberOfTerminatedRays, vtkIdType);
  vtkGetMacro(NumberOfRecoveredRays, vtkIdType);
  vtkGetMacro(NumberOfLostRays, vtkIdType);
  vtkGetMacro(NumberOfStepLimitRays, vtkIdType);
  /// Pixels interpolated by adaptive image refinement (NumberOfRays + this = pixels rendered).
  vtkGetMacro(NumberOfInterpolatedPixels, vtkIdType);
  ///@}

  ///@{
  /**
   * Time of the last preprocessing (seconds: the mesh, and the empty-space structure when it
   * was rebuilt) and the bytes the preprocessed mesh and the empty-space structure hold.
   */
  vtkGetMacro(PreprocessingTime, double);
  vtkGetMacro(PreprocessedMemory, vtkIdType);
  ///@}

  ///@{
  /**
   * Whether the last render skipped empty space, and how many tetrahedra were visible then
   * (all of them when it did not skip).
   */
  vtkGetMacro(LastRenderSkippedEmptySpace, bool);
  vtkGetMacro(NumberOfVisibleTetrahedra, vtkIdType);
  ///@}

  /**
   * Number of tetrahedra of the preprocessed mesh (after tetrahedralization, if any).
   */
  vtkIdType GetNumberOfTetrahedra();

  /**
   * Faces of the preprocessed mesh shared by cells that are not a conforming pair: folded or
   * overlapping cells on the same side of the face, or more than two cells at one face. Such a
   * mesh does not partition space (a warning says so when it is prepared); the walk treats
   * these faces as boundary and checks after each exit whether the ray is still inside other
   * cells (counted as recovered rays). Cells folded out of the mesh's hull can still lose
   * parts of a few rays (docs/STABILITY.md, R9). 0 for a valid mesh.
   */
  vtkIdType GetNumberOfUnmatchedFaces();

  /**
   * WARNING: INTERNAL METHOD - NOT INTENDED FOR GENERAL USE
   * Render the volume into the renderer.
   */
  void Render(vtkRenderer* ren, vtkVolume* vol) override;

  /**
   * WARNING: INTERNAL METHOD - NOT INTENDED FOR GENERAL USE
   */
  void ReleaseGraphicsResources(vtkWindow*) override;

protected:
  vtkTetraRayCastMapper();
  ~vtkTetraRayCastMapper() override;

  double EarlyRayTerminationThreshold = 0.99;
  int IntegrationMode = STIFF_AWARE;
  int OpacityConvention = EXPONENTIAL;
  bool SmoothGradients = true;
  double ImageSampleDistance = 1.0;
  double ImageRefinementTolerance = 0.0;
  double InteractiveImageRefinementTolerance = 16.0 / 255.0;
  double InteractiveUpdateRate = 1.0;
  bool LastRenderWasInteractive = false;
  double GradientOpacitySpacing = 1.0;
  double GradientOpacityScalarRange[2] = { 0.0, 0.0 };
  bool IntermixIntersectingGeometry = true;
  bool SkipEmptySpace = true;

  vtkIdType NumberOfRays = 0;
  vtkIdType NumberOfRaysHit = 0;
  vtkIdType NumberOfCellSteps = 0;
  vtkIdType NumberOfEntries = 0;
  vtkIdType NumberOfTerminatedRays = 0;
  vtkIdType NumberOfRecoveredRays = 0;
  vtkIdType NumberOfLostRays = 0;
  vtkIdType NumberOfStepLimitRays = 0;
  vtkIdType NumberOfInterpolatedPixels = 0;
  double PreprocessingTime = 0.0;
  vtkIdType PreprocessedMemory = 0;
  bool LastRenderSkippedEmptySpace = false;
  vtkIdType NumberOfVisibleTetrahedra = 0;

private:
  vtkTetraRayCastMapper(const vtkTetraRayCastMapper&) = delete;
  void operator=(const vtkTetraRayCastMapper&) = delete;

  struct Internals;
  std::unique_ptr<Internals> Internal;
};

#endif
