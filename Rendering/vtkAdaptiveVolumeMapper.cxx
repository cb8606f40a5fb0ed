// SPDX-License-Identifier: BSD-3-Clause
#include "vtkAdaptiveVolumeMapper.h"

#include "vtkAdaptiveTetrahedralReduction.h"
#include "vtkAlgorithmOutput.h"
#include "vtkCellData.h"
#include "vtkDataArray.h"
#include "vtkDataObject.h"
#include "vtkDataSetAttributes.h"
#include "vtkImageData.h"
#include "vtkMatrix4x4.h"
#include "vtkNew.h"
#include "vtkObjectFactory.h"
#include "vtkPlane.h"
#include "vtkPlaneCollection.h"
#include "vtkPointData.h"
#include "vtkRenderer.h"
#include "vtkTetraRayCastMapper.h"
#include "vtkUnstructuredGrid.h"
#include "vtkVolume.h"

#include <cmath>
#include <string>

struct vtkAdaptiveVolumeMapper::Internals
{
  vtkNew<vtkAdaptiveTetrahedralReduction> Reduction;
  vtkNew<vtkTetraRayCastMapper> Mapper;

  // The scalar selection last handed to the reduction, so that an unchanged selection does not
  // modify the filter (SetInputArrayToProcess always does) and so force a new reduction.
  bool ArraySelected = false;
  std::string ArrayName; // empty: the active point (or cell) scalars
  bool ArrayIsCell = false;
  bool WarnedCropping = false;
  // The planes handed to Mapper at each render: this mapper's clipping planes and the cropping
  // box. The same collection each time, so that the mapper is not modified by every render.
  vtkNew<vtkPlaneCollection> Planes;
};

// Here is the VTK class proper.
vtkStandardNewMacro(vtkAdaptiveVolumeMapper);

//------------------------------------------------------------------------------
vtkAdaptiveVolumeMapper::vtkAdaptiveVolumeMapper()
  : Internal(new Internals)
{
  this->Internal->Mapper->SetInputConnection(this->Internal->Reduction->GetOutputPort());
}

//------------------------------------------------------------------------------
vtkAdaptiveVolumeMapper::~vtkAdaptiveVolumeMapper() = default;

//------------------------------------------------------------------------------
vtkAdaptiveTetrahedralReduction* vtkAdaptiveVolumeMapper::GetReduction()
{
  return this->Internal->Reduction;
}

//------------------------------------------------------------------------------
vtkTetraRayCastMapper* vtkAdaptiveVolumeMapper::GetTetraMapper()
{
  return this->Internal->Mapper;
}

