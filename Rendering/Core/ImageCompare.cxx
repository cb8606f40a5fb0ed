// SPDX-License-Identifier: BSD-3-Clause
#include "ImageCompare.h"

#include <OpenImageIO/imageio.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>
#include <new>
#include <stdexcept>

namespace tetracast
{
namespace
{
/// Runs @a body, turning an allocation failure (a corrupt header that declares a huge image, or
/// an image too large for the memory left) into a false return with a message: an exception
/// must not leave the wrapped VTK calls, where it would end the process.
template <typename Body>
bool Guarded(const std::string& what, std::string& error, Body&& body)
{
  try
  {
    return body();
  }
  catch (const std::bad_alloc&)
  {
    error = what + ": out of memory";
  }
  catch (const std::length_error&)
  {
    error = what + ": out of memory";
  }
  catch (const std::exception& e)
  {
    error = what + ": " + e.what(); // OpenImageIO's plugins may throw as well
  }
  return false;
}

/// Largest image read: 2^28 pixel channels (an 8192 x 8192 RGBA image; 1 GiB of floats, held
/// twice while the rows are flipped).
constexpr std::size_t MaximumImageValues = std::size_t(1) << 28;

bool ReadImageUnguarded(const std::string& path, Image& image, std::string& error)
{
  auto in = OIIO::ImageInput::open(path);
  if (!in)
  {
    error = "cannot open image '" + path + "': " + OIIO::geterror();
    return false;
  }
  const OIIO::ImageSpec& spec = in->spec();
  if (spec.width <= 0 || spec.height <= 0 || spec.nchannels <= 0 || spec.depth > 1)
  {
    error = "'" + path + "' is not a 2-D image";
    return false;
  }
  // Without overflow: width * height * channels <= MaximumImageValues.
  const std::size_t w = static_cast<std::size_t>(spec.width);
  const std::size_t h = static_cast<std::size_t>(spec.height);
  const std::size_t c = static_cast<std::size_t>(spec.nchannels);
  if (w > MaximumImageValues / h || w * h > MaximumImageValues / c)
  {
    error = "'" + path + "' declares " + std::to_string(spec.width) + " x " +
      std::to_string(spec.height) + " pixels of " + std::to_string(spec.nchannels) +
      " channels: larger than the 2^28 values this comparator reads (a corrupt header?)";
    return false;
  }
  std::vector<float> topDown(w * h * c);
  if (!in->read_image(0, 0, 0, spec.nchannels, OIIO::TypeDesc::FLOAT, topDown.data()))
  {
    error = "cannot read '" + path + "': " + in->geterror();
    return false;
  }
  in->close();
  image.Width = spec.width;
  image.Height = spec.height;
  image.Channels = spec.nchannels;
  // Files store the top row first; VTK images the bottom row.
  const std::size_t row = static_cast<std::size_t>(spec.width) * spec.nchannels;
  image.Pixels.resize(topDown.size());
  for (int j = 0; j < spec.height; ++j)
  {
    std::copy(topDown.begin() + static_cast<std::ptrdiff_t>(j * row),
      topDown.begin() + static_cast<std::ptrdiff_t>((j + 1) * row),
      image.Pixels.begin() + static_cast<std::ptrdiff_t>((spec.height - 1 - j) * row));
  }
  return true;
}

bool WriteImageUnguarded(const std::string& path, const Image& image, std::string& error)
{
  if (image.Width <= 0 || image.Height <= 0 || image.Channels <= 0 ||
    image.Pixels.size() !=
      static_cast<std::size_t>(image.Width) * image.Height * image.Channels)
  {
    error = "cannot write '" + path + "': the image is empty or inconsistent";
    return false;
  }
  auto out = OIIO::ImageOutput::create(path);
  if (!out)
  {
    error = "cannot write '" + path + "': " + OIIO::geterror();
    return false;
  }
  OIIO::ImageSpec spec(image.Width, image.Height, image.Channels, OIIO::TypeDesc::UINT8);
  if (!out->open(path, spec))
  {
    error = "cannot write '" + path + "': " + out->geterror();
    return false;
  }
  const std::size_t row = static_cast<std::size_t>(image.Width) * image.Channels;
  std::vector<unsigned char> topDown(image.Pixels.size());
  for (int j = 0; j < image.Height; ++j)
  {
    const float* src = &image.Pixels[(image.Height - 1 - j) * row];
    unsigned char* dst = &topDown[j * row];
    for (std::size_t i = 0; i < row; ++i)
    {
      const float v = std::isfinite(src[i]) ? std::min(1.0f, std::max(0.0f, src[i])) : 0.0f;
      dst[i] = static_cast<unsigned char>(v * 255.0f + 0.5f);
    }
  }
  const bool ok = out->write_image(OIIO::TypeDesc::UINT8, topDown.data());
  if (!ok)
  {
    error = "cannot write '" + path + "': " + out->geterror();
  }
  out->close();
  return ok;
}

namespace
{
int ColorChannels(const Image& image)
{
  return image.Channels >= 3 ? 3 : 1;
}

std::vector<double> Luminance(const Image& image)
{
  const std::size_t n = static_cast<std::size_t>(image.Width) * image.Height;
  std::vector<double> y(n);
  for (std::size_t p = 0; p < n; ++p)
  {
    const float* px = &image.Pixels[p * image.Channels];
    y[p] = image.Channels >= 3 ? 0.299 * px[0] + 0.587 * px[1] + 0.114 * px[2] : px[0];
  }
  return y;
}

// Separable Gaussian blur (sigma 1.5, radius 5: the window of Wang et al. 2004), clamped edges.
std::vector<double> Blur(const std::vector<double>& in, int w, int h)
{
  static const int r = 5;
  double kernel[2 * r + 1];
  double sum = 0.0;
  for (int k = -r; k <= r; ++k)
  {
    kernel[k + r] = std::exp(-0.5 * k * k / (1.5 * 1.5));
    sum += kernel[k + r];
  }
  for (double& k : kernel)
  {
    k /= sum;
  }
  std::vector<double> tmp(in.size()), out(in.size());
  for (int j = 0; j < h; ++j)
  {
    for (int i = 0; i < w; ++i)
    {
      double acc = 0.0;
      for (int k = -r; k <= r; ++k)
      {
        const int ii = std::min(w - 1, std::max(0, i + k));
        acc += kernel[k + r] * in[static_cast<std::size_t>(j) * w + ii];
      }
      tmp[static_cast<std::size_t>(j) * w + i] = acc;
    }
  }
  for (int j = 0; j < h; ++j)
  {
    for (int i = 0; i < w; ++i)
    {
      double acc = 0.0;
      for (int k = -r; k <= r; ++k)
      {
        const int jj = std::min(h - 1, std::max(0, j + k));
        acc += kernel[k + r] * tmp[static_cast<std::size_t>(jj) * w + i];
      }
      out[static_cast<std::size_t>(j) * w + i] = acc;
    }
  }
  return out;
}

double SSIM(const Image& a, const Image& b)
{
  const int w = a.Width, h = a.Height;
  const std::vector<double> x = Luminance(a), y = Luminance(b);
  std::vector<double> xx(x.size()), yy(x.size()), xy(x.size());
  for (std::size_t p = 0; p < x.size(); ++p)
  {
    xx[p] = x[p] * x[p];
    yy[p] = y[p] * y[p];
    xy[p] = x[p] * y[p];
  }
  const std::vector<double> mx = Blur(x, w, h), my = Blur(y, w, h);
  const std::vector<double> sxx = Blur(xx, w, h), syy = Blur(yy, w, h), sxy = Blur(xy, w, h);
  const double c1 = 0.01 * 0.01, c2 = 0.03 * 0.03;
  double sum = 0.0;
  for (std::size_t p = 0; p < x.size(); ++p)
  {
    const double vx = std::max(0.0, sxx[p] - mx[p] * mx[p]);
    const double vy = std::max(0.0, syy[p] - my[p] * my[p]);
    const double cxy = sxy[p] - mx[p] * my[p];
    sum += ((2 * mx[p] * my[p] + c1) * (2 * cxy + c2)) /
      ((mx[p] * mx[p] + my[p] * my[p] + c1) * (vx + vy + c2));
  }
  return x.empty() ? 1.0 : sum / static_cast<double>(x.size());
}
} // namespace

bool CompareImagesUnguarded(const Image& a, const Image& b, ImageDifference& result,
  std::string& error, Image* difference, double differenceGain)
{
  if (a.Width != b.Width || a.Height != b.Height)
  {
    error = "image sizes differ: " + std::to_string(a.Width) + "x" + std::to_string(a.Height) +
      " against " + std::to_string(b.Width) + "x" + std::to_string(b.Height);
    return false;
  }
  if (a.Width <= 0 || a.Height <= 0 || a.Channels <= 0 || b.Channels <= 0)
  {
    error = "empty image";
    return false;
  }
  const int ca = ColorChannels(a), cb = ColorChannels(b);
  const int channels = std::max(ca, cb);
  const std::size_t n = static_cast<std::size_t>(a.Width) * a.Height;
  double sq = 0.0, maxAbs = 0.0;
  if (difference)
  {
    difference->Width = a.Width;
    difference->Height = a.Height;
    difference->Channels = 3;
    difference->Pixels.assign(n * 3, 0.0f);
  }
  for (std::size_t p = 0; p < n; ++p)
  {
    for (int c = 0; c < channels; ++c)
    {
      const double va = a.Pixels[p * a.Channels + std::min(c, ca - 1)];
      const double vb = b.Pixels[p * b.Channels + std::min(c, cb - 1)];
      const double d = std::isfinite(va) && std::isfinite(vb) ? std::abs(va - vb) : 1.0;
      sq += d * d;
      maxAbs = std::max(maxAbs, d);
      if (difference)
      {
        difference->Pixels[p * 3 + std::min(c, 2)] =
          static_cast<float>(std::min(1.0, d * differenceGain));
      }
    }
  }
  result.Pixels = static_cast<std::int64_t>(n);
  result.RMSE = std::sqrt(sq / static_cast<double>(n * channels));
  result.MaxAbs = maxAbs;
  result.PSNR = result.RMSE > 0.0 ? 20.0 * std::log10(1.0 / result.RMSE)
                                  : std::numeric_limits<double>::infinity();
  result.SSIM = SSIM(a, b);
  return true;
}

} // namespace

bool ReadImage(const std::string& path, Image& image, std::string& error)
{
  return Guarded("cannot read '" + path + "'", error,
    [&]() { return ReadImageUnguarded(path, image, error); });
}

bool WriteImage(const std::string& path, const Image& image, std::string& error)
{
  return Guarded("cannot write '" + path + "'", error,
    [&]() { return WriteImageUnguarded(path, image, error); });
}

bool CompareImages(const Image& a, const Image& b, ImageDifference& result, std::string& error,
  Image* difference, double differenceGain)
{
  return Guarded("cannot compare the images", error,
    [&]() { return CompareImagesUnguarded(a, b, result, error, difference, differenceGain); });
}

} // namespace tetracast
