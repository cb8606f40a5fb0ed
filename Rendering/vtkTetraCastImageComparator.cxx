// SPDX-License-Identifier: BSD-3-Clause
#include "vtkTetraCastImageComparator.h"

#include "ImageCompare.h"

#include "vtkDataArray.h"
#include "vtkFloatArray.h"
#include "vtkNew.h"
#include "vtkImageData.h"
#include "vtkObjectFactory.h"
#include "vtkPointData.h"

#include <algorithm>
#include <new>
#include <string>

namespace
{
bool ToCore(vtkImageData* image, tetracast::Image& out, std::string& error)
{
  vtkDataArray* scalars = image ? image->GetPointData()->GetScalars() : nullptr;
  if (!scalars)
  {
    error = "the image has no point scalars";
    return false;
  }
  int dims[3];
  image->GetDimensions(dims);
  if (dims[2] != 1 || dims[0] <= 0 || dims[1] <= 0)
  {
    error = "the image is not 2-D";
    return false;
  }
  const int nc = scalars->GetNumberOfComponents();
  if (nc < 1 || nc > 4)
  {
    error = "the image has " + std::to_string(nc) + " components (1 to 4 are supported)";
    return false;
  }
  out.Width = dims[0];
  out.Height = dims[1];
  out.Channels = nc;
  const vtkIdType n = static_cast<vtkIdType>(dims[0]) * dims[1];
  if (scalars->GetNumberOfTuples() < n)
  {
    error = "the image has fewer scalars than pixels";
    return false;
  }
  try
  {
    out.Pixels.resize(static_cast<std::size_t>(n) * nc);
  }
  catch (const std::bad_alloc&)
  {
    error = "out of memory for a " + std::to_string(dims[0]) + " x " + std::to_string(dims[1]) +
      " image";
    return false;
  }
  const double scale = scalars->GetDataType() == VTK_UNSIGNED_CHAR ? 1.0 / 255.0 : 1.0;
  for (vtkIdType p = 0; p < n; ++p)
  {
    for (int c = 0; c < nc; ++c)
    {
      out.Pixels[static_cast<std::size_t>(p) * nc + c] =
        static_cast<float>(scalars->GetComponent(p, c) * scale);
    }
  }
  return true;
}

/// False (and @a out left as it was) when the array cannot be allocated (VTK 9.1's arrays throw
/// std::bad_alloc then).
bool FromCore(const tetracast::Image& in, vtkImageData* out, const char* name)
{
  vtkNew<vtkFloatArray> pixels;
  pixels->SetName(name);
  pixels->SetNumberOfComponents(std::max(1, in.Channels));
  const vtkIdType n = static_cast<vtkIdType>(in.Width) * in.Height;
  try
  {
    pixels->SetNumberOfTuples(n);
  }
  catch (const std::bad_alloc&)
  {
    return false;
  }
  if (pixels->GetNumberOfTuples() != n)
  {
    return false;
  }
  if (n > 0)
  {
    std::copy(in.Pixels.begin(), in.Pixels.end(), pixels->GetPointer(0));
  }
  out->SetDimensions(in.Width, in.Height, 1);
  out->GetPointData()->SetScalars(pixels);
  return true;
}
} // namespace

// Here is the VTK class proper.
vtkStandardNewMacro(vtkTetraCastImageComparator);

//------------------------------------------------------------------------------
vtkTetraCastImageComparator::vtkTetraCastImageComparator()
{
  this->DifferenceImage = vtkImageData::New();
}

//------------------------------------------------------------------------------
vtkTetraCastImageComparator::~vtkTetraCastImageComparator()
{
  this->DifferenceImage->Delete();
}

//------------------------------------------------------------------------------
vtkImageData* vtkTetraCastImageComparator::GetDifferenceImage()
{
  return this->DifferenceImage;
}

//------------------------------------------------------------------------------
bool vtkTetraCastImageComparator::WriteImage(vtkImageData* image, const char* fileName)
{
  std::string error;
  tetracast::Image core;
  if (!fileName || !*fileName)
  {
    vtkGenericWarningMacro("vtkTetraCastImageComparator::WriteImage: no file name.");
    return false;
  }
  if (!ToCore(image, core, error) || !tetracast::WriteImage(fileName, core, error))
  {
    vtkGenericWarningMacro("vtkTetraCastImageComparator::WriteImage: " << error);
    return false;
  }
  return true;
}

