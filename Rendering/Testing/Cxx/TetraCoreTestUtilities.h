// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file TetraCoreTestUtilities.h
 * @brief Helpers for the VTK-free ray-caster tests and benchmark: Kuhn-subdivided box meshes,
 * cameras (InverseViewProjection for perspective and orthographic views), a std::thread
 * ParallelFor, ray/box clipping for analytic path lengths, and image comparisons.
 */
#ifndef tetracast_TetraCoreTestUtilities_h
#define tetracast_TetraCoreTestUtilities_h

#include "TetraRayCaster.h"

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <functional>
#include <limits>
#include <thread>
#include <vector>

namespace tetracast
{
namespace test
{

struct Mesh
{
  std::vector<double> Points;
  std::vector<std::int64_t> Tets;
  std::vector<double> Scalars;

  TetMeshInput Input() const
  {
    TetMeshInput in;
    in.NumberOfPoints = static_cast<std::int64_t>(this->Points.size() / 3);
    in.Points = this->Points.data();
    in.NumberOfTets = static_cast<std::int64_t>(this->Tets.size() / 4);
    in.Tets = this->Tets.data();
    in.Scalars = this->Scalars.data();
    return in;
  }

  /// Appends another mesh (disconnected pieces, non-conforming joins).
  void Append(const Mesh& other)
  {
    const std::int64_t base = static_cast<std::int64_t>(this->Points.size() / 3);
    this->Points.insert(this->Points.end(), other.Points.begin(), other.Points.end());
    this->Scalars.insert(this->Scalars.end(), other.Scalars.begin(), other.Scalars.end());
    for (std::int64_t id : other.Tets)
    {
      this->Tets.push_back(id + base);
    }
  }
};

/// n[0] x n[1] x n[2] cubes of edge h from origin, each split into the 6 Kuhn tetrahedra around
/// its main diagonal (a conforming subdivision). keep(i, j, k) may omit cubes.
inline Mesh MakeKuhnBox(const int n[3],
  const double origin[3],
  double h,
  const std::function<double(double, double, double)>& field,
  const std::function<bool(int, int, int)>& keep = nullptr)
{
  Mesh m;
  const int nx = n[0] + 1, ny = n[1] + 1, nz = n[2] + 1;
  for (int k = 0; k < nz; ++k)
  {
    for (int j = 0; j < ny; ++j)
    {
      for (int i = 0; i < nx; ++i)
      {
        const double p[3] = { origin[0] + i * h, origin[1] + j * h, origin[2] + k * h };
        m.Points.insert(m.Points.end(), p, p + 3);
        m.Scalars.push_back(field(p[0], p[1], p[2]));
      }
    }
  }
  auto id = [&](int i, int j, int k) { return static_cast<std::int64_t>(i + nx * (j + ny * k)); };
  static const int perms[6][3] = {
    { 0, 1, 2 }, { 0, 2, 1 }, { 1, 0, 2 }, { 1, 2, 0 }, { 2, 0, 1 }, { 2, 1, 0 }
  };
  for (int k = 0; k < n[2]; ++k)
  {
    for (int j = 0; j < n[1]; ++j)
    {
      for (int i = 0; i < n[0]; ++i)
      {
        if (keep && !keep(i, j, k))
        {
          continue;
        }
        for (const auto& p : perms)
        {
          int c[3] = { i, j, k };
          m.Tets.push_back(id(c[0], c[1], c[2]));
          for (int s = 0; s < 3; ++s)
          {
            ++c[p[s]];
            m.Tets.push_back(id(c[0], c[1], c[2]));
          }
        }
      }
    }
  }
  return m;
}

// ----- 4x4 matrices, row-major, column vectors -----
using Mat4 = std::array<double, 16>;

inline Mat4 Multiply(const Mat4& a, const Mat4& b)
{
  Mat4 c{};
  for (int r = 0; r < 4; ++r)
  {
    for (int k = 0; k < 4; ++k)
    {
      double s = 0.0;
      for (int q = 0; q < 4; ++q)
      {
        s += a[4 * r + q] * b[4 * q + k];
      }
      c[4 * r + k] = s;
    }
  }
  return c;
}

/// Gauss-Jordan inverse with partial pivoting.
inline Mat4 Inverse(const Mat4& m)
{
  double a[4][8];
  for (int r = 0; r < 4; ++r)
  {
    for (int c = 0; c < 4; ++c)
    {
      a[r][c] = m[4 * r + c];
      a[r][c + 4] = r == c ? 1.0 : 0.0;
    }
  }
  for (int c = 0; c < 4; ++c)
  {
    int piv = c;
    for (int r = c + 1; r < 4; ++r)
    {
      if (std::fabs(a[r][c]) > std::fabs(a[piv][c]))
      {
        piv = r;
      }
    }
    for (int q = 0; q < 8; ++q)
    {
      std::swap(a[c][q], a[piv][q]);
    }
    const double inv = 1.0 / a[c][c];
    for (int q = 0; q < 8; ++q)
    {
      a[c][q] *= inv;
    }
    for (int r = 0; r < 4; ++r)
    {
      if (r != c)
      {
        const double f = a[r][c];
        for (int q = 0; q < 8; ++q)
        {
          a[r][q] -= f * a[c][q];
        }
      }
    }
  }
  Mat4 out{};
  for (int r = 0; r < 4; ++r)
  {
    for (int c = 0; c < 4; ++c)
    {
      out[4 * r + c] = a[r][c + 4];
    }
  }
  return out;
}

struct Camera
{
  double Eye[3] = { 0.0, 0.0, 5.0 };
  double Focal[3] = { 0.0, 0.0, 0.0 };
  double Up[3] = { 0.0, 1.0, 0.0 };
  bool Parallel = false;
  double ViewAngle = 30.0;    ///< degrees, perspective
  double ParallelScale = 1.0; ///< half height, orthographic
  double Near = 0.1, Far = 100.0;
};

/// A perspective camera at @a eye looking at @a focal (up +y).
inline Camera LookAt(
  const std::array<double, 3>& eye, const std::array<double, 3>& focal, double viewAngle = 30.0)
{
  Camera cam;
  std::copy(eye.begin(), eye.end(), cam.Eye);
  std::copy(focal.begin(), focal.end(), cam.Focal);
  cam.ViewAngle = viewAngle;
  return cam;
}

/// OpenGL-style view and projection (as vtkCamera builds them), inverted.
inline void SetCamera(const Camera& cam, int width, int height, RenderSettings& s)
{
  double f[3], r[3], u[3];
  for (int k = 0; k < 3; ++k)
  {
    f[k] = cam.Focal[k] - cam.Eye[k];
  }
  auto normalize = [](double v[3])
  {
    const double l = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    v[0] /= l;
    v[1] /= l;
    v[2] /= l;
  };
  normalize(f);
  r[0] = f[1] * cam.Up[2] - f[2] * cam.Up[1];
  r[1] = f[2] * cam.Up[0] - f[0] * cam.Up[2];
  r[2] = f[0] * cam.Up[1] - f[1] * cam.Up[0];
  normalize(r);
  u[0] = r[1] * f[2] - r[2] * f[1];
  u[1] = r[2] * f[0] - r[0] * f[2];
  u[2] = r[0] * f[1] - r[1] * f[0];
  Mat4 view{};
  for (int k = 0; k < 3; ++k)
  {
    view[k] = r[k];
    view[4 + k] = u[k];
    view[8 + k] = -f[k];
  }
  view[3] = -(r[0] * cam.Eye[0] + r[1] * cam.Eye[1] + r[2] * cam.Eye[2]);
  view[7] = -(u[0] * cam.Eye[0] + u[1] * cam.Eye[1] + u[2] * cam.Eye[2]);
  view[11] = f[0] * cam.Eye[0] + f[1] * cam.Eye[1] + f[2] * cam.Eye[2];
  view[15] = 1.0;
  const double aspect = static_cast<double>(width) / height;
  const double n = cam.Near, fa = cam.Far;
  Mat4 proj{};
  if (cam.Parallel)
  {
    const double t = cam.ParallelScale, rr = t * aspect;
    proj[0] = 1.0 / rr;
    proj[5] = 1.0 / t;
    proj[10] = -2.0 / (fa - n);
    proj[11] = -(fa + n) / (fa - n);
    proj[15] = 1.0;
  }
  else
  {
    const double t = n * std::tan(0.5 * cam.ViewAngle * 3.14159265358979323846 / 180.0),
                 rr = t * aspect;
    proj[0] = n / rr;
    proj[5] = n / t;
    proj[10] = -(fa + n) / (fa - n);
    proj[11] = -2.0 * fa * n / (fa - n);
    proj[14] = -1.0;
  }
  const Mat4 inv = Inverse(Multiply(proj, view));
  std::copy(inv.begin(), inv.end(), s.InverseViewProjection);
  s.Width = width;
  s.Height = height;
}

/// The pixel ray exactly as the core defines it: near-plane point and unit direction.
inline bool PixelRay(const RenderSettings& s, int i, int j, double o[3], double d[3], double& len)
{
  auto unproject = [&](double z, double out[3])
  {
    const double x = 2.0 * (i + 0.5) / s.Width - 1.0, y = 2.0 * (j + 0.5) / s.Height - 1.0;
    double v[4];
    for (int r = 0; r < 4; ++r)
    {
      const double* M = s.InverseViewProjection;
      v[r] = M[4 * r] * x + M[4 * r + 1] * y + M[4 * r + 2] * z + M[4 * r + 3];
    }
    for (int k = 0; k < 3; ++k)
    {
      out[k] = v[k] / v[3];
    }
  };
  double f[3];
  unproject(-1.0, o);
  unproject(1.0, f);
  len = std::sqrt(
    (f[0] - o[0]) * (f[0] - o[0]) + (f[1] - o[1]) * (f[1] - o[1]) + (f[2] - o[2]) * (f[2] - o[2]));
  for (int k = 0; k < 3; ++k)
  {
    d[k] = (f[k] - o[k]) / len;
  }
  return len > 0.0;
}

/// Length of the ray segment [0, tmax] inside an axis-aligned box (slab method).
inline double ClipLength(const double o[3],
  const double d[3],
  double tmax,
  const double lo[3],
  const double hi[3],
  double* tin = nullptr)
{
  double t0 = 0.0, t1 = tmax;
  for (int k = 0; k < 3; ++k)
  {
    if (d[k] == 0.0)
    {
      if (o[k] < lo[k] || o[k] > hi[k])
      {
        return 0.0;
      }
      continue;
    }
    double a = (lo[k] - o[k]) / d[k], b = (hi[k] - o[k]) / d[k];
    if (a > b)
    {
      std::swap(a, b);
    }
    t0 = std::max(t0, a);
    t1 = std::min(t1, b);
  }
  if (tin)
  {
    *tin = t0;
  }
  return t1 > t0 ? t1 - t0 : 0.0;
}

/// A std::thread ParallelFor: chunks handed out dynamically (so the split varies from run to
/// run), which is exactly what the output must not depend on.
inline ParallelFor ThreadFor(int threads)
{
  return [threads](std::int64_t n,
           std::int64_t grain,
           const std::function<void(std::int64_t, std::int64_t)>& body)
  {
    std::atomic<std::int64_t> next(0);
    const std::int64_t g = std::max<std::int64_t>(1, grain);
    auto worker = [&]()
    {
      for (;;)
      {
        const std::int64_t b = next.fetch_add(g);
        if (b >= n)
        {
          return;
        }
        body(b, std::min(n, b + g));
      }
    };
    std::vector<std::thread> pool;
    for (int t = 1; t < threads; ++t)
    {
      pool.emplace_back(worker);
    }
    worker();
    for (auto& th : pool)
    {
      th.join();
    }
  };
}

inline double RmsDifference(const std::vector<float>& a, const std::vector<float>& b)
{
  double s = 0.0;
  for (std::size_t i = 0; i < a.size(); ++i)
  {
    s += (double(a[i]) - b[i]) * (double(a[i]) - b[i]);
  }
  return std::sqrt(s / std::max<std::size_t>(1, a.size()));
}

inline double MaxDifference(const std::vector<float>& a, const std::vector<float>& b)
{
  double s = 0.0;
  for (std::size_t i = 0; i < a.size(); ++i)
  {
    s = std::max(s, std::fabs(double(a[i]) - b[i]));
  }
  return s;
}

} // namespace test
} // namespace tetracast

#endif