//------------------------------------------------------------------------------
bool vtkAdaptiveVolumeMapper::UpdateReduction()
{
  if (vtkAlgorithm* producer = this->GetInputAlgorithm())
  {
    producer->UpdateInformation();
    producer->Update();
  }
  vtkImageData* image = vtkImageData::SafeDownCast(this->GetInput());
  if (!image)
  {
    vtkErrorMacro("No input: vtkAdaptiveVolumeMapper renders a vtkImageData.");
    return false;
  }
  int dims[3];
  image->GetDimensions(dims);
  if (image->GetNumberOfPoints() == 0)
  {
    vtkErrorMacro("The input image is empty; nothing to reduce or render.");
    return false;
  }
  if (dims[0] < 2 || dims[1] < 2 || dims[2] < 2)
  {
    vtkErrorMacro("The input image is " << dims[0] << " x " << dims[1] << " x " << dims[2]
                                        << "; the reduction needs at least two samples along "
                                           "every axis.");
    return false;
  }

  int cellFlag = 0;
  vtkDataArray* scalars = vtkAbstractMapper::GetScalars(image, this->ScalarMode,
    this->ArrayAccessMode, this->ArrayId, this->ArrayName, cellFlag);
  if (!scalars)
  {
    vtkErrorMacro("The input image has no scalars to render (see SetScalarMode / "
                  "SelectScalarArray).");
    return false;
  }
  if (cellFlag == 2)
  {
    vtkErrorMacro("Field-data scalars are not supported; put them in the point or cell data.");
    return false;
  }
  // Gradient opacity per mean voxel spacing, as VTK's image mappers measure it.
  {
    double sp[3];
    image->GetSpacing(sp);
    const double mean = (std::fabs(sp[0]) + std::fabs(sp[1]) + std::fabs(sp[2])) / 3.0;
    this->Internal->Mapper->SetGradientOpacitySpacing(mean > 0.0 ? mean : 1.0);
  }
  // Cell scalars are reduced as samples at the cell centres (vtkAdaptiveTetrahedralReduction).
  const bool cells = cellFlag == 1;
  if (scalars->GetNumberOfComponents() != 1)
  {
    vtkErrorMacro("The scalars have " << scalars->GetNumberOfComponents()
                                      << " components; one is needed.");
    return false;
  }
  // The gradient opacity's clamp at a quarter of the image's (finite) range, as the image
  // mappers clamp it.
  {
    double range[2];
    scalars->GetFiniteRange(range, 0);
    this->Internal->Mapper->SetGradientOpacityScalarRange(range);
  }
  const char* name = scalars->GetName();
  if ((!name || !*name) &&
    scalars != (cells ? image->GetCellData()->GetScalars() : image->GetPointData()->GetScalars()))
  {
    vtkErrorMacro("The selected " << (cells ? "cell" : "point")
                                  << " array has no name; name it or make it the active scalars.");
    return false;
  }

  Internals& in = *this->Internal;
  vtkAdaptiveTetrahedralReduction* red = in.Reduction;
  if (red->GetNumberOfInputConnections(0) != 1 ||
    red->GetInputConnection(0, 0) != this->GetInputConnection(0, 0))
  {
    red->SetInputConnection(this->GetInputConnection(0, 0));
  }
  const std::string arrayName = name ? name : "";
  if (!in.ArraySelected || in.ArrayName != arrayName || in.ArrayIsCell != cells)
  {
    const int association =
      cells ? vtkDataObject::FIELD_ASSOCIATION_CELLS : vtkDataObject::FIELD_ASSOCIATION_POINTS;
    if (arrayName.empty())
    {
      red->SetInputArrayToProcess(0, 0, 0, association, vtkDataSetAttributes::SCALARS);
    }
    else
    {
      red->SetInputArrayToProcess(0, 0, 0, association, arrayName.c_str());
    }
    in.ArraySelected = true;
    in.ArrayName = arrayName;
    in.ArrayIsCell = cells;
  }
  red->SetTargetNumberOfTetrahedra(this->TargetNumberOfTetrahedra);
  red->SetTargetRelativeError(this->TargetRelativeError);
  red->SetMaximumLevel(this->MaximumLevel);
  red->SetFitMethod(this->FitMethod);
  red->SetMeshingStrategy(this->MeshingStrategy);
  red->SetOmitEmptyCells(this->OmitEmptyCells);
  red->SetKeepRange(this->KeepRange);

  // The pipeline decides whether the reduction runs; a new output time tells that it did.
  const vtkMTimeType before = red->GetOutput()->GetMTime();
  red->Update();
  vtkUnstructuredGrid* grid = red->GetOutput();
  if (grid->GetMTime() != before)
  {
    ++this->NumberOfReductions;
  }
  if (grid->GetNumberOfCells() == 0)
  {
    vtkErrorMacro("The reduction produced no tetrahedra (with OmitEmptyCells, is KeepRange "
                  "outside the data range?).");
    return false;
  }

  // The reduced grid keeps the input array's name; select it the same way.
  vtkTetraRayCastMapper* mapper = in.Mapper;
  if (arrayName.empty())
  {
    mapper->SetScalarModeToUsePointData();
  }
  else
  {
    mapper->SetScalarModeToUsePointFieldData();
    mapper->SelectScalarArray(arrayName.c_str());
  }
  return true;
}

namespace
{
// Copies the settings this mapper forwards; the Set macros leave an unchanged value unmodified.
void ForwardRenderSettings(vtkAdaptiveVolumeMapper* self, vtkTetraRayCastMapper* mapper)
{
  mapper->SetBlendMode(self->GetBlendMode());
  mapper->SetEarlyRayTerminationThreshold(self->GetEarlyRayTerminationThreshold());
  mapper->SetIntegrationMode(self->GetIntegrationMode());
  mapper->SetSkipEmptySpace(self->GetSkipEmptySpace());
  mapper->SetOpacityConvention(self->GetOpacityConvention());
  mapper->SetSmoothGradients(self->GetSmoothGradients());
  mapper->SetImageSampleDistance(self->GetImageSampleDistance());
}
} // namespace

