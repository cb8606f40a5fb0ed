// SPDX-License-Identifier: BSD-3-Clause
/**
 * @class   vtkAdaptiveVolumeMapper
 * @brief   volume mapper for image data: adaptive tetrahedral reduction, then ray casting
 *
 * vtkAdaptiveVolumeMapper is the image-data front end of Lürig, Grosso, Ertl, "Implicit
 * Adaptive Volume Ray-Casting": it takes a vtkImageData like vtkSmartVolumeMapper does, reduces
 * it to an adaptively refined tetrahedral grid, the L2-best linear fit of the voxels (section 1,
 * vtkAdaptiveTetrahedralReduction), and ray casts that grid from cell face to cell face
 * (sections 2-3, vtkTetraRayCastMapper). It is a drop-in replacement in VTK scripts:
 *
 * @code
 * vtkNew<vtkAdaptiveVolumeMapper> mapper; // instead of vtkSmartVolumeMapper
 * mapper->SetInputConnection(reader->GetOutputPort());
 * mapper->SetTargetNumberOfTetrahedra(200000);
 * volume->SetMapper(mapper);
 * @endcode
 *
 * The reduction is cached: it runs again only when the input image, the selected scalars or one
 * of the reduction settings change (the usual VTK pipeline rule, see GetNumberOfReductions()),
 * never for a camera, transfer-function or render-setting change. The scalars are chosen as for
 * every VTK volume mapper (SetScalarMode..., SelectScalarArray), with one component; cell
 * scalars are reduced as samples at the cell centres (see vtkAdaptiveTetrahedralReduction). The blend mode (composite, maximum intensity, iso-surface with the values of
 * vtkVolumeProperty::GetIsoSurfaceValues()) and the render settings below are forwarded to the
 * internal vtkTetraRayCastMapper at each render; GetReduction() and GetTetraMapper() give the
 * internal objects for everything else (e.g. render statistics). A gradient opacity function
 * is measured per mean voxel spacing of the image, as VTK's image mappers measure it
 * (vtkTetraRayCastMapper::SetGradientOpacitySpacing is set from the input at every update,
 * replacing a value set through GetTetraMapper()), and so is its clamp at a quarter of the
 * image's scalar range (SetGradientOpacityScalarRange).
 *
 * @warning
 * Clipping planes are forwarded to the internal mapper, which cuts every ray exactly. Cropping
 * (SetCropping) is supported for the region flags VTK_CROP_SUBVOLUME (the default): the
 * box of SetCroppingRegionPlanes (data coordinates) is rendered, as six more planes. Other
 * region flags (other unions of the 27 regions) are not supported and render the whole volume
 * (a warning says so). Minimum/average/additive blending is not supported (an error is
 * reported). An empty image, or one with fewer than two samples along an axis, renders
 * nothing and reports an error.
 *
 * @sa
 * vtkAdaptiveTetrahedralReduction vtkTetraRayCastMapper vtkSmartVolumeMapper
 */
#ifndef vtkAdaptiveVolumeMapper_h
#define vtkAdaptiveVolumeMapper_h

#include "TetraCastRenderingModule.h" // for export macro
#include "vtkVolumeMapper.h"

#include <memory> // for std::unique_ptr

class vtkAdaptiveTetrahedralReduction;
class vtkCamera;
class vtkImageData;
class vtkTetraRayCastMapper;

class TETRACASTRENDERING_EXPORT vtkAdaptiveVolumeMapper : public vtkVolumeMapper
{
public:
  static vtkAdaptiveVolumeMapper* New();
  vtkTypeMacro(vtkAdaptiveVolumeMapper, vtkVolumeMapper);
  void PrintSelf(ostream& os, vtkIndent indent) override;

  /// Same value as vtkVolumeMapper::ISOSURFACE_BLEND.
  static constexpr int ISOSURFACE_BLEND = 5;
  void SetBlendModeToIsoSurface() { this->SetBlendMode(ISOSURFACE_BLEND); }

  ///@{
  /**
   * Reduction settings, forwarded to vtkAdaptiveTetrahedralReduction (see there): the
   * target number of tetrahedra (0: none; default 200000), the target RMS error relative to
   * the data range (0: none; default 0), the maximum bisection level (default 30), the fit
   * (0 least squares, 1 sampling; default 0) and the meshing strategy (0 bisection, 1 TetGen;
   * default 0). Changing one re-runs the reduction at the next render.
   */
  vtkSetClampMacro(TargetNumberOfTetrahedra, vtkIdType, 0, VTK_ID_MAX);
  vtkGetMacro(TargetNumberOfTetrahedra, vtkIdType);
  vtkSetClampMacro(TargetRelativeError, double, 0.0, 1.0);
  vtkGetMacro(TargetRelativeError, double);
  vtkSetClampMacro(MaximumLevel, int, 0, 60);
  vtkGetMacro(MaximumLevel, int);
  vtkSetClampMacro(FitMethod, int, 0, 1);
  vtkGetMacro(FitMethod, int);
  vtkSetClampMacro(MeshingStrategy, int, 0, 1);
  vtkGetMacro(MeshingStrategy, int);
  ///@}

