// SPDX-License-Identifier: BSD-3-Clause
#include "vtkTetraCastVolumeRepresentation.h"

#include "vtkAdaptiveTetrahedralReduction.h"
#include "vtkAlgorithmOutput.h"
#include "vtkColorTransferFunction.h"
#include "vtkContourValues.h"
#include "vtkDataArray.h"
#include "vtkDataObject.h"
#include "vtkDataSetAttributes.h"
#include "vtkCellData.h"
#include "vtkImageData.h"
#include "vtkInformation.h"
#include "vtkInformationVector.h"
#include "vtkMath.h"
#include "vtkMatrix4x4.h"
#include "vtkNew.h"
#include "vtkObjectFactory.h"
#include "vtkPVGeometryFilter.h"
#include "vtkPVLODVolume.h"
#include "vtkPVRenderView.h"
#include "vtkPointData.h"
#include "vtkPolyDataMapper.h"
#include "vtkRenderer.h"
#include "vtkSmartPointer.h"
#include "vtkStreamingDemandDrivenPipeline.h"
#include "vtkTetraRayCastMapper.h"
#include "vtkUnstructuredGrid.h"
#include "vtkVolumeProperty.h"
#include "vtkVolumeRepresentationPreprocessor.h"
#include "vtkWeakPointer.h"

#include <algorithm>
#include <cmath>
#include <string>

struct vtkTetraCastVolumeRepresentation::Internals
{
  vtkNew<vtkTetraRayCastMapper> Mapper;
  vtkNew<vtkVolumeRepresentationPreprocessor> Preprocessor;
  vtkNew<vtkAdaptiveTetrahedralReduction> Reduction;
  vtkNew<vtkPVGeometryFilter> LODGeometryFilter;
  vtkNew<vtkPolyDataMapper> LODMapper;

  // What this rank renders: the preprocessed grid, the reduced image piece, or an empty grid.
  vtkSmartPointer<vtkDataSet> Rendered;
  bool ImagePath = false;

  // The image handed to the reduction: a shallow copy renewed only when the input changed, so
  // that re-executions of the representation (for any property change) reuse the reduction.
  vtkNew<vtkImageData> ImageCopy;
  vtkWeakPointer<vtkImageData> ImageSource;
  vtkMTimeType ImageSourceTime = 0;
  bool ArraySelected = false;
  std::string ArrayName; // empty: the active point scalars
  bool ArrayIsCell = false;
  int NumberOfReductions = 0;

  vtkDataSet* ReduceImage(vtkTetraCastVolumeRepresentation* self, vtkImageData* image,
    vtkInformation* inInfo, const char* arrayName, bool isCell);
};

namespace
{
// The rendered array chosen with ColorArrayName, or null for the active point scalars; @a isCell
// tells that a cell array was chosen (rendered constant per cell on unstructured grids, reduced
// as samples at the cell centres on images).
const char* SelectedArray(vtkInformation* info, bool& isCell)
{
  isCell = false;
  if (!info || !info->Has(vtkDataObject::FIELD_NAME()))
  {
    return nullptr;
  }
  const char* name = info->Get(vtkDataObject::FIELD_NAME());
  if (info->Has(vtkDataObject::FIELD_ASSOCIATION()) &&
    info->Get(vtkDataObject::FIELD_ASSOCIATION()) == vtkDataObject::FIELD_ASSOCIATION_CELLS)
  {
    isCell = true;
  }
  return (name && *name) ? name : nullptr;
}

// Number of voxels (cells) of an extent.
double ExtentCells(const int ext[6])
{
  double n = 1.0;
  for (int a = 0; a < 3; ++a)
  {
    n *= std::max(1, ext[2 * a + 1] - ext[2 * a]);
  }
  return n;
}
} // namespace

