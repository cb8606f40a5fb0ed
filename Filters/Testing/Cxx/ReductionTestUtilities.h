// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file ReductionTestUtilities.h
 * @brief Shared by the reduction core test, its benchmark and the stability suite (VTK-free):
 * a volume that owns its voxels, the bundled real volumes read from Testing/Data, a std::thread
 * ParallelFor with a fixed split, and the orientation determinant.
 */
#ifndef tetracast_ReductionTestUtilities_h
#define tetracast_ReductionTestUtilities_h

#include "AdaptiveReduction.h"

#include <cstdint>
#include <fstream>
#include <functional>
#include <iterator>
#include <string>
#include <thread>
#include <vector>

namespace tetracast
{
namespace rtest
{

/// A volume that owns its voxels (x fastest); Grid() is the core's view of it.
struct TestVolume
{
  std::string Name;
  int Dims[3] = { 0, 0, 0 };
  double Spacing[3] = { 1, 1, 1 };
  double Origin[3] = { 0, 0, 0 };
  std::vector<float> V;
  VolumeGrid Grid() const
  {
    VolumeGrid g;
    for (int a = 0; a < 3; ++a)
    {
      g.Dims[a] = this->Dims[a];
      g.Spacing[a] = this->Spacing[a];
      g.Origin[a] = this->Origin[a];
    }
    g.Values = this->V.empty() ? nullptr : this->V.data();
    return g;
  }
};

/// nx x ny x nz voxels of f(i, j, k).
inline TestVolume MakeVolume(int nx, int ny, int nz, const std::function<double(int, int, int)>& f)
{
  TestVolume v;
  v.Dims[0] = nx;
  v.Dims[1] = ny;
  v.Dims[2] = nz;
  v.V.resize(static_cast<std::size_t>(nx) * ny * nz);
  for (int k = 0; k < nz; ++k)
  {
    for (int j = 0; j < ny; ++j)
    {
      for (int i = 0; i < nx; ++i)
      {
        v.V[i + static_cast<std::size_t>(nx) * (j + static_cast<std::size_t>(ny) * k)] =
          static_cast<float>(f(i, j, k));
      }
    }
  }
  return v;
}

inline std::vector<unsigned char> ReadFile(const std::string& path)
{
  std::ifstream in(path, std::ios::binary);
  return std::vector<unsigned char>(
    (std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

/// Testing/Data/brainsmall.den: 128x128x84 uint8 after a 62-byte header.
inline bool LoadBrain(const std::string& dir, TestVolume& v)
{
  const auto buf = ReadFile(dir + "/brainsmall.den");
  const std::size_t n = 128 * 128 * 84;
  if (buf.size() < 62 + n)
  {
    return false;
  }
  v.Name = "brainsmall 128x128x84";
  v.Dims[0] = v.Dims[1] = 128;
  v.Dims[2] = 84;
  v.V.assign(buf.begin() + 62, buf.begin() + 62 + n);
  return true;
}

/// Testing/Data/headsq/quarter.1..93: 64x64 uint16 little endian per slice, spacing 3.2x3.2x1.5.
inline bool LoadHead(const std::string& dir, TestVolume& v)
{
  v.Name = "headsq 64x64x93";
  v.Dims[0] = v.Dims[1] = 64;
  v.Dims[2] = 93;
  v.Spacing[0] = v.Spacing[1] = 3.2;
  v.Spacing[2] = 1.5;
  v.V.resize(64 * 64 * 93);
  for (int k = 0; k < 93; ++k)
  {
    const auto buf = ReadFile(dir + "/headsq/quarter." + std::to_string(k + 1));
    if (buf.size() < 64 * 64 * 2)
    {
      return false;
    }
    for (int i = 0; i < 64 * 64; ++i)
    {
      v.V[64 * 64 * k + i] = static_cast<float>(buf[2 * i] | (buf[2 * i + 1] << 8));
    }
  }
  return true;
}

/// Testing/Data/ironProt.vtk: legacy structured points, 68^3 uint8 after LOOKUP_TABLE.
inline bool LoadIron(const std::string& dir, TestVolume& v)
{
  const auto buf = ReadFile(dir + "/ironProt.vtk");
  const std::string s(buf.begin(), buf.end());
  const std::size_t p = s.find("LOOKUP_TABLE");
  if (p == std::string::npos)
  {
    return false;
  }
  const std::size_t start = s.find('\n', p) + 1;
  const std::size_t n = 68 * 68 * 68;
  if (buf.size() < start + n)
  {
    return false;
  }
  v.Name = "ironProt 68^3";
  v.Dims[0] = v.Dims[1] = v.Dims[2] = 68;
  v.V.assign(buf.begin() + start, buf.begin() + start + n);
  return true;
}

/// A std::thread ParallelFor that cuts [0, n) into exactly @a threads pieces (the calling
/// thread runs the first): results must not depend on the split.
inline ParallelFor ThreadedFor(int threads)
{
  return
    [threads](
      std::int64_t n, std::int64_t, const std::function<void(std::int64_t, std::int64_t)>& body)
  {
    std::vector<std::thread> th;
    for (int c = 1; c < threads; ++c)
    {
      const std::int64_t b = n * c / threads, e = n * (c + 1) / threads;
      if (e > b)
      {
        th.emplace_back([&body, b, e]() { body(b, e); });
      }
    }
    if (n / threads > 0)
    {
      body(0, n / threads);
    }
    for (auto& t : th)
    {
      t.join();
    }
  };
}

/// Value at local coordinates (x, y, z) in [0,1]^3 of a cube cut into 5 tetrahedra as
/// vtkDataSetTriangleFilter cuts image data (vtkVoxel::Triangulate): corners 100, 010, 001, 111
/// cut off around the tetrahedron (000, 110, 011, 101). @a corner(ox, oy, oz) gives the corner
/// values; odd cubes (the mirror image in x) are the caller's: mirror x and the corners.
template <class Corner>
double FiveTetValue(double x, double y, double z, const Corner& corner)
{
  if (x - y - z > 0.0)
  {
    return (x - y - z) * corner(1, 0, 0) + (1.0 - x) * corner(0, 0, 0) + y * corner(1, 1, 0) +
      z * corner(1, 0, 1);
  }
  if (y - x - z > 0.0)
  {
    return (y - x - z) * corner(0, 1, 0) + (1.0 - y) * corner(0, 0, 0) + x * corner(1, 1, 0) +
      z * corner(0, 1, 1);
  }
  if (z - x - y > 0.0)
  {
    return (z - x - y) * corner(0, 0, 1) + (1.0 - z) * corner(0, 0, 0) + x * corner(1, 0, 1) +
      y * corner(0, 1, 1);
  }
  if (x + y + z > 2.0)
  {
    return (x + y + z - 2.0) * corner(1, 1, 1) + (1.0 - x) * corner(0, 1, 1) +
      (1.0 - y) * corner(1, 0, 1) + (1.0 - z) * corner(1, 1, 0);
  }
  const double hs = 0.5 * (x + y + z);
  return (1.0 - hs) * corner(0, 0, 0) + (hs - z) * corner(1, 1, 0) + (hs - x) * corner(0, 1, 1) +
    (hs - y) * corner(1, 0, 1);
}

/// Six times the signed volume of the tetrahedron (a, b, c, d).
inline double Orient6(const double* a, const double* b, const double* c, const double* d)
{
  const double u[3] = { b[0] - a[0], b[1] - a[1], b[2] - a[2] };
  const double v[3] = { c[0] - a[0], c[1] - a[1], c[2] - a[2] };
  const double w[3] = { d[0] - a[0], d[1] - a[1], d[2] - a[2] };
  return u[0] * (v[1] * w[2] - v[2] * w[1]) - u[1] * (v[0] * w[2] - v[2] * w[0]) +
    u[2] * (v[0] * w[1] - v[1] * w[0]);
}

} // namespace rtest
} // namespace tetracast

#endif