  ///@{
  /**
   * Leave out tetrahedra where the data lies outside KeepRange everywhere (forwarded to the
   * reduction; the mesh is then possibly non-convex, which the ray caster handles). Default off,
   * KeepRange [1, VTK_DOUBLE_MAX].
   */
  vtkSetMacro(OmitEmptyCells, bool);
  vtkGetMacro(OmitEmptyCells, bool);
  vtkBooleanMacro(OmitEmptyCells, bool);
  vtkSetVector2Macro(KeepRange, double);
  vtkGetVector2Macro(KeepRange, double);
  ///@}

  ///@{
  /**
   * Render settings, forwarded to vtkTetraRayCastMapper (see there for their meaning): early
   * ray termination threshold in [0, 1] (default 0.99), integration mode (0 trapezoid,
   * 1 stiff-aware, 2 reference; default 1), opacity convention (0 exponential as VTK's image
   * mappers, 1 linear; default 0), smooth vertex gradients (default true), image sample
   * distance in pixels (default 1), empty-space skipping (default true).
   */
  vtkSetClampMacro(EarlyRayTerminationThreshold, double, 0.0, 1.0);
  vtkGetMacro(EarlyRayTerminationThreshold, double);
  vtkSetClampMacro(IntegrationMode, int, 0, 2);
  vtkGetMacro(IntegrationMode, int);
  vtkSetClampMacro(OpacityConvention, int, 0, 1);
  vtkGetMacro(OpacityConvention, int);
  vtkSetMacro(SmoothGradients, bool);
  vtkGetMacro(SmoothGradients, bool);
  vtkBooleanMacro(SmoothGradients, bool);
  vtkSetClampMacro(ImageSampleDistance, double, 0.1, 32.0);
  vtkGetMacro(ImageSampleDistance, double);
  vtkSetMacro(SkipEmptySpace, bool);
  vtkGetMacro(SkipEmptySpace, bool);
  vtkBooleanMacro(SkipEmptySpace, bool);
  ///@}

  /**
   * Bring the reduced grid up to date (reducing only if needed) without rendering. Returns
   * false, with an error, when the input cannot be reduced (none, empty, no suitable scalars).
   */
  bool UpdateReduction();

  /**
   * Number of times the reduction has actually run (its output was regenerated); a render that
   * reuses the cached grid leaves it unchanged.
   */
  vtkGetMacro(NumberOfReductions, int);

  /**
   * Render without any window, as vtkTetraRayCastMapper::RenderToImage() does (float RGBA,
   * premultiplied, transparent background). @a volume supplies property and matrix.
   */
  bool RenderToImage(vtkCamera* camera, vtkVolume* volume, int width, int height,
    vtkImageData* output);

  /**
   * The internal reduction filter and ray-cast mapper (owned by this mapper). Settings made
   * directly on them that this class also forwards are overwritten at the next render.
   */
  vtkAdaptiveTetrahedralReduction* GetReduction();
  vtkTetraRayCastMapper* GetTetraMapper();

  /**
   * WARNING: INTERNAL METHOD - NOT INTENDED FOR GENERAL USE
   * Reduce if needed, then render the volume into the renderer.
   */
  void Render(vtkRenderer* ren, vtkVolume* vol) override;

  /**
   * WARNING: INTERNAL METHOD - NOT INTENDED FOR GENERAL USE
   */
  void ReleaseGraphicsResources(vtkWindow*) override;

protected:
  vtkAdaptiveVolumeMapper();
  ~vtkAdaptiveVolumeMapper() override;

  vtkIdType TargetNumberOfTetrahedra = 200000;
  double TargetRelativeError = 0.0;
  int MaximumLevel = 30;
  int FitMethod = 0;
  int MeshingStrategy = 0;
  bool OmitEmptyCells = false;
  double KeepRange[2] = { 1.0, VTK_DOUBLE_MAX };

  double EarlyRayTerminationThreshold = 0.99;
  int IntegrationMode = 1;
  bool SkipEmptySpace = true;
  int OpacityConvention = 0;
  bool SmoothGradients = true;
  double ImageSampleDistance = 1.0;

  int NumberOfReductions = 0;

private:
  vtkAdaptiveVolumeMapper(const vtkAdaptiveVolumeMapper&) = delete;
  void operator=(const vtkAdaptiveVolumeMapper&) = delete;

  struct Internals;
  std::unique_ptr<Internals> Internal;

  // Hands this mapper's clipping planes, and its cropping box as six more planes, to the
  // internal mapper.
  void ForwardPlanes(vtkVolume* vol);
};

#endif
