// SPDX-License-Identifier: BSD-3-Clause
#include "vtkAdaptiveTetrahedralReduction.h"

#include "AdaptiveReduction.h"

#include "vtkArrayDispatch.h"
#include "vtkCellArray.h"
#include "vtkCellData.h"
#include "vtkDataArray.h"
#include "vtkDataArrayRange.h"
#include "vtkDoubleArray.h"
#include "vtkFloatArray.h"
#include "vtkIdTypeArray.h"
#include "vtkImageData.h"
#include "vtkInformation.h"
#include "vtkInformationVector.h"
#include "vtkMatrix3x3.h"
#include "vtkNew.h"
#include "vtkObjectFactory.h"
#include "vtkPointData.h"
#include "vtkPoints.h"
#include "vtkSMPTools.h"
#include "vtkStreamingDemandDrivenPipeline.h"
#include "vtkTetraCastSMPFor.h"
#include "vtkUnsignedCharArray.h"
#include "vtkUnstructuredGrid.h"

#include <algorithm>
#include <vector>

namespace
{
// Copies any scalar array into floats (the core's input); one component, checked by the caller.
struct ToFloatWorker
{
  template <typename ArrayT>
  void operator()(ArrayT* array, float* out)
  {
    const auto values = vtk::DataArrayValueRange<1>(array);
    vtkSMPTools::For(0, static_cast<vtkIdType>(values.size()),
      [&](vtkIdType begin, vtkIdType end)
      {
        for (vtkIdType i = begin; i < end; ++i)
        {
          out[i] = static_cast<float>(values[i]);
        }
      });
  }
};

using tetracast_vtk::MakeSMPParallelFor;
} // namespace

// Here is the VTK class proper.
vtkStandardNewMacro(vtkAdaptiveTetrahedralReduction);

//------------------------------------------------------------------------------
vtkAdaptiveTetrahedralReduction::vtkAdaptiveTetrahedralReduction()
{
  this->SetInputArrayToProcess(
    0, 0, 0, vtkDataObject::FIELD_ASSOCIATION_POINTS, vtkDataSetAttributes::SCALARS);
}

//------------------------------------------------------------------------------
int vtkAdaptiveTetrahedralReduction::FillInputPortInformation(int, vtkInformation* info)
{
  info->Set(vtkAlgorithm::INPUT_REQUIRED_DATA_TYPE(), "vtkImageData");
  return 1;
}