//------------------------------------------------------------------------------
vtkDataSet* vtkTetraCastVolumeRepresentation::Internals::ReduceImage(
  vtkTetraCastVolumeRepresentation* self, vtkImageData* image, vtkInformation* inInfo,
  const char* arrayName, bool isCell)
{
  int dims[3];
  image->GetDimensions(dims);
  if (image->GetNumberOfPoints() == 0)
  {
    return nullptr; // an empty piece: nothing to render on this rank
  }
  if (dims[0] < 2 || dims[1] < 2 || dims[2] < 2)
  {
    vtkErrorWithObjectMacro(self, "TetraCast Volume needs a 3-D image (at least two samples "
                                  "along every axis); this one is "
        << dims[0] << " x " << dims[1] << " x " << dims[2] << ".");
    return nullptr;
  }
  vtkDataSetAttributes* attributes = isCell
    ? static_cast<vtkDataSetAttributes*>(image->GetCellData())
    : static_cast<vtkDataSetAttributes*>(image->GetPointData());
  vtkDataArray* scalars = arrayName ? attributes->GetArray(arrayName) : attributes->GetScalars();
  if (!scalars || scalars->GetNumberOfComponents() != 1)
  {
    vtkErrorWithObjectMacro(self, "TetraCast Volume renders a one-component "
        << (isCell ? "cell" : "point") << " array; "
        << (arrayName ? arrayName : "the active scalars")
        << (scalars ? " has several components." : " is missing."));
    return nullptr;
  }

  if (this->ImageSource != image || image->GetMTime() > this->ImageSourceTime)
  {
    this->ImageCopy->ShallowCopy(image);
    this->ImageSource = image;
    this->ImageSourceTime = image->GetMTime();
  }
  vtkAdaptiveTetrahedralReduction* red = this->Reduction;
  if (red->GetNumberOfInputConnections(0) != 1 || red->GetInputDataObject(0, 0) != this->ImageCopy)
  {
    red->SetInputData(this->ImageCopy);
  }
  const std::string name = arrayName ? arrayName : "";
  if (!this->ArraySelected || this->ArrayName != name || this->ArrayIsCell != isCell)
  {
    if (name.empty())
    {
      red->SetInputArrayToProcess(
        0, 0, 0, vtkDataObject::FIELD_ASSOCIATION_POINTS, vtkDataSetAttributes::SCALARS);
    }
    else
    {
      // A cell array is reduced as samples at the cell centres (the filter's rule).
      red->SetInputArrayToProcess(0, 0, 0,
        isCell ? vtkDataObject::FIELD_ASSOCIATION_CELLS : vtkDataObject::FIELD_ASSOCIATION_POINTS,
        name.c_str());
    }
    this->ArraySelected = true;
    this->ArrayName = name;
    this->ArrayIsCell = isCell;
  }

  // The target is for the whole image: a piece gets its share, so that the total does not grow
  // with the number of ranks.
  vtkIdType target = self->TargetNumberOfTetrahedra;
  if (target > 0 && inInfo->Has(vtkStreamingDemandDrivenPipeline::WHOLE_EXTENT()))
  {
    int whole[6];
    inInfo->Get(vtkStreamingDemandDrivenPipeline::WHOLE_EXTENT(), whole);
    const double share = ExtentCells(image->GetExtent()) / ExtentCells(whole);
    if (share < 1.0)
    {
      target = std::max<vtkIdType>(1, static_cast<vtkIdType>(std::llround(target * share)));
    }
  }
  red->SetTargetNumberOfTetrahedra(target);

  const vtkMTimeType before = red->GetOutput()->GetMTime();
  red->Update();
  if (red->GetOutput()->GetMTime() != before)
  {
    ++this->NumberOfReductions;
  }
  return red->GetOutput();
}

// Here is the VTK class proper.
vtkStandardNewMacro(vtkTetraCastVolumeRepresentation);

//------------------------------------------------------------------------------
vtkTetraCastVolumeRepresentation::vtkTetraCastVolumeRepresentation()
  : Internal(new Internals)
{
  this->Internal->Preprocessor->SetTetrahedraOnly(1);
  this->Internal->LODGeometryFilter->SetUseOutline(0);
  this->Actor->SetMapper(this->Internal->Mapper);
  this->Actor->SetLODMapper(this->Internal->LODMapper);
}

//------------------------------------------------------------------------------
vtkTetraCastVolumeRepresentation::~vtkTetraCastVolumeRepresentation() = default;

//------------------------------------------------------------------------------
vtkTetraRayCastMapper* vtkTetraCastVolumeRepresentation::GetTetraMapper()
{
  return this->Internal->Mapper;
}

//------------------------------------------------------------------------------
vtkAdaptiveTetrahedralReduction* vtkTetraCastVolumeRepresentation::GetReduction()
{
  return this->Internal->Reduction;
}

//------------------------------------------------------------------------------
int vtkTetraCastVolumeRepresentation::GetNumberOfReductions()
{
  return this->Internal->NumberOfReductions;
}