//------------------------------------------------------------------------------
bool vtkTetraCastImageComparator::ReadImage(const char* fileName, vtkImageData* output)
{
  std::string error;
  tetracast::Image core;
  if (!fileName || !output)
  {
    vtkGenericWarningMacro("vtkTetraCastImageComparator::ReadImage: needs a file and an output.");
    return false;
  }
  if (!tetracast::ReadImage(fileName, core, error))
  {
    vtkGenericWarningMacro("vtkTetraCastImageComparator::ReadImage: " << error);
    return false;
  }
  if (!FromCore(core, output, "Pixels"))
  {
    vtkGenericWarningMacro("vtkTetraCastImageComparator::ReadImage: out of memory for '"
      << fileName << "'.");
    return false;
  }
  return true;
}

//------------------------------------------------------------------------------
bool vtkTetraCastImageComparator::Compare(vtkImageData* a, vtkImageData* b)
{
  std::string error;
  tetracast::Image ca, cb, diff;
  tetracast::ImageDifference d;
  if (!ToCore(a, ca, error) || !ToCore(b, cb, error) ||
    !tetracast::CompareImages(ca, cb, d, error, &diff, this->DifferenceGain))
  {
    vtkErrorMacro("Cannot compare images: " << error);
    return false;
  }
  this->RMSE = d.RMSE;
  this->MaximumDifference = d.MaxAbs;
  this->PSNR = d.PSNR;
  this->SSIM = d.SSIM;
  if (!FromCore(diff, this->DifferenceImage, "Difference"))
  {
    this->DifferenceImage->Initialize(); // not the previous comparison's
    vtkWarningMacro("No difference image: out of memory.");
  }
  this->Modified();
  return true;
}

//------------------------------------------------------------------------------
bool vtkTetraCastImageComparator::CompareWithBaseline(
  vtkImageData* actual, const char* baselineFile, double tolerance, const char* failurePrefix)
{
  const std::string prefix = failurePrefix ? failurePrefix : "";
  std::string error;
  tetracast::Image ca, cb, diff;
  if (!ToCore(actual, ca, error))
  {
    vtkErrorMacro("Cannot compare: " << error);
    return false;
  }
  if (!baselineFile || !tetracast::ReadImage(baselineFile, cb, error))
  {
    vtkErrorMacro("No usable baseline '" << (baselineFile ? baselineFile : "") << "': " << error);
    if (!prefix.empty())
    {
      tetracast::WriteImage(prefix + ".actual.png", ca, error);
    }
    return false;
  }
  tetracast::ImageDifference d;
  if (!tetracast::CompareImages(ca, cb, d, error, &diff, this->DifferenceGain))
  {
    vtkErrorMacro("Cannot compare with '" << baselineFile << "': " << error);
    if (!prefix.empty())
    {
      tetracast::WriteImage(prefix + ".actual.png", ca, error);
    }
    return false;
  }
  this->RMSE = d.RMSE;
  this->MaximumDifference = d.MaxAbs;
  this->PSNR = d.PSNR;
  this->SSIM = d.SSIM;
  if (!FromCore(diff, this->DifferenceImage, "Difference"))
  {
    this->DifferenceImage->Initialize(); // not the previous comparison's
    vtkWarningMacro("No difference image: out of memory.");
  }
  const bool pass = d.RMSE * 255.0 <= tolerance;
  if (!pass && !prefix.empty())
  {
    tetracast::WriteImage(prefix + ".actual.png", ca, error);
    tetracast::WriteImage(prefix + ".diff.png", diff, error);
  }
  return pass;
}

//------------------------------------------------------------------------------
void vtkTetraCastImageComparator::PrintSelf(ostream& os, vtkIndent indent)
{
  this->Superclass::PrintSelf(os, indent);
  os << indent << "RMSE: " << this->RMSE << "\n";
  os << indent << "MaximumDifference: " << this->MaximumDifference << "\n";
  os << indent << "PSNR: " << this->PSNR << "\n";
  os << indent << "SSIM: " << this->SSIM << "\n";
  os << indent << "DifferenceGain: " << this->DifferenceGain << "\n";
}
