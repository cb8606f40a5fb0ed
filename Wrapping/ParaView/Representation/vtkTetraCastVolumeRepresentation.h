// SPDX-License-Identifier: BSD-3-Clause
/**
 * @class   vtkTetraCastVolumeRepresentation
 * @brief   ParaView representation "TetraCast Volume": ray casting of tetrahedral grids
 *
 * vtkTetraCastVolumeRepresentation renders a dataset in ParaView's render view with
 * vtkTetraRayCastMapper (Lürig, Grosso, Ertl, "Implicit Adaptive Volume Ray-Casting",
 * sections 2-3). ParaView's list of unstructured volume mappers is fixed in
 * vtkSIUnstructuredGridVolumeRepresentationProxy, so the plugin adds this representation as a
 * new representation type of UnstructuredGridRepresentation and UniformGridRepresentation
 * (server-manager XML extensions, as ParaView's NVIDIA IndeX plugin does).
 *
 * - Unstructured grids (and composite datasets of them) pass through ParaView's
 *   vtkVolumeRepresentationPreprocessor (block selection, tetrahedralization), exactly as for
 *   ParaView's own "Volume" representation.
 * - Image data is reduced first with vtkAdaptiveTetrahedralReduction (section 1 of the paper)
 *   to about TargetNumberOfTetrahedra cells. The reduction is cached: it runs again only when the
 *   input image, the rendered array or a reduction setting changes, not for camera,
 *   transfer-function or render-setting changes. In parallel each rank reduces its own piece,
 *   with a target proportional to the piece's share of the whole extent.
 *
 * The colour array (one component; a cell array is rendered constant per cell on unstructured
 * grids and reduced as samples at the cell centres on images) is the scalar field; without one,
 * the active point scalars are used. Colour and opacity come from ParaView's transfer functions; the
 * settings below are forwarded to the mapper or to the vtkVolumeProperty.
 *
 * Parallel rendering: every rank ray casts its piece into its own framebuffer and ParaView
 * composites the images in visibility order (the representation asks for ordered compositing).
 * Reduced image pieces are boxes: their bounds are handed to the view as the partition
 * (USE_BOUNDS_FOR_REDISTRIBUTION), so no data moves and the order is exact. Unstructured input is
 * redistributed by the view into load-balanced kd-tree regions, boundary cells assigned to one
 * region (as for ParaView's own unstructured volume representation), unless UseDataPartitions
 * is set.
 *
 * @sa
 * vtkTetraRayCastMapper vtkAdaptiveTetrahedralReduction vtkAdaptiveVolumeMapper
 * vtkUnstructuredGridVolumeRepresentation
 */
#ifndef vtkTetraCastVolumeRepresentation_h
#define vtkTetraCastVolumeRepresentation_h

#include "TetraCastParaViewRepresentationModule.h" // for export macro
#include "vtkVolumeRepresentation.h"

#include <memory> // for std::unique_ptr

class vtkAdaptiveTetrahedralReduction;
class vtkTetraRayCastMapper;

class TETRACASTPARAVIEWREPRESENTATION_EXPORT vtkTetraCastVolumeRepresentation
  : public vtkVolumeRepresentation
{
public:
  static vtkTetraCastVolumeRepresentation* New();
  vtkTypeMacro(vtkTetraCastVolumeRepresentation, vtkVolumeRepresentation);
  void PrintSelf(ostream& os, vtkIndent indent) override;

  int ProcessViewRequest(vtkInformationRequestKey* request_type, vtkInformation* inInfo,
    vtkInformation* outInfo) override;

  ///@{
  /**
   * Forwarded to vtkTetraRayCastMapper: early ray termination threshold, integration mode
   * (0 trapezoid, 1 stiff-aware, 2 reference), opacity convention (0 exponential, 1 linear),
   * smooth vertex gradients, image sample distance, adaptive image refinement tolerance (0:
   * one ray per pixel), blend mode (0 composite, 1 maximum intensity, 5 iso-surface),
   * empty-space skipping.
   */
  void SetEarlyRayTerminationThreshold(double value);
  void SetIntegrationMode(int mode);
  void SetSkipEmptySpace(bool skip);
  void SetOpacityConvention(int convention);
  void SetSmoothGradients(bool smooth);
  void SetImageSampleDistance(double distance);
  void SetImageRefinementTolerance(double tolerance);
  void SetBlendMode(int mode);
  ///@}

  ///@{
  /**
   * Forwarded to the vtkVolumeProperty: shading and its coefficients, and the iso-values used
   * by the iso-surface blend mode.
   */
  void SetShade(bool shade);
  void SetAmbient(double value);
  void SetDiffuse(double value);
  void SetSpecular(double value);
  void SetSpecularPower(double value);
  void SetNumberOfIsosurfaces(int number);
  void SetIsosurfaceValue(int index, double value);
  ///@}

  ///@{
  /**
   * Image-data input: settings of the adaptive reduction (see vtkAdaptiveTetrahedralReduction).
   * The target applies to the whole image; default 200000. Changing one re-runs the reduction.
   */
  void SetTargetNumberOfTetrahedra(vtkIdType target);
  vtkGetMacro(TargetNumberOfTetrahedra, vtkIdType);
  void SetTargetRelativeError(double error);
  void SetMaximumLevel(int level);
  void SetFitMethod(int method);
  ///@}

  ///@{
  /**
   * Forwarded to vtkVolumeRepresentationPreprocessor: which blocks of a composite dataset are
   * rendered.
   */
  void SetActiveAssembly(const char* name);
  void AddBlockSelector(const char* selector);
  void RemoveAllBlockSelectors();
  ///@}

  ///@{
  /**
   * Unstructured input in parallel: keep the pipeline's partitioning (true) instead of letting
   * the view redistribute the data into sortable regions (false, default). Only correct when the
   * pieces are already convex and non-overlapping.
   */
  void SetUseDataPartitions(bool use);
  vtkGetMacro(UseDataPartitions, bool);
  ///@}

  /**
   * Number of times the adaptive reduction actually ran on this rank.
   */
  int GetNumberOfReductions();

  /**
   * The internal mapper and reduction.
   */
  vtkTetraRayCastMapper* GetTetraMapper();
  vtkAdaptiveTetrahedralReduction* GetReduction();

protected:
  vtkTetraCastVolumeRepresentation();
  ~vtkTetraCastVolumeRepresentation() override;

  int FillInputPortInformation(int port, vtkInformation* info) override;
  int RequestData(vtkInformation*, vtkInformationVector**, vtkInformationVector*) override;
  bool AddToView(vtkView* view) override;
  bool RemoveFromView(vtkView* view) override;

  /**
   * Scalar selection of the mapper and the LOD mapper, before each render.
   */
  void UpdateMapperParameters();

  vtkIdType TargetNumberOfTetrahedra = 200000;
  bool UseDataPartitions = false;

private:
  vtkTetraCastVolumeRepresentation(const vtkTetraCastVolumeRepresentation&) = delete;
  void operator=(const vtkTetraCastVolumeRepresentation&) = delete;

  struct Internals;
  std::unique_ptr<Internals> Internal;
};

#endif