//------------------------------------------------------------------------------
int vtkTetraCastVolumeRepresentation::FillInputPortInformation(int, vtkInformation* info)
{
  info->Set(vtkAlgorithm::INPUT_REQUIRED_DATA_TYPE(), "vtkUnstructuredGridBase");
  info->Append(vtkAlgorithm::INPUT_REQUIRED_DATA_TYPE(), "vtkImageData");
  info->Append(vtkAlgorithm::INPUT_REQUIRED_DATA_TYPE(), "vtkCompositeDataSet");
  info->Set(vtkAlgorithm::INPUT_IS_OPTIONAL(), 1);
  return 1;
}

//------------------------------------------------------------------------------
int vtkTetraCastVolumeRepresentation::RequestData(
  vtkInformation* request, vtkInformationVector** inputVector, vtkInformationVector* outputVector)
{
  Internals& in = *this->Internal;
  vtkMath::UninitializeBounds(this->DataBounds);
  in.Rendered = nullptr;
  in.ImagePath = false;

  if (inputVector[0]->GetNumberOfInformationObjects() == 1)
  {
    vtkInformation* inInfo = inputVector[0]->GetInformationObject(0);
    bool isCell = false;
    const char* arrayName = SelectedArray(this->GetInputArrayInformation(0), isCell);
    if (auto* image = vtkImageData::SafeDownCast(vtkDataObject::GetData(inInfo)))
    {
      // The partition for ordered compositing is the image piece's box, also where the
      // reduction fails or the piece is empty.
      in.ImagePath = true;
      if (image->GetNumberOfPoints() > 0)
      {
        image->GetBounds(this->DataBounds);
      }
      in.Rendered = in.ReduceImage(this, image, inInfo, arrayName, isCell);
    }
    else
    {
      in.Preprocessor->SetInputConnection(this->GetInternalOutputPort());
      in.Preprocessor->Update();
      in.Rendered = vtkDataSet::SafeDownCast(in.Preprocessor->GetOutputDataObject(0));
      if (in.Rendered && in.Rendered->GetNumberOfPoints() > 0)
      {
        in.Rendered->GetBounds(this->DataBounds);
      }
    }
  }
  if (!in.Rendered)
  {
    // No data on this process (client, render server, or a failed/empty piece).
    in.Rendered = vtkSmartPointer<vtkUnstructuredGrid>::New();
  }
  return this->Superclass::RequestData(request, inputVector, outputVector);
}

//------------------------------------------------------------------------------
int vtkTetraCastVolumeRepresentation::ProcessViewRequest(
  vtkInformationRequestKey* request_type, vtkInformation* inInfo, vtkInformation* outInfo)
{
  if (!this->Superclass::ProcessViewRequest(request_type, inInfo, outInfo))
  {
    return 0;
  }
  Internals& in = *this->Internal;
  if (request_type == vtkPVView::REQUEST_UPDATE())
  {
    outInfo->Set(vtkPVRenderView::NEED_ORDERED_COMPOSITING(), 1);
    vtkPVRenderView::SetPiece(inInfo, this, in.Rendered);
    if (in.ImagePath || this->UseDataPartitions)
    {
      // Image pieces (reduced inside their box) are convex and do not overlap: their bounds are
      // the partition, and nothing needs to move.
      vtkPVRenderView::SetOrderedCompositingConfiguration(
        inInfo, this, vtkPVRenderView::USE_BOUNDS_FOR_REDISTRIBUTION);
    }
    else
    {
      vtkPVRenderView::SetOrderedCompositingConfiguration(inInfo, this,
        vtkPVRenderView::DATA_IS_REDISTRIBUTABLE | vtkPVRenderView::USE_DATA_FOR_LOAD_BALANCING);
      vtkPVRenderView::SetRedistributionModeToUniquelyAssignBoundaryCells(inInfo, this);
    }
    vtkPVRenderView::SetRequiresDistributedRendering(inInfo, this, true);
    vtkNew<vtkMatrix4x4> matrix;
    this->Actor->GetMatrix(matrix);
    vtkPVRenderView::SetGeometryBounds(inInfo, this, this->DataBounds, matrix);
    this->Actor->SetMapper(nullptr);
  }
  else if (request_type == vtkPVView::REQUEST_UPDATE_LOD())
  {
    in.LODGeometryFilter->SetInputData(vtkPVView::GetPiece(inInfo, this));
    in.LODGeometryFilter->SetUseOutline(
      inInfo->Has(vtkPVRenderView::USE_OUTLINE_FOR_LOD()) ? 1 : 0);
    in.LODGeometryFilter->Update();
    vtkPVRenderView::SetPieceLOD(inInfo, this, in.LODGeometryFilter->GetOutputDataObject(0));
  }
  else if (request_type == vtkPVView::REQUEST_RENDER())
  {
    this->Actor->SetEnableLOD(inInfo->Has(vtkPVRenderView::USE_LOD()) ? 1 : 0);
    vtkAlgorithmOutput* producerPort = vtkPVRenderView::GetPieceProducer(inInfo, this);
    vtkAlgorithmOutput* producerPortLOD = vtkPVRenderView::GetPieceProducerLOD(inInfo, this);
    vtkDataSet* piece = producerPort
      ? vtkDataSet::SafeDownCast(producerPort->GetProducer()->GetOutputDataObject(0))
      : nullptr;
    if (piece && piece->GetNumberOfCells() > 0)
    {
      in.Mapper->SetInputConnection(producerPort);
      this->UpdateMapperParameters();
      this->Actor->SetMapper(in.Mapper);
    }
    else
    {
      // Nothing on this rank: its framebuffer stays empty and only takes part in compositing.
      this->Actor->SetMapper(nullptr);
    }
    in.LODMapper->SetInputConnection(producerPortLOD);
  }
  return 1;
}