//------------------------------------------------------------------------------
void vtkAdaptiveVolumeMapper::ForwardPlanes(vtkVolume* vol)
{
  vtkPlaneCollection* planes = this->Internal->Planes;
  planes->RemoveAllItems();
  if (this->ClippingPlanes)
  {
    for (int i = 0; i < this->ClippingPlanes->GetNumberOfItems(); ++i)
    {
      planes->AddItem(this->ClippingPlanes->GetItem(i));
    }
  }
  if (this->Cropping && this->CroppingRegionFlags != VTK_CROP_SUBVOLUME)
  {
    if (!this->Internal->WarnedCropping)
    {
      vtkWarningMacro("Cropping is supported for the region flags VTK_CROP_SUBVOLUME only "
                      "(the box of the cropping planes); the whole volume is rendered.");
      this->Internal->WarnedCropping = true;
    }
  }
  else if (this->Cropping && !(std::fabs(vol->GetMatrix()->Determinant()) > 0.0))
  {
    vtkWarningMacro("The volume's matrix is singular: cropping is ignored.");
  }
  else if (this->Cropping)
  {
    // The box xmin <= x <= xmax, ... in data coordinates: the plane h . (x, 1) >= 0 there is
    // (h^T M^-1) . (x_world, 1) >= 0 in world coordinates (M: the volume's matrix), which the
    // internal mapper maps back with M.
    vtkNew<vtkMatrix4x4> inverse;
    vtkMatrix4x4::Invert(vol->GetMatrix(), inverse);
    for (int k = 0; k < 6; ++k)
    {
      const double sign = k % 2 == 0 ? 1.0 : -1.0;
      double h[4] = { 0.0, 0.0, 0.0, -sign * this->CroppingRegionPlanes[k] };
      h[k / 2] = sign;
      double w[4];
      for (int c = 0; c < 4; ++c)
      {
        w[c] = 0.0;
        for (int r = 0; r < 4; ++r)
        {
          w[c] += h[r] * inverse->GetElement(r, c);
        }
      }
      const double n2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
      vtkNew<vtkPlane> plane;
      plane->SetNormal(w[0], w[1], w[2]);
      plane->SetOrigin(-w[3] * w[0] / n2, -w[3] * w[1] / n2, -w[3] * w[2] / n2);
      planes->AddItem(plane);
    }
  }
  this->Internal->Mapper->SetClippingPlanes(planes);
}

//------------------------------------------------------------------------------
void vtkAdaptiveVolumeMapper::Render(vtkRenderer* ren, vtkVolume* vol)
{
  if (!ren || !vol)
  {
    return;
  }
  if (!this->UpdateReduction())
  {
    return;
  }
  vtkTetraRayCastMapper* mapper = this->Internal->Mapper;
  ForwardRenderSettings(this, mapper);
  this->ForwardPlanes(vol);
  mapper->Render(ren, vol);
  this->TimeToDraw = mapper->GetTimeToDraw();
}

//------------------------------------------------------------------------------
bool vtkAdaptiveVolumeMapper::RenderToImage(
  vtkCamera* camera, vtkVolume* volume, int width, int height, vtkImageData* output)
{
  if (!this->UpdateReduction())
  {
    return false;
  }
  vtkTetraRayCastMapper* mapper = this->Internal->Mapper;
  ForwardRenderSettings(this, mapper);
  if (volume)
  {
    this->ForwardPlanes(volume);
  }
  const bool ok = mapper->RenderToImage(camera, volume, width, height, output);
  this->TimeToDraw = mapper->GetTimeToDraw();
  return ok;
}

//------------------------------------------------------------------------------
void vtkAdaptiveVolumeMapper::ReleaseGraphicsResources(vtkWindow* win)
{
  this->Internal->Mapper->ReleaseGraphicsResources(win);
}

//------------------------------------------------------------------------------
void vtkAdaptiveVolumeMapper::PrintSelf(ostream& os, vtkIndent indent)
{
  this->Superclass::PrintSelf(os, indent);
  os << indent << "TargetNumberOfTetrahedra: " << this->TargetNumberOfTetrahedra << "\n";
  os << indent << "TargetRelativeError: " << this->TargetRelativeError << "\n";
  os << indent << "MaximumLevel: " << this->MaximumLevel << "\n";
  os << indent << "FitMethod: " << this->FitMethod << "\n";
  os << indent << "MeshingStrategy: " << this->MeshingStrategy << "\n";
  os << indent << "OmitEmptyCells: " << this->OmitEmptyCells << "\n";
  os << indent << "KeepRange: " << this->KeepRange[0] << " " << this->KeepRange[1] << "\n";
  os << indent << "EarlyRayTerminationThreshold: " << this->EarlyRayTerminationThreshold << "\n";
  os << indent << "IntegrationMode: " << this->IntegrationMode << "\n";
  os << indent << "SkipEmptySpace: " << this->SkipEmptySpace << "\n";
  os << indent << "OpacityConvention: " << this->OpacityConvention << "\n";
  os << indent << "SmoothGradients: " << this->SmoothGradients << "\n";
  os << indent << "ImageSampleDistance: " << this->ImageSampleDistance << "\n";
  os << indent << "NumberOfReductions: " << this->NumberOfReductions << "\n";
  os << indent << "Reduction:\n";
  this->Internal->Reduction->PrintSelf(os, indent.GetNextIndent());
  os << indent << "TetraMapper:\n";
  this->Internal->Mapper->PrintSelf(os, indent.GetNextIndent());
}
