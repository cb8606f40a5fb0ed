// SPDX-License-Identifier: BSD-3-Clause
/**
 * @class   vtkTetraCastImageComparator
 * @brief   writes, reads and compares images for regression tests and error reports
 *
 * A small front end to OpenImageIO for the images TetraCast renders: write a vtkImageData as
 * PNG, read an image file into a vtkImageData, and compare two images by RMSE, maximum
 * difference, PSNR and SSIM (colour channels; alpha is ignored). CompareWithBaseline() is the
 * regression-image test of a scene: it compares with a committed baseline PNG and, when the
 * RMSE exceeds the tolerance (or the baseline is missing), writes
 * `<FailurePrefix>.actual.png` and `<FailurePrefix>.diff.png` for inspection.
 *
 * Images of unsigned char scalars are read as 0..255; every other type as 0..1.
 */
#ifndef vtkTetraCastImageComparator_h
#define vtkTetraCastImageComparator_h

#include "TetraCastRenderingModule.h" // for export macro
#include "vtkObject.h"

class vtkImageData;

class TETRACASTRENDERING_EXPORT vtkTetraCastImageComparator : public vtkObject
{
public:
  static vtkTetraCastImageComparator* New();
  vtkTypeMacro(vtkTetraCastImageComparator, vtkObject);
  void PrintSelf(ostream& os, vtkIndent indent) override;

  /**
   * Write the point scalars of a 2-D @a image (1 to 4 components) to @a fileName; the format
   * follows the extension. Returns false and reports an error on failure.
   */
  static bool WriteImage(vtkImageData* image, const char* fileName);

  /**
   * Read @a fileName into @a output as float point scalars "Pixels" in [0,1].
   */
  static bool ReadImage(const char* fileName, vtkImageData* output);

  /**
   * Compare the colour channels of two images of equal size; fills the results below and the
   * difference image (absolute difference times DifferenceGain).
   */
  bool Compare(vtkImageData* a, vtkImageData* b);

  /**
   * Compare @a actual with the baseline file. Passes when the RMSE in 8-bit levels (0..255) is
   * at most @a tolerance. On failure, and when @a failurePrefix is set, writes the actual and
   * difference images next to it. A missing baseline fails (and writes the actual image, which
   * can be reviewed and committed as the new baseline).
   */
  bool CompareWithBaseline(
    vtkImageData* actual, const char* baselineFile, double tolerance, const char* failurePrefix);

  ///@{
  /**
   * Results of the last comparison: RMSE and largest difference in [0,1] units, PSNR in dB
   * (infinite for identical images) and SSIM of the luminance (1 for identical images).
   */
  vtkGetMacro(RMSE, double);
  vtkGetMacro(MaximumDifference, double);
  vtkGetMacro(PSNR, double);
  vtkGetMacro(SSIM, double);
  ///@}

  ///@{
  /**
   * Gain applied to the difference image so small errors are visible. Default 10.
   */
  vtkSetClampMacro(DifferenceGain, double, 1.0, 1000.0);
  vtkGetMacro(DifferenceGain, double);
  ///@}

  /**
   * The difference image of the last comparison.
   */
  vtkImageData* GetDifferenceImage();

protected:
  vtkTetraCastImageComparator();
  ~vtkTetraCastImageComparator() override;

  double RMSE = 0.0;
  double MaximumDifference = 0.0;
  double PSNR = 0.0;
  double SSIM = 1.0;
  double DifferenceGain = 10.0;
  vtkImageData* DifferenceImage = nullptr;

private:
  vtkTetraCastImageComparator(const vtkTetraCastImageComparator&) = delete;
  void operator=(const vtkTetraCastImageComparator&) = delete;
};

#endif