//------------------------------------------------------------------------------
int vtkAdaptiveTetrahedralReduction::RequestData(vtkInformation*,
  vtkInformationVector** inputVector, vtkInformationVector* outputVector)
{
  vtkImageData* input = vtkImageData::GetData(inputVector[0]);
  vtkUnstructuredGrid* output = vtkUnstructuredGrid::GetData(outputVector);
  this->RelativeRMSError = this->RelativeMaximumError = this->SamplingRelativeRMSError = 0.0;
  this->NumberOfLevels = this->NumberOfFitIterations = this->NumberOfOptimizationPasses = 0;
  this->NumberOfCollapses = 0;
  this->NumberOfErrorTargetReductions = 0;
  this->EffectiveOptimizationVoxelStride = 1;
  if (!input || !output)
  {
    vtkErrorMacro("Needs a vtkImageData input.");
    return 0;
  }
  output->Initialize();

  int association = vtkDataObject::FIELD_ASSOCIATION_POINTS;
  vtkDataArray* scalars = this->GetInputArrayToProcess(0, inputVector, association);
  if (!scalars)
  {
    // An unset or empty array name (e.g. a ParaView proxy created before its input had
    // data) means the active point scalars.
    vtkInformation* request = this->GetInputArrayInformation(0);
    const char* name = request && request->Has(vtkDataObject::FIELD_NAME())
      ? request->Get(vtkDataObject::FIELD_NAME())
      : nullptr;
    if (!name || !*name)
    {
      // The active point scalars, else the active cell scalars (as VTK's volume mappers do).
      scalars = input->GetPointData()->GetScalars();
      association = vtkDataObject::FIELD_ASSOCIATION_POINTS;
      if (!scalars && input->GetCellData()->GetScalars())
      {
        scalars = input->GetCellData()->GetScalars();
        association = vtkDataObject::FIELD_ASSOCIATION_CELLS;
      }
    }
  }
  if (input->GetNumberOfPoints() == 0)
  {
    vtkErrorMacro("The input image is empty.");
    return 0;
  }
  if (!scalars)
  {
    vtkErrorMacro("The input image has no scalar array to process (see SetInputArrayToProcess).");
    return 0;
  }
  const bool cellData = association == vtkDataObject::FIELD_ASSOCIATION_CELLS;
  if (association != vtkDataObject::FIELD_ASSOCIATION_POINTS && !cellData)
  {
    vtkErrorMacro("Array '" << (scalars->GetName() ? scalars->GetName() : "")
                            << "' is neither point nor cell data.");
    return 0;
  }
  if (scalars->GetNumberOfComponents() != 1)
  {
    vtkErrorMacro("Array '" << (scalars->GetName() ? scalars->GetName() : "") << "' has "
                            << scalars->GetNumberOfComponents()
                            << " components; one is needed (vtkImageExtractComponents).");
    return 0;
  }

  int extent[6];
  input->GetExtent(extent);
  tetracast::VolumeGrid grid;
  // Cell data: every value is a sample at its cell's centre, so the samples form the grid of
  // cell centres, half a spacing inside the image's box (along an axis one point thick the
  // cells are flat and their centres lie on it).
  double first[3];
  for (int a = 0; a < 3; ++a)
  {
    const int points = extent[2 * a + 1] - extent[2 * a] + 1;
    grid.Dims[a] = cellData ? std::max(1, points - 1) : points;
    first[a] = extent[2 * a] + (cellData && points > 1 ? 0.5 : 0.0);
    grid.Spacing[a] = input->GetSpacing()[a];
    // The core works in the image's axis frame; a direction matrix rotates the result below.
    grid.Origin[a] = 0.0;
  }
  double origin[3];
  input->TransformContinuousIndexToPhysicalPoint(first, origin);
  vtkInformation* inInfo = inputVector[0]->GetInformationObject(0);
  if (cellData && inInfo->Has(vtkStreamingDemandDrivenPipeline::WHOLE_EXTENT()))
  {
    int whole[6];
    inInfo->Get(vtkStreamingDemandDrivenPipeline::WHOLE_EXTENT(), whole);
    if (!std::equal(whole, whole + 6, extent))
    {
      vtkWarningMacro("Cell data of an image piece: the cell centres stop half a spacing "
                      "inside the piece, so the meshes of neighbouring pieces leave a gap of one "
                      "spacing between them. Convert to point data for distributed runs.");
    }
  }
  const vtkIdType samples = static_cast<vtkIdType>(grid.Dims[0]) * grid.Dims[1] * grid.Dims[2];
  if (scalars->GetNumberOfTuples() != samples)
  {
    vtkErrorMacro("Array '" << (scalars->GetName() ? scalars->GetName() : "") << "' has "
                            << scalars->GetNumberOfTuples() << " values for " << samples
                            << (cellData ? " cells." : " points."));
    return 0;
  }
  // Float data is used in place (a 256^3 volume is 64 MB); other types are converted, into a
  // buffer left uninitialised (the conversion writes every value, in parallel: zeroing it first
  // cost a serial pass and its page faults, a tenth of a second at 256^3) and in huge pages
  // (FloatBuffer: in 4 KB pages its first touch made 16k page faults at 256^3, a third of the
  // whole reduction's).
  tetracast::FloatBuffer values;
  if (auto* floats = vtkFloatArray::FastDownCast(scalars))
  {
    grid.Values = floats->GetPointer(0);
  }
  else
  {
    if (!values.Allocate(static_cast<std::size_t>(scalars->GetNumberOfTuples())))
    {
      vtkErrorMacro("Out of memory converting " << scalars->GetNumberOfTuples()
                                                << " values to float.");
      return 0;
    }
    ToFloatWorker worker;
    if (!vtkArrayDispatch::Dispatch::Execute(scalars, worker, values.Data()))
    {
      worker(scalars, values.Data()); // generic vtkDataArray fallback
    }
    grid.Values = values.Data();
  }

  tetracast::ReductionOptions options;
  options.TargetNumberOfTetrahedra = this->TargetNumberOfTetrahedra;
  options.TargetRelativeError = this->TargetRelativeError;
  options.SearchErrorTarget = this->SearchErrorTarget;
  options.MaximumLevel = this->MaximumLevel;
  options.Fit = this->FitMethod == SAMPLING ? tetracast::FitMethod::Sampling
                                            : tetracast::FitMethod::LeastSquares;
  options.Strategy = this->MeshingStrategy == TETGEN_DELAUNAY
    ? tetracast::MeshStrategy::TetGenDelaunay
    : tetracast::MeshStrategy::Bisection;
  options.FitDrivenRefinement = this->FitDrivenRefinement;
  options.FitRegularization = this->FitRegularization;
  options.OptimizationSweeps = this->OptimizationSweeps;
  options.OptimizationTolerance = this->OptimizationTolerance;
  options.FlipRounds = this->FlipRounds;
  options.CoarseningFraction = this->CoarseningFraction;
  options.QualityFraction = this->QualityFraction;
  options.OptimizationVoxelStride = this->OptimizationVoxelStride;
  options.OmitEmptyCells = this->OmitEmptyCells;
  options.KeepRange[0] = this->KeepRange[0];
  options.KeepRange[1] = this->KeepRange[1];
  options.For = MakeSMPParallelFor();
  options.Progress = [this](double f) { this->UpdateProgress(f); };
  options.Abort = [this]() { return this->GetAbortExecute() != 0; };

  tetracast::ReductionResult result;
  std::string error;
  if (!tetracast::ReduceVolume(grid, options, result, error))
  {
    vtkErrorMacro("Reduction failed: " << error);
    return 0;
  }
  if (!result.Warning.empty())
  {
    vtkWarningMacro(<< result.Warning);
  }
  if (result.Aborted)
  {
    vtkWarningMacro("Reduction aborted; " << (result.Tets.empty()
                      ? "the output is empty."
                      : "the output is the mesh reached so far."));
  }

  // An output array that cannot be allocated (VTK reports it and leaves it empty) ends the
  // request with an error and an empty output, instead of writes through a null pointer.
  auto sized = [this, output](vtkDataArray* array, vtkIdType n)
  {
    array->SetNumberOfTuples(n);
    if (array->GetNumberOfTuples() == n)
    {
      return true;
    }
    vtkErrorMacro("Out of memory for the output mesh (" << n << " tuples).");
    output->Initialize();
    return false;
  };

  // Points: the core's axis frame -> physical space (origin + direction * local).
  const vtkIdType nPoints = static_cast<vtkIdType>(result.Points.size() / 3);
  vtkNew<vtkDoubleArray> coords;
  coords->SetNumberOfComponents(3);
  if (!sized(coords, nPoints))
  {
    return 0;
  }
  const double* dir = input->GetDirectionMatrix()->GetData();
  double* out = coords->GetPointer(0);
  vtkSMPTools::For(0, nPoints,
    [&](vtkIdType begin, vtkIdType end)
    {
      for (vtkIdType i = begin; i < end; ++i)
      {
        const double* p = &result.Points[3 * i];
        for (int r = 0; r < 3; ++r)
        {
          out[3 * i + r] = origin[r] + dir[3 * r] * p[0] + dir[3 * r + 1] * p[1] + dir[3 * r + 2] * p[2];
        }
      }
    });
  vtkNew<vtkPoints> points;
  points->SetData(coords);
  output->SetPoints(points);

  const vtkIdType nTets = static_cast<vtkIdType>(result.Tets.size() / 4);
  vtkNew<vtkIdTypeArray> offsets;
  vtkNew<vtkIdTypeArray> connectivity;
  if (!sized(offsets, nTets + 1) || !sized(connectivity, 4 * nTets))
  {
    return 0;
  }
  vtkIdType* off = offsets->GetPointer(0);
  vtkIdType* conn = connectivity->GetPointer(0);
  // A direction matrix with negative determinant mirrors the cells; swap two ids to keep the
  // positive orientation the core guarantees.
  const bool mirrored = input->GetDirectionMatrix()->Determinant() < 0.0;
  vtkSMPTools::For(0, nTets,
    [&](vtkIdType begin, vtkIdType end)
    {
      for (vtkIdType c = begin; c < end; ++c)
      {
        off[c] = 4 * c;
        for (int k = 0; k < 4; ++k)
        {
          conn[4 * c + k] = static_cast<vtkIdType>(result.Tets[4 * c + k]);
        }
        if (mirrored)
        {
          std::swap(conn[4 * c + 2], conn[4 * c + 3]);
        }
      }
    });
  off[nTets] = 4 * nTets;
  vtkNew<vtkCellArray> cells;
  cells->SetData(offsets, connectivity);
  output->SetCells(VTK_TETRA, cells);

  vtkNew<vtkFloatArray> fitted;
  fitted->SetName(scalars->GetName() ? scalars->GetName() : "Scalars");
  if (!sized(fitted, nPoints))
  {
    return 0;
  }
  std::copy(result.PointValues.begin(), result.PointValues.end(), fitted->GetPointer(0));
  output->GetPointData()->SetScalars(fitted);

  vtkNew<vtkUnsignedCharArray> level;
  level->SetName("RefinementLevel");
  vtkNew<vtkFloatArray> localError;
  localError->SetName("LocalError");
  if (!sized(level, nTets) || !sized(localError, nTets))
  {
    return 0;
  }
  for (vtkIdType c = 0; c < nTets; ++c)
  {
    level->SetValue(c, static_cast<unsigned char>(std::min(255, std::max(0, result.CellLevel[c]))));
    localError->SetValue(c, result.CellError[c]);
  }
  output->GetCellData()->AddArray(level);
  output->GetCellData()->AddArray(localError);

  this->RelativeRMSError = result.RelativeRmsError;
  this->RelativeMaximumError = result.RelativeMaxError;
  this->SamplingRelativeRMSError = result.SamplingRelativeRmsError;
  this->NumberOfLevels = result.Levels;
  this->NumberOfFitIterations = result.FitIterations;
  this->NumberOfOptimizationPasses = result.OptimizationPasses;
  this->EffectiveOptimizationVoxelStride = result.OptimizationVoxelStride;
  this->NumberOfCollapses = static_cast<vtkIdType>(result.Collapses);
  this->NumberOfErrorTargetReductions = result.ErrorTargetReductions;
  return 1;
}