//------------------------------------------------------------------------------
void vtkTetraCastVolumeRepresentation::UpdateMapperParameters()
{
  Internals& in = *this->Internal;
  bool isCell = false;
  const char* name = SelectedArray(this->GetInputArrayInformation(0), isCell);
  // Both paths keep the array's name: the reduction names its output scalars after the input,
  // as point data also when it reduced a cell array.
  if (name && isCell && !in.ImagePath)
  {
    in.Mapper->SetScalarModeToUseCellFieldData();
    in.Mapper->SelectScalarArray(name);
    in.LODMapper->SetScalarModeToUseCellFieldData();
    in.LODMapper->SelectColorArray(name);
    in.LODMapper->SetScalarVisibility(1);
  }
  else if (name)
  {
    in.Mapper->SetScalarModeToUsePointFieldData();
    in.Mapper->SelectScalarArray(name);
    in.LODMapper->SetScalarModeToUsePointFieldData();
    in.LODMapper->SelectColorArray(name);
    in.LODMapper->SetScalarVisibility(1);
  }
  else
  {
    in.Mapper->SetScalarModeToUsePointData();
    in.LODMapper->SetScalarModeToUsePointData();
    in.LODMapper->SetScalarVisibility(0);
  }
  if (vtkColorTransferFunction* ctf = this->Property->GetRGBTransferFunction(0))
  {
    in.LODMapper->SetLookupTable(ctf);
    in.LODMapper->UseLookupTableScalarRangeOn();
  }
  this->Property->SetIndependentComponents(true);
}

//------------------------------------------------------------------------------
bool vtkTetraCastVolumeRepresentation::AddToView(vtkView* view)
{
  if (auto* rview = vtkPVRenderView::SafeDownCast(view))
  {
    rview->GetRenderer()->AddActor(this->Actor);
    return this->Superclass::AddToView(view);
  }
  return false;
}

//------------------------------------------------------------------------------
bool vtkTetraCastVolumeRepresentation::RemoveFromView(vtkView* view)
{
  if (auto* rview = vtkPVRenderView::SafeDownCast(view))
  {
    rview->GetRenderer()->RemoveActor(this->Actor);
    return this->Superclass::RemoveFromView(view);
  }
  return false;
}

//------------------------------------------------------------------------------
// Forwarded to the mapper.
void vtkTetraCastVolumeRepresentation::SetEarlyRayTerminationThreshold(double value)
{
  this->Internal->Mapper->SetEarlyRayTerminationThreshold(value);
}

void vtkTetraCastVolumeRepresentation::SetIntegrationMode(int mode)
{
  this->Internal->Mapper->SetIntegrationMode(mode);
}

void vtkTetraCastVolumeRepresentation::SetSkipEmptySpace(bool skip)
{
  this->Internal->Mapper->SetSkipEmptySpace(skip);
}

void vtkTetraCastVolumeRepresentation::SetOpacityConvention(int convention)
{
  this->Internal->Mapper->SetOpacityConvention(convention);
}

void vtkTetraCastVolumeRepresentation::SetSmoothGradients(bool smooth)
{
  this->Internal->Mapper->SetSmoothGradients(smooth);
}

