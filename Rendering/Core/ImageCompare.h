// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file ImageCompare.h
 * @brief Image files and image error metrics (RMSE, PSNR, SSIM) through OpenImageIO.
 *
 * Used by the regression-image tests, the command line and the benchmark report, so that
 * every image TetraCast writes or compares goes through one implementation. VTK-free.
 */
#ifndef tetracast_ImageCompare_h
#define tetracast_ImageCompare_h

#include <cstdint>
#include <string>
#include <vector>

namespace tetracast
{

/// Interleaved float pixels in [0,1], rows from bottom to top (VTK's order).
struct Image
{
  int Width = 0;
  int Height = 0;
  int Channels = 0;
  std::vector<float> Pixels;
};

/// Reads any format OpenImageIO knows; values are scaled to [0,1].
bool ReadImage(const std::string& path, Image& image, std::string& error);

/// Writes the image; the format follows the file extension (8 bits per channel for PNG).
bool WriteImage(const std::string& path, const Image& image, std::string& error);

struct ImageDifference
{
  double RMSE = 0.0;        ///< root mean square error over the colour channels, [0,1] units
  double MaxAbs = 0.0;      ///< largest absolute channel difference
  double PSNR = 0.0;        ///< 20 log10(1 / RMSE) dB; infinity for identical images
  double SSIM = 1.0;        ///< mean structural similarity of the luminance (Gaussian window)
  std::int64_t Pixels = 0;  ///< pixels compared
};

/**
 * Compares the colour channels (the first three, or one for gray) of two images of the same
 * size. Alpha is ignored: compare images composited on a background. Optionally fills
 * @a difference with |a - b| scaled by @a differenceGain (clamped to 1).
 */
bool CompareImages(const Image& a, const Image& b, ImageDifference& result, std::string& error,
  Image* difference = nullptr, double differenceGain = 1.0);

} // namespace tetracast

#endif