//------------------------------------------------------------------------------
void vtkAdaptiveTetrahedralReduction::PrintSelf(ostream& os, vtkIndent indent)
{
  this->Superclass::PrintSelf(os, indent);
  os << indent << "TargetNumberOfTetrahedra: " << this->TargetNumberOfTetrahedra << "\n";
  os << indent << "TargetRelativeError: " << this->TargetRelativeError << "\n";
  os << indent << "SearchErrorTarget: " << (this->SearchErrorTarget ? "On" : "Off") << "\n";
  os << indent << "MaximumLevel: " << this->MaximumLevel << "\n";
  os << indent << "FitMethod: " << (this->FitMethod == SAMPLING ? "Sampling" : "LeastSquares")
     << "\n";
  os << indent << "MeshingStrategy: "
     << (this->MeshingStrategy == TETGEN_DELAUNAY ? "TetGenDelaunay" : "Bisection") << "\n";
  os << indent << "FitDrivenRefinement: " << (this->FitDrivenRefinement ? "On" : "Off") << "\n";
  os << indent << "FitRegularization: " << this->FitRegularization << "\n";
  os << indent << "OptimizationSweeps: " << this->OptimizationSweeps << "\n";
  os << indent << "OptimizationTolerance: " << this->OptimizationTolerance << "\n";
  os << indent << "FlipRounds: " << this->FlipRounds << "\n";
  os << indent << "CoarseningFraction: " << this->CoarseningFraction << "\n";
  os << indent << "QualityFraction: " << this->QualityFraction << "\n";
  os << indent << "OptimizationVoxelStride: " << this->OptimizationVoxelStride << "\n";
  os << indent << "EffectiveOptimizationVoxelStride: " << this->EffectiveOptimizationVoxelStride
     << "\n";
  os << indent << "OmitEmptyCells: " << this->OmitEmptyCells << "\n";
  os << indent << "KeepRange: " << this->KeepRange[0] << ", " << this->KeepRange[1] << "\n";
  os << indent << "RelativeRMSError: " << this->RelativeRMSError << "\n";
  os << indent << "RelativeMaximumError: " << this->RelativeMaximumError << "\n";
  os << indent << "SamplingRelativeRMSError: " << this->SamplingRelativeRMSError << "\n";
  os << indent << "NumberOfLevels: " << this->NumberOfLevels << "\n";
  os << indent << "NumberOfOptimizationPasses: " << this->NumberOfOptimizationPasses << "\n";
  os << indent << "NumberOfCollapses: " << this->NumberOfCollapses << "\n";
  os << indent << "NumberOfErrorTargetReductions: " << this->NumberOfErrorTargetReductions << "\n";
}