void vtkTetraCastVolumeRepresentation::SetImageSampleDistance(double distance)
{
  this->Internal->Mapper->SetImageSampleDistance(distance);
}

void vtkTetraCastVolumeRepresentation::SetImageRefinementTolerance(double tolerance)
{
  this->Internal->Mapper->SetImageRefinementTolerance(tolerance);
}

void vtkTetraCastVolumeRepresentation::SetBlendMode(int mode)
{
  this->Internal->Mapper->SetBlendMode(mode);
}

//------------------------------------------------------------------------------
// Forwarded to the volume property.
void vtkTetraCastVolumeRepresentation::SetShade(bool shade)
{
  this->Property->SetShade(shade);
}

void vtkTetraCastVolumeRepresentation::SetAmbient(double value)
{
  this->Property->SetAmbient(value);
}

void vtkTetraCastVolumeRepresentation::SetDiffuse(double value)
{
  this->Property->SetDiffuse(value);
}

void vtkTetraCastVolumeRepresentation::SetSpecular(double value)
{
  this->Property->SetSpecular(value);
}

void vtkTetraCastVolumeRepresentation::SetSpecularPower(double value)
{
  this->Property->SetSpecularPower(value);
}

void vtkTetraCastVolumeRepresentation::SetNumberOfIsosurfaces(int number)
{
  this->Property->GetIsoSurfaceValues()->SetNumberOfContours(number);
}

void vtkTetraCastVolumeRepresentation::SetIsosurfaceValue(int index, double value)
{
  this->Property->GetIsoSurfaceValues()->SetValue(index, value);
}

//------------------------------------------------------------------------------
// Reduction settings: a change re-executes the representation, which re-runs the reduction.
void vtkTetraCastVolumeRepresentation::SetTargetNumberOfTetrahedra(vtkIdType target)
{
  target = std::max<vtkIdType>(0, target);
  if (this->TargetNumberOfTetrahedra != target)
  {
    this->TargetNumberOfTetrahedra = target;
    this->MarkModified();
  }
}

void vtkTetraCastVolumeRepresentation::SetTargetRelativeError(double error)
{
  const vtkMTimeType before = this->Internal->Reduction->GetMTime();
  this->Internal->Reduction->SetTargetRelativeError(error);
  if (this->Internal->Reduction->GetMTime() != before)
  {
    this->MarkModified();
  }
}

void vtkTetraCastVolumeRepresentation::SetMaximumLevel(int level)
{
  const vtkMTimeType before = this->Internal->Reduction->GetMTime();
  this->Internal->Reduction->SetMaximumLevel(level);
  if (this->Internal->Reduction->GetMTime() != before)
  {
    this->MarkModified();
  }
}

void vtkTetraCastVolumeRepresentation::SetFitMethod(int method)
{
  const vtkMTimeType before = this->Internal->Reduction->GetMTime();
  this->Internal->Reduction->SetFitMethod(method);
  if (this->Internal->Reduction->GetMTime() != before)
  {
    this->MarkModified();
  }
}

//------------------------------------------------------------------------------
// Forwarded to the preprocessor.
void vtkTetraCastVolumeRepresentation::SetActiveAssembly(const char* name)
{
  this->Internal->Preprocessor->SetAssemblyName(name);
  this->MarkModified();
}

void vtkTetraCastVolumeRepresentation::AddBlockSelector(const char* selector)
{
  this->Internal->Preprocessor->AddSelector(selector);
  this->MarkModified();
}

void vtkTetraCastVolumeRepresentation::RemoveAllBlockSelectors()
{
  this->Internal->Preprocessor->ClearSelectors();
  this->MarkModified();
}

void vtkTetraCastVolumeRepresentation::SetUseDataPartitions(bool use)
{
  if (this->UseDataPartitions != use)
  {
    this->UseDataPartitions = use;
    this->MarkModified();
  }
}

//------------------------------------------------------------------------------
void vtkTetraCastVolumeRepresentation::PrintSelf(ostream& os, vtkIndent indent)
{
  this->Superclass::PrintSelf(os, indent);
  os << indent << "TargetNumberOfTetrahedra: " << this->TargetNumberOfTetrahedra << "\n";
  os << indent << "UseDataPartitions: " << this->UseDataPartitions << "\n";
  os << indent << "NumberOfReductions: " << this->Internal->NumberOfReductions << "\n";
  os << indent << "TetraMapper:\n";
  this->Internal->Mapper->PrintSelf(os, indent.GetNextIndent());
}
