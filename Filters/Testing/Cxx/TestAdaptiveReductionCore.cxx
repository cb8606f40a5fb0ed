// SPDX-License-Identifier: BSD-3-Clause
/**
 * Tests of the VTK-free adaptive reduction core (tetracast::ReduceVolume): mesh validity
 * (conforming, positive, tiling the box), the L2 fit against sampling, adaptivity, stop criteria,
 * thread-split independence, bad input, the TetGen strategy, empty-cell omission, abort and
 * progress. Plain C++; returns nonzero on failure. Optional argument: the data directory
 * (default ../shared/data relative to the repository, i.e. /work/shared/data).
 */
#include "AdaptiveReduction.h"
#include "EdgeFlips.h"
#include "SimdKernels.h"
#include "ReductionTestUtilities.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <limits>
#include <map>
#include <new>
#include <string>
#include <thread>
#include <vector>

using namespace tetracast;

namespace
{
int Failures = 0;

void Check(bool ok, const char* what, const std::string& detail = std::string())
{
  std::printf(
    "[%s] %s%s%s\n", ok ? "PASS" : "FAIL", what, detail.empty() ? "" : ": ", detail.c_str());
  if (!ok)
  {
    ++Failures;
  }
}

std::string Num(double v)
{
  char b[64];
  std::snprintf(b, sizeof(b), "%.6g", v);
  return b;
}

using rtest::Orient6;
using rtest::ThreadedFor;
using Volume = rtest::TestVolume;

struct MeshReport
{
  bool PositiveVolumes = true;
  bool FacesAtMostTwice = true;
  bool InteriorFacesOpposite = true;
  bool BoundaryOnBox = true;
  bool NoUnusedPoints = true;
  bool FiniteValues = true;
  double Volume = 0, BoundaryArea = 0, MinVolume = 1e300;
  std::size_t BoundaryFaces = 0;
};

/// Conformity: every face of a cell appears at most twice, interior faces with opposite
/// orientation (a face split on one side only would appear once inside the box); boundary faces
/// on the box surface; volumes positive and summing to the box.
MeshReport Validate(const ReductionResult& r, const Volume& vol)
{
  MeshReport m;
  const std::size_t nt = r.Tets.size() / 4;
  const std::size_t np = r.Points.size() / 3;
  std::map<std::array<std::int64_t, 3>, std::vector<int>> faces; // sorted ids -> signs
  std::vector<char> used(np, 0);
  static const int F[4][3] = { { 1, 2, 3 }, { 0, 3, 2 }, { 0, 1, 3 }, { 0, 2, 1 } };
  for (std::size_t t = 0; t < nt; ++t)
  {
    const std::int64_t* v = &r.Tets[4 * t];
    const double* P[4];
    for (int i = 0; i < 4; ++i)
    {
      P[i] = &r.Points[3 * v[i]];
      used[v[i]] = 1;
    }
    const double vol6 = Orient6(P[0], P[1], P[2], P[3]);
    m.MinVolume = std::min(m.MinVolume, vol6 / 6.0);
    if (!(vol6 > 0.0))
    {
      m.PositiveVolumes = false;
    }
    m.Volume += vol6 / 6.0;
    for (int f = 0; f < 4; ++f)
    {
      std::array<std::int64_t, 3> k = { v[F[f][0]], v[F[f][1]], v[F[f][2]] };
      // Sign of the cyclic order after sorting tells the face's orientation.
      int sign = 1;
      for (int a = 0; a < 2; ++a)
      {
        for (int b = 0; b < 2 - a; ++b)
        {
          if (k[b] > k[b + 1])
          {
            std::swap(k[b], k[b + 1]);
            sign = -sign;
          }
        }
      }
      faces[k].push_back(sign);
    }
  }
  double lo[3], hi[3];
  for (int a = 0; a < 3; ++a)
  {
    lo[a] = vol.Origin[a];
    hi[a] = vol.Origin[a] + (vol.Dims[a] - 1) * vol.Spacing[a];
  }
  for (const auto& kv : faces)
  {
    if (kv.second.size() > 2)
    {
      m.FacesAtMostTwice = false;
    }
    else if (kv.second.size() == 2)
    {
      if (kv.second[0] == kv.second[1])
      {
        m.InteriorFacesOpposite = false;
      }
    }
    else
    {
      ++m.BoundaryFaces;
      const double* a = &r.Points[3 * kv.first[0]];
      const double* b = &r.Points[3 * kv.first[1]];
      const double* c = &r.Points[3 * kv.first[2]];
      const double u[3] = { b[0] - a[0], b[1] - a[1], b[2] - a[2] };
      const double w[3] = { c[0] - a[0], c[1] - a[1], c[2] - a[2] };
      const double n[3] = {
        u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2], u[0] * w[1] - u[1] * w[0]
      };
      m.BoundaryArea += 0.5 * std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
      bool onBox = false;
      for (int ax = 0; ax < 3 && !onBox; ++ax)
      {
        const double tol = 1e-9 * (hi[ax] - lo[ax] + 1.0);
        for (double plane : { lo[ax], hi[ax] })
        {
          if (std::fabs(a[ax] - plane) < tol && std::fabs(b[ax] - plane) < tol &&
            std::fabs(c[ax] - plane) < tol)
          {
            onBox = true;
          }
        }
      }
      if (!onBox)
      {
        m.BoundaryOnBox = false;
      }
    }
  }
  for (char u : used)
  {
    if (!u)
    {
      m.NoUnusedPoints = false;
    }
  }
  for (float v : r.PointValues)
  {
    if (!std::isfinite(v))
    {
      m.FiniteValues = false;
    }
  }
  for (float v : r.CellError)
  {
    if (!std::isfinite(v))
    {
      m.FiniteValues = false;
    }
  }
  return m;
}

void CheckValidMesh(const char* name, const ReductionResult& r, const Volume& vol, bool convex)
{
  const MeshReport m = Validate(r, vol);
  const std::string n(name);
  Check(m.PositiveVolumes, (n + ": all cell volumes positive").c_str(), "min " + Num(m.MinVolume));
  Check(m.FacesAtMostTwice && m.InteriorFacesOpposite,
    (n + ": every face shared by at most two cells, with opposite orientation").c_str());
  Check(m.NoUnusedPoints && m.FiniteValues, (n + ": no unused points, finite values").c_str());
  Check(r.CellLevel.size() == r.Tets.size() / 4 && r.CellError.size() == r.Tets.size() / 4 &&
      r.PointValues.size() == r.Points.size() / 3,
    (n + ": array sizes consistent").c_str());
  if (convex)
  {
    double ext[3], boxV = 1.0;
    for (int a = 0; a < 3; ++a)
    {
      ext[a] = (vol.Dims[a] - 1) * vol.Spacing[a];
      boxV *= ext[a];
    }
    const double boxA = 2.0 * (ext[0] * ext[1] + ext[1] * ext[2] + ext[0] * ext[2]);
    Check(m.BoundaryOnBox,
      (n + ": every unpaired face lies on the box surface").c_str(),
      std::to_string(m.BoundaryFaces) + " boundary faces");
    Check(std::fabs(m.BoundaryArea - boxA) < 1e-9 * boxA,
      (n + ": boundary faces tile the box surface").c_str(),
      "area " + Num(m.BoundaryArea) + " vs " + Num(boxA));
    Check(std::fabs(m.Volume - boxV) < 1e-9 * boxV,
      (n + ": volumes sum to the box volume").c_str(),
      Num(m.Volume) + " vs " + Num(boxV));
  }
}

/// Uniform baseline as a VTK user builds it: vtkImageResample (linear) to an m[0] x m[1] x m[2]
/// lattice spanning the box, then vtkDataSetTriangleFilter (5 tetrahedra per cube), values
/// sampled; RMS error over all voxels relative to the range (checked against VTK itself with
/// vtkProbeFilter: identical to 4 digits). Returns the number of tetrahedra in @a count.
double UniformVtkError(const Volume& v, const int m[3], std::int64_t& count)
{
  const int* d = v.Dims;
  auto at = [&](int i, int j, int k)
  {
    return static_cast<double>(
      v.V[i + static_cast<std::size_t>(d[0]) * (j + static_cast<std::size_t>(d[1]) * k)]);
  };
  auto trilinear = [&](double x, double y, double z)
  {
    const double c[3] = { x, y, z };
    int i0[3];
    double t[3];
    for (int a = 0; a < 3; ++a)
    {
      i0[a] = std::min(static_cast<int>(c[a]), d[a] - 2);
      t[a] = c[a] - i0[a];
    }
    double s = 0;
    for (int q = 0; q < 8; ++q)
    {
      const int di = q & 1, dj = (q >> 1) & 1, dk = (q >> 2) & 1;
      s += (di ? t[0] : 1 - t[0]) * (dj ? t[1] : 1 - t[1]) * (dk ? t[2] : 1 - t[2]) *
        at(i0[0] + di, i0[1] + dj, i0[2] + dk);
    }
    return s;
  };
  double h[3];
  for (int a = 0; a < 3; ++a)
  {
    h[a] = static_cast<double>(d[a] - 1) / (m[a] - 1);
  }
  std::vector<double> s(static_cast<std::size_t>(m[0]) * m[1] * m[2]);
  for (int k = 0; k < m[2]; ++k)
  {
    for (int j = 0; j < m[1]; ++j)
    {
      for (int i = 0; i < m[0]; ++i)
      {
        s[i + static_cast<std::size_t>(m[0]) * (j + static_cast<std::size_t>(m[1]) * k)] =
          trilinear(std::min(i * h[0], d[0] - 1.0),
            std::min(j * h[1], d[1] - 1.0),
            std::min(k * h[2], d[2] - 1.0));
      }
    }
  }
  count = 5LL * (m[0] - 1) * (m[1] - 1) * (m[2] - 1);
  double fmin = 1e300, fmax = -1e300;
  for (float f : v.V)
  {
    fmin = std::min(fmin, static_cast<double>(f));
    fmax = std::max(fmax, static_cast<double>(f));
  }
  double sse = 0;
  for (int k = 0; k < d[2]; ++k)
  {
    for (int j = 0; j < d[1]; ++j)
    {
      for (int i = 0; i < d[0]; ++i)
      {
        const int ijk[3] = { i, j, k };
        int c[3];
        double u[3];
        for (int a = 0; a < 3; ++a)
        {
          const double t = ijk[a] / h[a];
          c[a] = std::min(static_cast<int>(t), m[a] - 2);
          u[a] = t - c[a];
        }
        // vtkDataSetTriangleFilter on image data: 5 tetrahedra per cube (vtkVoxel::Triangulate);
        // even cubes (i+j+k) cut off the corners 100, 010, 001, 111 around the tetrahedron
        // (000, 110, 011, 101), odd cubes are the mirror image in x, so faces match.
        auto sv = [&](int ox, int oy, int oz)
        {
          const bool odd = ((c[0] + c[1] + c[2]) & 1) != 0;
          return s[(c[0] + (odd ? 1 - ox : ox)) +
            static_cast<std::size_t>(m[0]) *
              ((c[1] + oy) + static_cast<std::size_t>(m[1]) * (c[2] + oz))];
        };
        const bool odd = ((c[0] + c[1] + c[2]) & 1) != 0;
        const double x = odd ? 1.0 - u[0] : u[0], y = u[1], z = u[2];
        const double val = rtest::FiveTetValue(x, y, z, sv);
        const double e = val - at(i, j, k);
        sse += e * e;
      }
    }
  }
  return std::sqrt(sse / v.V.size()) / (fmax - fmin);
}

/// One relocation sweep must lower the error on the synthetic steps at least by this factor.
constexpr double RelocGain1 = 0.75; // measured 0.69 (sphere), 0.64 (plane)
/// Three rounds of edge flips must lower the error on the synthetic steps at least by this factor,
/// without and with one relocation sweep after them.
constexpr double FlipGain0 = 0.93; // measured 0.87 (sphere), 0.88 (plane)
constexpr double CollapseGain = 0.9; // measured 0.81 (sphere), 0.69 (plane)
constexpr double FlipGain1 = 0.99; // measured 0.954 (sphere), 0.987 (plane; 0.98 with 3 descent steps)

/// Smallest mean-ratio quality of the result's cells.
double MinMeanRatio(const ReductionResult& r)
{
  double q = 1.0;
  for (std::size_t t = 0; t < r.Tets.size() / 4; ++t)
  {
    const double* P[4];
    for (int i = 0; i < 4; ++i)
    {
      P[i] = &r.Points[3 * r.Tets[4 * t + i]];
    }
    double l2 = 0.0;
    for (int i = 0; i < 4; ++i)
    {
      for (int j = i + 1; j < 4; ++j)
      {
        for (int a = 0; a < 3; ++a)
        {
          l2 += (P[i][a] - P[j][a]) * (P[i][a] - P[j][a]);
        }
      }
    }
    const double v3 = 0.5 * std::fabs(Orient6(P[0], P[1], P[2], P[3]));
    q = std::min(q, 12.0 * std::cbrt(v3 * v3) / l2);
  }
  return q;
}

/// Smallest sine of all dihedral angles: sin at edge ij = 6 V l_ij / (4 A_k A_l).
double MinDihedralSine(const ReductionResult& r)
{
  double lo = 1.0;
  for (std::size_t t = 0; t < r.Tets.size() / 4; ++t)
  {
    const double* P[4];
    for (int i = 0; i < 4; ++i)
    {
      P[i] = &r.Points[3 * r.Tets[4 * t + i]];
    }
    double area2[4]; // |doubled-area normal| of the face opposite k
    for (int k = 0; k < 4; ++k)
    {
      const double* a = P[(k + 1) % 4];
      const double* b = P[(k + 2) % 4];
      const double* c = P[(k + 3) % 4];
      const double u[3] = { b[0] - a[0], b[1] - a[1], b[2] - a[2] };
      const double w[3] = { c[0] - a[0], c[1] - a[1], c[2] - a[2] };
      const double n[3] = { u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2],
        u[0] * w[1] - u[1] * w[0] };
      area2[k] = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    }
    const double det = std::fabs(Orient6(P[0], P[1], P[2], P[3]));
    for (int i = 0; i < 4; ++i)
    {
      for (int j = i + 1; j < 4; ++j)
      {
        int k = -1, l = -1;
        for (int m = 0; m < 4; ++m)
        {
          if (m != i && m != j)
          {
            (k < 0 ? k : l) = m;
          }
        }
        double e2 = 0.0;
        for (int a = 0; a < 3; ++a)
        {
          e2 += (P[i][a] - P[j][a]) * (P[i][a] - P[j][a]);
        }
        lo = std::min(lo, det * std::sqrt(e2) / (area2[k] * area2[l]));
      }
    }
  }
  return lo;
}

/// A hand-built mesh for FlipEdges(): lattice points of the cells' union as voxels (each owned
/// by the first cell containing it), values from @a field (already in [0, 1]), vertex values
/// @a u. Returns the SSE of the mesh against its voxels.
struct FlipCase
{
  detail::LeafMesh Mesh;
  detail::VoxelSet Vox;
  std::vector<double> U;
};

bool InCell(const double* const P[4], const double x[3], double tol, double l[4])
{
  double R[12];
  if (!detail::BarycentricMap(P, R))
  {
    return false;
  }
  const double q[3] = { x[0] - R[9], x[1] - R[10], x[2] - R[11] };
  l[1] = R[0] * q[0] + R[1] * q[1] + R[2] * q[2];
  l[2] = R[3] * q[0] + R[4] * q[1] + R[5] * q[2];
  l[3] = R[6] * q[0] + R[7] * q[1] + R[8] * q[2];
  l[0] = 1.0 - l[1] - l[2] - l[3];
  return std::min(std::min(l[0], l[1]), std::min(l[2], l[3])) >= -tol;
}

FlipCase MakeFlipCase(const std::vector<double>& X, const std::vector<std::int32_t>& tets,
  const std::vector<double>& u, const std::function<double(const double*)>& field)
{
  FlipCase fc;
  fc.Mesh.X = X;
  fc.Mesh.Tets = tets;
  fc.U = u;
  const int dim = 8; // points 0..7 along each axis
  fc.Vox.Dims[0] = fc.Vox.Dims[1] = fc.Vox.Dims[2] = dim;
  fc.Vox.ShiftY = 3;
  fc.Vox.ShiftZ = 6;
  fc.Vox.MaskX = fc.Vox.MaskY = 7;
  const std::size_t nt = tets.size() / 4;
  std::vector<std::vector<std::uint32_t>> pos(nt);
  std::vector<std::vector<float>> val(nt);
  for (int k = 0; k < dim; ++k)
  {
    for (int j = 0; j < dim; ++j)
    {
      for (int i = 0; i < dim; ++i)
      {
        const double x[3] = { double(i), double(j), double(k) };
        for (std::size_t t = 0; t < nt; ++t)
        {
          const double* P[4];
          for (int c = 0; c < 4; ++c)
          {
            P[c] = &X[3 * tets[4 * t + c]];
          }
          double l[4];
          if (InCell(P, x, 1e-9, l))
          {
            pos[t].push_back(std::uint32_t(i) | std::uint32_t(j) << 3 | std::uint32_t(k) << 6);
            val[t].push_back(static_cast<float>(field(x)));
            break;
          }
        }
      }
    }
  }
  for (std::size_t t = 0; t < nt; ++t)
  {
    fc.Mesh.Begin.push_back(static_cast<std::uint32_t>(fc.Vox.Pos.size()));
    fc.Vox.Pos.insert(fc.Vox.Pos.end(), pos[t].begin(), pos[t].end());
    fc.Vox.Val.insert(fc.Vox.Val.end(), val[t].begin(), val[t].end());
    fc.Mesh.End.push_back(static_cast<std::uint32_t>(fc.Vox.Pos.size()));
    fc.Mesh.Level.push_back(0);
  }
  return fc;
}

/// SSE of the case's vertex values over its voxels, checking that every voxel lies in the cell
/// whose range holds it; @a inside false if one does not.
double FlipCaseSSE(const FlipCase& fc, bool& inside)
{
  inside = true;
  double sse = 0.0;
  for (std::size_t t = 0; t < fc.Mesh.Tets.size() / 4; ++t)
  {
    const double* P[4];
    for (int c = 0; c < 4; ++c)
    {
      P[c] = &fc.Mesh.X[3 * fc.Mesh.Tets[4 * t + c]];
    }
    for (std::uint32_t q = fc.Mesh.Begin[t]; q < fc.Mesh.End[t]; ++q)
    {
      int i, j, k;
      fc.Vox.Decode(fc.Vox.Pos[q], i, j, k);
      const double x[3] = { double(i), double(j), double(k) };
      double l[4];
      inside = InCell(P, x, 1e-9, l) && inside;
      double f = 0.0;
      for (int c = 0; c < 4; ++c)
      {
        f += l[c] * fc.U[fc.Mesh.Tets[4 * t + c]];
      }
      sse += (f - fc.Vox.Val[q]) * (f - fc.Vox.Val[q]);
    }
  }
  return sse;
}

/// Every interior face of the case's mesh shared by exactly two cells, at most 2 + boundary.
bool FacesPaired(const std::vector<std::int32_t>& tets, std::size_t boundaryFaces)
{
  std::map<std::array<std::int32_t, 3>, int> faces;
  for (std::size_t t = 0; t < tets.size() / 4; ++t)
  {
    for (int i = 0; i < 4; ++i)
    {
      std::array<std::int32_t, 3> f;
      int n = 0;
      for (int j = 0; j < 4; ++j)
      {
        if (j != i)
        {
          f[n++] = tets[4 * t + j];
        }
      }
      std::sort(f.begin(), f.end());
      ++faces[f];
    }
  }
  std::size_t once = 0;
  for (const auto& f : faces)
  {
    if (f.second > 2)
    {
      return false;
    }
    once += f.second == 1;
  }
  return once == boundaryFaces;
}

bool SameResult(const ReductionResult& a, const ReductionResult& b)
{
  return a.Points == b.Points && a.Tets == b.Tets && a.PointValues == b.PointValues &&
    a.CellError == b.CellError && a.CellLevel == b.CellLevel &&
    a.RelativeRmsError == b.RelativeRmsError && a.RelativeMaxError == b.RelativeMaxError &&
    a.SamplingRelativeRmsError == b.SamplingRelativeRmsError && a.FitIterations == b.FitIterations;
}

bool Run(const Volume& v, const ReductionOptions& o, ReductionResult& r, std::string& err)
{
  return ReduceVolume(v.Grid(), o, r, err);
}

/// Reduces @a v with @a o, aborting once the progress lies in (lo, hi), the window of the step
/// under test: the progress must reach that window and the result be Aborted with no mesh.
void CheckAbortWithin(const Volume& v, ReductionOptions o, double lo, double hi, const char* what)
{
  double last = 0.0;
  bool seen = false;
  o.Progress = [&](double f)
  {
    last = f;
    seen = seen || (f > lo && f < hi);
  };
  o.Abort = [&]() { return last > lo && last < hi; };
  ReductionResult r;
  std::string err;
  const bool ok = Run(v, o, r, err);
  Check(ok && seen && r.Aborted && r.Tets.empty(), what, "last progress " + Num(last));
}
} // namespace

int main(int argc, char* argv[])
{
  const std::string dataDir = argc > 1 ? argv[1] : "/work/shared/data";
  const int n = 48;
  const double R = 12.0;
  auto sphere = [&](int i, int j, int k)
  {
    const double x = i - 20.3, y = j - 24.1, z = k - 23.7;
    return std::sqrt(x * x + y * y + z * z) < R ? 200.0 : 10.0;
  };
  auto smooth = [&](int i, int j, int k)
  {
    const double x = i / 47.0, y = j / 39.0, z = k / 31.0;
    return 100.0 * std::exp(-8.0 * ((x - 0.4) * (x - 0.4) + (y - 0.6) * (y - 0.6))) *
      std::cos(3.0 * z) +
      20.0 * x * y;
  };
  const Volume sph = rtest::MakeVolume(n, n, n, sphere);
  // An oblique planar step: with the sphere, a feature no axis-aligned refinement follows (the
  // relocation, collapse and flip tests).
  const Volume plane = rtest::MakeVolume(40, 36, 32,
    [](int i, int j, int k) { return i + 0.6 * j + 0.3 * k > 30.7 ? 150.0 : 20.0; });
  Volume smo = rtest::MakeVolume(48, 40, 32, smooth);
  smo.Spacing[0] = 0.5;
  smo.Spacing[1] = 0.7;
  smo.Spacing[2] = 1.3;
  smo.Origin[0] = -3.0;
  smo.Origin[1] = 10.0;
  smo.Origin[2] = 2.5;

  // --- FloatBuffer (the VTK layer's conversion buffer) -----------------------------------------
  {
    tetracast::FloatBuffer b;
    Check(b.Allocate(0) && b.Data() == nullptr, "FloatBuffer: 0 floats is an empty buffer");
    bool ok = true;
    for (std::size_t n : { std::size_t(3), std::size_t(1) << 20, std::size_t(5) << 20 })
    {
      ok = ok && b.Allocate(n) && b.Data() != nullptr;
      if (ok)
      {
        for (std::size_t i = 0; i < n; i += 4093)
        {
          b.Data()[i] = static_cast<float>(i);
        }
        b.Data()[n - 1] = 1.5f;
        ok = b.Data()[0] == 0.0f && b.Data()[n - 1] == 1.5f;
      }
    }
    Check(ok, "FloatBuffer: small and huge-page sizes allocate, reallocate and hold values");
    // The byte count overflows; then (64-bit) 2^63 bytes, which no allocator grants.
    const bool overflow = !b.Allocate(std::numeric_limits<std::size_t>::max() / 2);
    const bool huge = sizeof(std::size_t) < 8 ||
      (b.Allocate(8) && !b.Allocate(std::numeric_limits<std::size_t>::max() / 8));
    Check(overflow && huge && b.Data() == nullptr,
      "FloatBuffer: impossible sizes fail cleanly and leave the buffer empty");
  }

  // --- Validity, count target, L2 vs sampling ---------------------------------------------------
  {
    ReductionOptions o;
    o.TargetNumberOfTetrahedra = 20000;
    ReductionResult r;
    std::string err;
    const bool ok = Run(smo, o, r, err);
    Check(ok, "smooth anisotropic volume reduces", err);
    CheckValidMesh("smooth/bisection", r, smo, true);
    const double nt = static_cast<double>(r.Tets.size() / 4);
    Check(std::fabs(nt - 20000) <= 0.03 * 20000,
      "TargetNumberOfTetrahedra honoured within 3%",
      Num(nt) + " tets");
    Check(r.RelativeRmsError < r.SamplingRelativeRmsError,
      "L2 fit has lower RMS error than vertex sampling on the same mesh",
      "L2 " + Num(r.RelativeRmsError) + ", sampling " + Num(r.SamplingRelativeRmsError) +
        ", CG iterations " + std::to_string(r.FitIterations));
    Check(r.RelativeMaxError >= r.RelativeRmsError && r.RelativeRmsError > 0,
      "max error >= RMS error > 0",
      Num(r.RelativeMaxError));

    ReductionOptions os = o;
    os.Fit = FitMethod::Sampling;
    ReductionResult rs;
    Run(smo, os, rs, err);
    Check(rs.Tets == r.Tets &&
        std::fabs(rs.RelativeRmsError - r.SamplingRelativeRmsError) <
          1e-9 * (1 + r.SamplingRelativeRmsError),
      "FitMethod::Sampling returns the sampled values on the same mesh",
      Num(rs.RelativeRmsError));
  }

  // --- Adaptivity on a sphere (step) ------------------------------------------------------------
  {
    ReductionOptions o;
    o.TargetNumberOfTetrahedra = 30000;
    ReductionResult r;
    std::string err;
    const bool ok = Run(sph, o, r, err);
    Check(ok, "sphere volume reduces", err);
    CheckValidMesh("sphere/bisection", r, sph, true);
    double nearV = 0, farV = 0;
    int nearN = 0, farN = 0;
    for (std::size_t t = 0; t < r.Tets.size() / 4; ++t)
    {
      double c[3] = { 0, 0, 0 };
      const double* P[4];
      for (int i = 0; i < 4; ++i)
      {
        P[i] = &r.Points[3 * r.Tets[4 * t + i]];
        for (int a = 0; a < 3; ++a)
        {
          c[a] += 0.25 * P[i][a];
        }
      }
      const double dist = std::sqrt((c[0] - 20.3) * (c[0] - 20.3) + (c[1] - 24.1) * (c[1] - 24.1) +
        (c[2] - 23.7) * (c[2] - 23.7));
      const double vol = Orient6(P[0], P[1], P[2], P[3]) / 6.0;
      if (std::fabs(dist - R) < 1.5)
      {
        nearV += vol;
        ++nearN;
      }
      else if (std::fabs(dist - R) > 6.0)
      {
        farV += vol;
        ++farN;
      }
    }
    const double ratio = (nearV / std::max(1, nearN)) / (farV / std::max(1, farN));
    Check(nearN > 0 && farN > 0 && ratio < 0.05,
      "refinement concentrates at the sphere surface (mean volume near / far < 0.05)",
      "near " + Num(nearV / std::max(1, nearN)) + " (" + std::to_string(nearN) + " cells), far " +
        Num(farV / std::max(1, farN)) + " (" + std::to_string(farN) + " cells)");

    // TetGen strategy, at a count the bisection reaches on this binary volume.
    o.TargetNumberOfTetrahedra = 6000;
    Run(sph, o, r, err);
    ReductionOptions ot = o;
    ot.Strategy = MeshStrategy::TetGenDelaunay;
    ReductionResult rt;
    const bool okT = Run(sph, ot, rt, err);
    Check(okT, "TetGen strategy reduces the sphere", err);
    CheckValidMesh("sphere/tetgen", rt, sph, true);
    const double ntT = static_cast<double>(rt.Tets.size() / 4);
    Check(
      std::fabs(ntT - 6000) < 0.05 * 6000, "TetGen cell count within 5% of the target", Num(ntT));
    Check(rt.RelativeRmsError < 1.5 * r.RelativeRmsError,
      "TetGen fitted error comparable to bisection (< 1.5x)",
      "TetGen " + Num(rt.RelativeRmsError) + " vs bisection " + Num(r.RelativeRmsError));
  }

  // --- Error target
  // -------------------------------------------------------------------------------
  {
    ReductionOptions o;
    o.TargetRelativeError = 0.004;
    ReductionResult r;
    std::string err;
    const bool ok = Run(smo, o, r, err);
    Check(ok && r.RelativeRmsError <= 0.004 && r.Warning.empty(),
      "TargetRelativeError reached",
      Num(r.RelativeRmsError) + " with " + std::to_string(r.Tets.size() / 4) + " tets" +
        (r.Warning.empty() ? "" : "; " + r.Warning));
    ReductionOptions o2 = o;
    o2.TargetRelativeError = 0.002;
    ReductionResult r2;
    Run(smo, o2, r2, err);
    Check(r2.RelativeRmsError <= 0.002 && r2.Tets.size() > r.Tets.size(),
      "tighter error target gives more cells",
      std::to_string(r2.Tets.size() / 4) + " tets, " + Num(r2.RelativeRmsError));
    ReductionOptions o3;
    o3.TargetRelativeError = 0.004;
    o3.TargetNumberOfTetrahedra = 500;
    ReductionResult r3;
    Run(smo, o3, r3, err);
    Check(r3.Tets.size() / 4 <= 520 && r3.Tets.size() / 4 >= 480,
      "both targets: the count target is reached first and stops",
      std::to_string(r3.Tets.size() / 4));
    ReductionOptions o4;
    o4.TargetNumberOfTetrahedra = 100000;
    o4.MaximumLevel = 4;
    ReductionResult r4;
    Run(smo, o4, r4, err);
    Check(r4.Levels <= 4 && !r4.Warning.empty(),
      "MaximumLevel stops refinement (with a remark)",
      "levels " + std::to_string(r4.Levels) + ": " + r4.Warning);

    // The error target's search against refining until the fit meets the target: the target is
    // met by both, the search with fewer cells and closer to the target (the flips and the
    // relocation take the refinement's mesh far below it).
    ReductionOptions os;
    os.TargetRelativeError = 0.02;
    ReductionResult rs, rn;
    std::vector<double> searchProgress;
    os.Progress = [&](double f) { searchProgress.push_back(f); };
    Run(sph, os, rs, err);
    os.Progress = nullptr;
    bool searchMono = !searchProgress.empty() && searchProgress.back() == 1.0;
    for (std::size_t i = 1; i < searchProgress.size(); ++i)
    {
      searchMono = searchMono && searchProgress[i] >= searchProgress[i - 1];
    }
    Check(searchMono, "the error target's search reports monotone progress ending at 1",
      std::to_string(searchProgress.size()) + " reports");
    os.SearchErrorTarget = false;
    Run(sph, os, rn, err);
    Check(rs.RelativeRmsError <= 0.02 && rn.RelativeRmsError <= 0.02 &&
        rs.Tets.size() < rn.Tets.size() && rs.RelativeRmsError > rn.RelativeRmsError &&
        rs.ErrorTargetReductions >= 1 && rs.ErrorTargetReductions <= 6 &&
        rn.ErrorTargetReductions == 0 && rs.Warning.empty(),
      "the error target's search meets the target with fewer cells",
      "search: " + std::to_string(rs.Tets.size() / 4) + " tets, " + Num(rs.RelativeRmsError) +
        ", " + std::to_string(rs.ErrorTargetReductions) +
        " reductions; without: " + std::to_string(rn.Tets.size() / 4) + " tets, " +
        Num(rn.RelativeRmsError) + (rs.Warning.empty() ? "" : "; " + rs.Warning));
    // Where the count targets cannot meet the target (sampled values on the binary sphere, a
    // low level limit), the reduction without the search is made too and the better returned:
    // never worse than without the search, and the target met when that meets it.
    struct Hard
    {
      const char* Name;
      FitMethod Fit;
      int Level;
      double Target;
    };
    for (const Hard& h : { Hard{ "sampling", FitMethod::Sampling, 30, 0.02 },
           Hard{ "MaximumLevel 5", FitMethod::LeastSquares, 5, 0.07 } })
    {
      ReductionOptions oh;
      oh.TargetRelativeError = h.Target;
      oh.Fit = h.Fit;
      oh.MaximumLevel = h.Level;
      ReductionResult hs, hn;
      Run(sph, oh, hs, err);
      oh.SearchErrorTarget = false;
      Run(sph, oh, hn, err);
      const bool noWorse = hs.RelativeRmsError <= std::max(h.Target, hn.RelativeRmsError);
      Check(noWorse && (hs.RelativeRmsError <= h.Target) == (hs.Warning.empty()),
        (std::string("error target search, ") + h.Name +
          ": no worse than without it, a warning exactly when missed")
          .c_str(),
        "search " + std::to_string(hs.Tets.size() / 4) + " tets " + Num(hs.RelativeRmsError) +
          " (" + std::to_string(hs.ErrorTargetReductions) + " reductions), without " +
          std::to_string(hn.Tets.size() / 4) + " tets " + Num(hn.RelativeRmsError) + "; " +
          hs.Warning);
    }
    // Bad options fail before any work (no progress), and the result of an earlier call is not
    // left behind.
    {
      ReductionOptions ob = os;
      ob.SearchErrorTarget = true;
      ob.OptimizationSweeps = -1;
      int reports = 0;
      ob.Progress = [&](double) { ++reports; };
      ReductionResult rb = rs;
      const bool okb = Run(sph, ob, rb, err);
      Check(!okb && reports == 0 && rb.Tets.empty() && !err.empty(),
        "error target search: bad options fail at once and clear the result", err);
    }
    // Abort during a reduction of the search (after the pilot's 0.1 of the progress).
    ReductionOptions oa = os;
    oa.SearchErrorTarget = true;
    CheckAbortWithin(sph, oa, 0.2, 0.5, "abort during the error target's search returns Aborted");
    // An error target the level limit cannot reach: the search ends at the largest mesh with a
    // warning, not after endless reductions.
    ReductionOptions ol;
    ol.TargetRelativeError = 1e-4;
    ol.MaximumLevel = 3;
    ReductionResult rl;
    const bool okl = Run(sph, ol, rl, err);
    Check(okl && rl.RelativeRmsError > 1e-4 && !rl.Warning.empty() &&
        rl.ErrorTargetReductions >= 1 && rl.ErrorTargetReductions <= 6,
      "an unreachable error target ends the search with a warning",
      std::to_string(rl.Tets.size() / 4) + " tets, " + Num(rl.RelativeRmsError) + ", " +
        std::to_string(rl.ErrorTargetReductions) + " reductions; " + rl.Warning);
  }

  // --- Vertex relocation (OptimizationSweeps) ----------------------------------------------------
  {
    // A sphere and an oblique planar step: features no axis-aligned refinement follows.
    const Volume* vols[2] = { &sph, &plane };
    const char* names[2] = { "sphere", "oblique plane" };
    for (int s = 0; s < 2; ++s)
    {
      const Volume& vol = *vols[s];
      const std::string nm = names[s];
      ReductionOptions o;
      o.TargetNumberOfTetrahedra = 15000;
      std::string err;
      ReductionResult r0, r1, r3;
      o.OptimizationSweeps = 0;
      Run(vol, o, r0, err);
      o.OptimizationSweeps = 1;
      Run(vol, o, r1, err);
      o.OptimizationSweeps = 3;
      const bool ok = Run(vol, o, r3, err);
      // With flips, every sweep follows a pass of flips, which may change the count (never past
      // the target): the relocation alone keeps the cells exactly.
      ReductionOptions on = o;
      on.FlipRounds = 0;
      ReductionResult rn0, rn3;
      on.OptimizationSweeps = 0;
      Run(vol, on, rn0, err);
      on.OptimizationSweeps = 3;
      const bool okn = Run(vol, on, rn3, err);
      Check(ok && okn && r1.Tets.size() == r0.Tets.size() && r1.CellLevel == r0.CellLevel &&
          rn3.Tets.size() == rn0.Tets.size() && rn3.CellLevel == rn0.CellLevel &&
          static_cast<std::int64_t>(r3.Tets.size() / 4) <=
            std::max<std::int64_t>(o.TargetNumberOfTetrahedra, r0.Tets.size() / 4),
        (nm + ": relocation keeps the cells (same count and levels; with flips between the "
              "sweeps not past the target)").c_str(),
        std::to_string(r0.Tets.size() / 4) + " / " + std::to_string(r1.Tets.size() / 4) + " / " +
          std::to_string(r3.Tets.size() / 4) + ", no flips " +
          std::to_string(rn0.Tets.size() / 4) + " / " + std::to_string(rn3.Tets.size() / 4) +
          " " + err);
      CheckValidMesh((nm + "/relocated x1").c_str(), r1, vol, true);
      CheckValidMesh((nm + "/relocated x3").c_str(), r3, vol, true);
      Check(r1.RelativeRmsError < RelocGain1 * r0.RelativeRmsError &&
          r3.RelativeRmsError < r1.RelativeRmsError,
        (nm + ": one relocation sweep lowers the L2 RMS error by a margin, three lower it "
              "further").c_str(),
        "0 / 1 / 3 sweeps: " + Num(r0.RelativeRmsError) + " / " + Num(r1.RelativeRmsError) +
          " / " + Num(r3.RelativeRmsError));
      // The quality bound is QualityFraction of the bisection cells the relocated cells come
      // from (through the collapses and flips before the sweeps): the bisection mesh alone is
      // the reference.
      ReductionOptions ob = o;
      ob.OptimizationSweeps = 0;
      ob.FlipRounds = 0;
      ob.CoarseningFraction = 0.0;
      ReductionResult rb;
      Run(vol, ob, rb, err);
      const double f = o.QualityFraction;
      const double qb = MinMeanRatio(rb), q3 = MinMeanRatio(r3);
      Check(q3 >= f * qb * (1.0 - 1e-9),
        (nm + ": relocated cells keep QualityFraction of the bisection's smallest mean-ratio "
              "quality").c_str(),
        "min mean ratio " + Num(qb) + " -> " + Num(q3) + " (fraction " + Num(f) + ")");
      const double sb = MinDihedralSine(rb), s3 = MinDihedralSine(r3);
      Check(s3 >= f * sb * (1.0 - 1e-9),
        (nm + ": relocated cells keep QualityFraction of the bisection's smallest dihedral-angle "
              "sine").c_str(),
        "min sine " + Num(sb) + " -> " + Num(s3) + " (" +
          Num(std::asin(s3) * 180.0 / M_PI) + " deg, fraction " + Num(f) + ")");
      // A higher fraction keeps rounder cells at some cost in error: at 0.5 the relocated cells
      // keep half the bisection's quality (no dihedral angle below about 17 degrees here).
      ReductionOptions oh = o;
      oh.QualityFraction = 0.5;
      ReductionResult rh;
      const bool okh = Run(vol, oh, rh, err);
      const double qh = MinMeanRatio(rh), sh = MinDihedralSine(rh);
      Check(okh && qh >= 0.5 * qb * (1.0 - 1e-9) && sh >= 0.5 * sb * (1.0 - 1e-9) &&
          sh > 0.2 && rh.RelativeRmsError > r3.RelativeRmsError,
        (nm + ": QualityFraction 0.5 keeps half the bisection's quality, at a larger error than "
              "the default").c_str(),
        "min mean ratio " + Num(qh) + ", min sine " + Num(sh) + " (" +
          Num(std::asin(sh) * 180.0 / M_PI) + " deg); error " + Num(rh.RelativeRmsError) +
          " vs " + Num(r3.RelativeRmsError) + " at fraction " + Num(f));
      bool same = true;
      for (int chunks = 2; chunks <= 3; ++chunks)
      {
        ReductionOptions ot = o;
        ot.For = ThreadedFor(chunks);
        ReductionResult rt;
        Run(vol, ot, rt, err);
        same = same && SameResult(r3, rt);
      }
      Check(same, (nm + ": 3 relocation sweeps bit-identical serial vs 2/3 threads").c_str());
      // The voxel loops' variants (plain C++, SSE2, AVX2 and AVX-512 where the processor has
      // them: the relocation's, the flips', the collapses' and the bisection's) give the same
      // mesh bit for bit (SimdKernels.h).
      std::string variants;
      bool sameKernels = true;
      const std::pair<detail::SimdKernel, const char*> kernels[4] = {
        { detail::SimdKernel::Generic, "generic" }, { detail::SimdKernel::SSE2, "SSE2" },
        { detail::SimdKernel::AVX2, "AVX2" }, { detail::SimdKernel::AVX512, "AVX-512" }
      };
      for (const auto& kn : kernels)
      {
        if (!detail::SetSimdKernel(kn.first))
        {
          continue;
        }
        variants += std::string(variants.empty() ? "" : ", ") + kn.second;
        ReductionResult rk;
        Run(vol, o, rk, err);
        sameKernels = sameKernels && SameResult(r3, rk);
      }
      detail::SetSimdKernel(detail::SimdKernel::Automatic);
      Check(sameKernels && variants.find("generic") != std::string::npos,
        (nm + ": relocation bit-identical with each voxel-loop variant").c_str(), variants);
    }
    // Abort inside the relocation (without flips its progress runs from 0.3 to 0.9).
    ReductionOptions oa;
    oa.TargetNumberOfTetrahedra = 15000;
    oa.OptimizationSweeps = 3;
    oa.FlipRounds = 0; // the relocation alone (the flips' progress precedes it)
    oa.CoarseningFraction = 0.0; // and so does the collapses' (0.3 to 0.4)
    CheckAbortWithin(sph, oa, 0.3, 0.9, "abort during the relocation returns Aborted and no mesh");
    ReductionResult ra;
    std::string err;
    ReductionOptions bad;
    bad.TargetNumberOfTetrahedra = 1000;
    bad.OptimizationSweeps = -1;
    Check(!Run(sph, bad, ra, err) && !err.empty(), "negative OptimizationSweeps -> false", err);
    for (double tol : { -0.1, 1.5, std::numeric_limits<double>::quiet_NaN() })
    {
      ReductionOptions bt;
      bt.TargetNumberOfTetrahedra = 1000;
      bt.OptimizationTolerance = tol;
      Check(!Run(sph, bt, ra, err) && !err.empty(),
        ("OptimizationTolerance " + Num(tol) + " -> false").c_str(), err);
    }
    // OptimizationTolerance: 0 runs every pass of flips and a sweep, 1 stops after the first
    // (no sweep removes all of the error); the decision does not depend on the thread count.
    ReductionOptions ot;
    ot.TargetNumberOfTetrahedra = 15000;
    ot.OptimizationSweeps = 3;
    ReductionResult rAll, rOne, rDef, rDefT;
    ot.OptimizationTolerance = 0.0;
    const bool okAll = Run(sph, ot, rAll, err);
    ot.OptimizationTolerance = 1.0;
    const bool okOne = Run(sph, ot, rOne, err);
    Check(okAll && okOne && rAll.OptimizationPasses == 3 && rOne.OptimizationPasses == 1,
      "OptimizationTolerance 0 runs all 3 passes, 1 stops after the first",
      std::to_string(rAll.OptimizationPasses) + " / " + std::to_string(rOne.OptimizationPasses) +
        " passes, RMS " + Num(rAll.RelativeRmsError) + " / " + Num(rOne.RelativeRmsError));
    CheckValidMesh("sphere/tolerance 1", rOne, sph, true);
    ot.OptimizationTolerance = ReductionOptions().OptimizationTolerance;
    Run(sph, ot, rDef, err);
    ot.For = ThreadedFor(3);
    Run(sph, ot, rDefT, err);
    Check(SameResult(rDef, rDefT) && rDef.OptimizationPasses == rDefT.OptimizationPasses &&
        rDef.OptimizationPasses >= 1 && rDef.OptimizationPasses <= 3,
      "default OptimizationTolerance: same passes and mesh serial vs 3 threads",
      std::to_string(rDef.OptimizationPasses) + " passes");
    ReductionOptions off;
    off.TargetNumberOfTetrahedra = 15000;
    off.OptimizationSweeps = 0;
    off.FlipRounds = 0;
    ReductionResult rOff;
    Run(sph, off, rOff, err);
    Check(rOff.OptimizationPasses == 0, "no flips and no sweeps: 0 optimization passes",
      std::to_string(rOff.OptimizationPasses));
  }

  // --- FlipEdges() on hand-built configurations ---------------------------------------------------
  {
    // An octahedron around the vertical edge ab (4 cells) and data that is exactly linear on the
    // 4 cells around the horizontal diagonal ce (a ridge along it): the 4-4 flip to ce makes the
    // fit exact with the same vertex values.
    const std::vector<double> X = { 3, 3, 1, 3, 3, 5, 1, 3, 3, 3, 1, 3, 5, 3, 3, 3, 5, 3 };
    //                               a        b        c        d        e        f
    const std::vector<std::int32_t> oct = { 0, 1, 2, 3, 0, 1, 3, 4, 0, 1, 4, 5, 0, 1, 5, 2 };
    const std::vector<double> u = { 0, 0, 1, 0, 1, 0 };
    auto ridge = [](const double* x)
    { return std::max(0.0, 1.0 - 0.5 * (std::fabs(x[1] - 3) + std::fabs(x[2] - 3))); };
    FlipCase fc = MakeFlipCase(X, oct, u, ridge);
    bool inside = true;
    const double before = FlipCaseSSE(fc, inside);
    const std::size_t nvox = fc.Vox.Pos.size();
    detail::FlipControl ctl;
    detail::FlipStats st = detail::FlipEdges(fc.Mesh, fc.Vox, fc.U, ctl, ParallelFor());
    const double after = FlipCaseSSE(fc, inside);
    bool diagonal = true; // every new cell holds c (2) and e (4)
    for (std::size_t t = 0; t < fc.Mesh.Tets.size() / 4; ++t)
    {
      const std::int32_t* v = &fc.Mesh.Tets[4 * t];
      diagonal = diagonal && std::count(v, v + 4, 2) == 1 && std::count(v, v + 4, 4) == 1;
    }
    Check(!st.Failed && !st.Aborted && st.Flips44 == 1 && st.Flips23 == 0 && st.Flips32 == 0 &&
        fc.Mesh.Tets.size() == 16 && diagonal && before > 0.5 && after < 1e-9 && inside &&
        fc.Vox.Pos.size() == nvox && fc.Mesh.End.back() == nvox && fc.Mesh.Mom.size() == 4 &&
        FacesPaired(fc.Mesh.Tets, 8) && st.MeanRatioFloor.size() == 4,
      "FlipEdges: a 4-4 flip to the octahedron's other diagonal makes a ridge exact, voxels "
      "re-partitioned inside their new cells",
      "SSE " + Num(before) + " -> " + Num(after) + ", flips 2-3/3-2/4-4 " +
        std::to_string(st.Flips23) + "/" + std::to_string(st.Flips32) + "/" +
        std::to_string(st.Flips44));

    // A bipyramid: the face abc of abcd/abce against the edge de crossing it. Data linear on
    // the 3 cells around de: a 2-3 flip; then from those 3 cells with data linear on the 2, a
    // 3-2 flip; a growth cap of 0 (and 3-2 flips unavailable) forbids the 2-3 flip.
    const std::vector<double> Y = { 1, 1, 3, 6, 1, 3, 1, 6, 3, 2, 2, 1, 2, 2, 5 };
    //                               a        b        c        d        e
    const std::vector<std::int32_t> two = { 0, 1, 2, 3, 0, 1, 2, 4 };
    const std::vector<std::int32_t> three = { 3, 4, 0, 1, 3, 4, 1, 2, 3, 4, 2, 0 };
    const std::vector<double> w = { 0, 0.2, 0.4, 1, 1 };
    auto piecewise = [&](const std::vector<std::int32_t>& tets)
    {
      return [&, tets](const double* x)
      {
        for (std::size_t t = 0; t < tets.size() / 4; ++t)
        {
          const double* P[4];
          for (int c = 0; c < 4; ++c)
          {
            P[c] = &Y[3 * tets[4 * t + c]];
          }
          double l[4];
          if (InCell(P, x, 1e-9, l))
          {
            return l[0] * w[tets[4 * t]] + l[1] * w[tets[4 * t + 1]] + l[2] * w[tets[4 * t + 2]] +
              l[3] * w[tets[4 * t + 3]];
          }
        }
        return 0.0;
      };
    };
    ctl.QualityFraction = 0.2; // the bipyramid's cells are thin; the test is about topology
    for (int dir = 0; dir < 2; ++dir)
    {
      FlipCase bc = MakeFlipCase(Y, dir ? three : two, w, piecewise(dir ? two : three));
      const double b0 = FlipCaseSSE(bc, inside);
      FlipCase capped = bc;
      st = detail::FlipEdges(bc.Mesh, bc.Vox, bc.U, ctl, ParallelFor());
      const double b1 = FlipCaseSSE(bc, inside);
      const std::size_t want = dir ? 8 : 12;
      Check(!st.Failed && (dir ? st.Flips32 : st.Flips23) == 1 &&
          bc.Mesh.Tets.size() == want && b0 > 1e-3 && b1 < 1e-9 && inside &&
          FacesPaired(bc.Mesh.Tets, 6),
        dir ? "FlipEdges: a 3-2 flip when the data is linear on the two cells of the bipyramid"
            : "FlipEdges: a 2-3 flip when the data is linear on the three cells around de",
        "SSE " + Num(b0) + " -> " + Num(b1) + ", cells " + std::to_string(bc.Mesh.Tets.size() / 4));
      if (!dir)
      {
        detail::FlipControl cc = ctl;
        cc.MaxCellGrowth = 0;
        st = detail::FlipEdges(capped.Mesh, capped.Vox, capped.U, cc, ParallelFor());
        Check(!st.Failed && st.Flips23 == 0 && capped.Mesh.Tets == two,
          "FlipEdges: no 2-3 flip past MaxCellGrowth 0");
        // A floor no cell can meet: no flip.
        FlipCase strict = MakeFlipCase(Y, two, w, piecewise(three));
        detail::FlipControl sc = ctl;
        sc.QualityFraction = 1.5;
        st = detail::FlipEdges(strict.Mesh, strict.Vox, strict.U, sc, ParallelFor());
        Check(!st.Failed && st.Flips23 == 0 && strict.Mesh.Tets == two,
          "FlipEdges: no flip below the quality floor");
      }
    }
  }

  // --- Edge collapses (CoarseningFraction) ------------------------------------------------------
  {
    // Refining past the target and collapsing back moves cells from where conformity alone put
    // them to the features: on the sphere and the oblique step, without flips and relocation so
    // that the collapses are measured alone.
    const Volume* vols[2] = { &sph, &plane };
    const char* names[2] = { "sphere", "oblique plane" };
    for (int s = 0; s < 2; ++s)
    {
      const Volume& vol = *vols[s];
      const std::string nm = names[s];
      ReductionOptions o;
      o.TargetNumberOfTetrahedra = 15000;
      o.FlipRounds = 0;
      o.OptimizationSweeps = 0;
      o.CoarseningFraction = 0.0;
      std::string err;
      ReductionResult r0, rc;
      Run(vol, o, r0, err);
      o.CoarseningFraction = 0.5;
      const bool ok = Run(vol, o, rc, err);
      const std::size_t nc = rc.Tets.size() / 4;
      Check(ok && rc.Collapses > 0 && nc <= 15000 && nc >= 14850,
        (nm + ": collapses from 1.5x the target land on it").c_str(),
        std::to_string(rc.Collapses) + " collapses, " + std::to_string(nc) + " cells");
      CheckValidMesh((nm + "/collapsed").c_str(), rc, vol, true);
      Check(rc.RelativeRmsError < CollapseGain * r0.RelativeRmsError,
        (nm + ": edge collapses lower the L2 RMS error by a margin at the same count").c_str(),
        "without / with: " + Num(r0.RelativeRmsError) + " / " + Num(rc.RelativeRmsError));
      const double q0 = MinMeanRatio(r0), qc = MinMeanRatio(rc);
      const double s0 = MinDihedralSine(r0), sc = MinDihedralSine(rc);
      const double f = o.QualityFraction;
      Check(qc >= f * q0 * (1.0 - 1e-9) && sc >= f * s0 * (1.0 - 1e-9),
        (nm + ": collapsed cells keep QualityFraction of the bisection's smallest quality")
          .c_str(),
        "min mean ratio " + Num(q0) + " -> " + Num(qc) + ", min dihedral sine " + Num(s0) +
          " -> " + Num(sc) + " (fraction " + Num(f) + ")");
      bool same = true;
      for (int chunks = 2; chunks <= 3; ++chunks)
      {
        ReductionOptions ot = o;
        ot.For = ThreadedFor(chunks);
        ReductionResult rt;
        Run(vol, ot, rt, err);
        same = same && SameResult(rc, rt);
      }
      Check(same, (nm + ": collapses bit-identical serial vs 2/3 threads").c_str());

      // QualityFraction reaches each step: with 0.9, each step alone keeps 0.9 of the
      // bisection's quality (the steps' own defaults are 0.5, the reduction's 0.1; either
      // would let cells through below 0.9 here), and still changes the mesh.
      struct Step
      {
        const char* Name;
        double Coarsening;
        int Flips, Sweeps;
      };
      for (const Step& step : { Step{ "collapses", 0.5, 0, 0 }, Step{ "flips", 0.0, 3, 0 },
             Step{ "relocation", 0.0, 0, 1 } })
      {
        ReductionOptions oq = o;
        oq.CoarseningFraction = step.Coarsening;
        oq.FlipRounds = step.Flips;
        oq.OptimizationSweeps = step.Sweeps;
        oq.QualityFraction = 0.9;
        ReductionResult rq;
        const bool okq = Run(vol, oq, rq, err);
        const double qq = MinMeanRatio(rq), sq = MinDihedralSine(rq);
        Check(okq && qq >= 0.9 * q0 * (1.0 - 1e-9) && sq >= 0.9 * s0 * (1.0 - 1e-9) &&
            rq.RelativeRmsError < r0.RelativeRmsError,
          (nm + ": " + step.Name + " alone keep QualityFraction 0.9 of the bisection's quality "
                "and still lower the error").c_str(),
          "min mean ratio " + Num(q0) + " -> " + Num(qq) + ", min dihedral sine " + Num(s0) +
            " -> " + Num(sq) + "; error " + Num(r0.RelativeRmsError) + " -> " +
            Num(rq.RelativeRmsError));
      }
    }
    // No count target (without the error target's search, whose reductions have one), or the
    // TetGen strategy: nothing to collapse.
    {
      ReductionOptions o;
      o.TargetRelativeError = 0.01;
      o.SearchErrorTarget = false;
      ReductionResult r;
      std::string err;
      Run(sph, o, r, err);
      ReductionOptions ot;
      ot.TargetNumberOfTetrahedra = 8000;
      ot.Strategy = MeshStrategy::TetGenDelaunay;
      ReductionResult rt;
      Run(sph, ot, rt, err);
      Check(r.Collapses == 0 && rt.Collapses == 0,
        "no collapses for an error target alone or the TetGen strategy");
    }
    // Abort inside the collapses (between the refinement's 0.3 and the flips' 0.4).
    {
      ReductionOptions oa;
      oa.TargetNumberOfTetrahedra = 15000;
      CheckAbortWithin(
        plane, oa, 0.3, 0.4, "abort during the collapses returns Aborted and no mesh");
    }
    for (double bad : { -0.5, 1.5, std::nan("") })
    {
      ReductionOptions ob;
      ob.TargetNumberOfTetrahedra = 1000;
      ob.CoarseningFraction = bad;
      ReductionResult rb;
      std::string err;
      Check(!Run(sph, ob, rb, err) && !err.empty(),
        ("CoarseningFraction " + Num(bad) + " -> false").c_str(), err);
    }
    for (double bad : { 0.0, -0.1, 1.5, std::nan("") })
    {
      ReductionOptions ob;
      ob.TargetNumberOfTetrahedra = 1000;
      ob.QualityFraction = bad;
      ReductionResult rb;
      std::string err;
      Check(!Run(sph, ob, rb, err) && err.find("QualityFraction") != std::string::npos,
        ("QualityFraction " + Num(bad) + " -> false").c_str(), err);
    }
  }

  // --- Edge flips (FlipRounds) ------------------------------------------------------------------
  {
    // The oblique step of the relocation tests: the Kuhn lattice's edges cross it, other
    // triangulations of the same vertices follow it better.
    const Volume* vols[2] = { &sph, &plane };
    const char* names[2] = { "sphere", "oblique plane" };
    for (int s = 0; s < 2; ++s)
    {
      const Volume& vol = *vols[s];
      const std::string nm = names[s];
      ReductionOptions o;
      o.TargetNumberOfTetrahedra = 15000;
      std::string err;
      // The bisection mesh alone: the reference of the cell count and of the quality bound.
      ReductionResult rb;
      o.FlipRounds = 0;
      o.OptimizationSweeps = 0;
      ReductionOptions ob = o;
      ob.CoarseningFraction = 0.0;
      Run(vol, ob, rb, err);
      for (int sweeps = 0; sweeps <= 1; ++sweeps)
      {
        const std::string tag = nm + " (" + std::to_string(sweeps) + " relocation sweeps)";
        ReductionResult r0, r4;
        o.OptimizationSweeps = sweeps;
        o.FlipRounds = 0;
        Run(vol, o, r0, err);
        o.FlipRounds = 3;
        const bool ok = Run(vol, o, r4, err);
        Check(ok, (tag + ": flips run").c_str(), err);
        CheckValidMesh((nm + "/flipped, " + std::to_string(sweeps) + " sweeps").c_str(), r4, vol,
          true);
        Check(r4.RelativeRmsError < (sweeps ? FlipGain1 : FlipGain0) * r0.RelativeRmsError,
          (tag + ": edge flips lower the L2 RMS error by a margin").c_str(),
          "without / with flips: " + Num(r0.RelativeRmsError) + " / " +
            Num(r4.RelativeRmsError));
        const std::size_t n0 = r0.Tets.size() / 4, n4 = r4.Tets.size() / 4;
        Check(n4 <= std::max<std::size_t>(n0, 15000) && n4 + n0 / 50 >= n0,
          (tag + ": flips keep the cell count (no growth past the target)").c_str(),
          std::to_string(n0) + " -> " + std::to_string(n4));
        // Flipped cells keep QualityFraction of the quality of the bisection cells they come
        // from, also after the relocation (which starts from the same floors).
        const double qb = MinMeanRatio(rb), q4 = MinMeanRatio(r4);
        const double sb = MinDihedralSine(rb), s4 = MinDihedralSine(r4);
        const double f = o.QualityFraction;
        Check(q4 >= f * qb * (1.0 - 1e-9) && s4 >= f * sb * (1.0 - 1e-9),
          (tag + ": cells keep QualityFraction of the bisection's smallest quality").c_str(),
          "min mean ratio " + Num(qb) + " -> " + Num(q4) + ", min dihedral sine " + Num(sb) +
            " -> " + Num(s4) + " (fraction " + Num(f) + ")");
        ReductionOptions os = o;
        os.Fit = FitMethod::Sampling;
        ReductionResult rs;
        Run(vol, os, rs, err);
        Check(rs.Tets == r4.Tets && rs.Points == r4.Points,
          (tag + ": the flipped mesh does not depend on the Fit method").c_str());
      }
      bool same = true;
      ReductionResult ref;
      o.FlipRounds = 3;
      o.OptimizationSweeps = 1;
      Run(vol, o, ref, err);
      for (int chunks = 2; chunks <= 3; ++chunks)
      {
        ReductionOptions ot = o;
        ot.For = ThreadedFor(chunks);
        ReductionResult rt;
        Run(vol, ot, rt, err);
        same = same && SameResult(ref, rt);
      }
      Check(same, (nm + ": flips + relocation bit-identical serial vs 2/3 threads").c_str());
    }
    // Flips of a TetGen Delaunay mesh and with empty-cell omission stay valid.
    {
      ReductionOptions o;
      o.TargetNumberOfTetrahedra = 8000;
      o.Strategy = MeshStrategy::TetGenDelaunay;
      o.FlipRounds = 3;
      ReductionResult r;
      std::string err;
      const bool ok = Run(sph, o, r, err);
      Check(ok, "TetGen mesh + flips runs", err);
      CheckValidMesh("sphere/tetgen flipped", r, sph, true);
    }
    // Abort inside the flips (the first pass's run from 0.3 to 0.48, its relocation's after).
    ReductionOptions oa;
    oa.TargetNumberOfTetrahedra = 15000;
    oa.FlipRounds = 8;
    oa.CoarseningFraction = 0.0; // the collapses' progress (0.3 to 0.4) would precede the flips
    CheckAbortWithin(plane, oa, 0.3, 0.48, "abort during the flips returns Aborted and no mesh");
    ReductionResult ra;
    std::string err;
    ReductionOptions bad;
    bad.TargetNumberOfTetrahedra = 1000;
    bad.FlipRounds = -1;
    Check(!Run(sph, bad, ra, err) && !err.empty(), "negative FlipRounds -> false", err);
  }

  // --- Determinism across thread splits --------------------------------------------------------
  for (int strategy = 0; strategy < 2; ++strategy)
  {
    ReductionOptions o;
    o.TargetNumberOfTetrahedra = 15000;
    o.Strategy = strategy ? MeshStrategy::TetGenDelaunay : MeshStrategy::Bisection;
    ReductionResult ref;
    std::string err;
    Run(smo, o, ref, err);
    bool same = true;
    for (int chunks = 1; chunks <= 3; ++chunks)
    {
      ReductionOptions ot = o;
      ot.For = ThreadedFor(chunks);
      ReductionResult r;
      Run(smo, ot, r, err);
      same = same && SameResult(ref, r);
    }
    ReductionOptions oe = o;
    oe.TargetNumberOfTetrahedra = 0;
    oe.TargetRelativeError = 0.003;
    ReductionResult refE;
    Run(smo, oe, refE, err);
    oe.For = ThreadedFor(3);
    ReductionResult rE;
    Run(smo, oe, rE, err);
    same = same && SameResult(refE, rE);
    Check(same,
      strategy ? "TetGen: bit-identical output serial vs 1/2/3 threaded chunks"
               : "bisection: bit-identical output serial vs 1/2/3 threaded chunks");
  }

  // --- Omit empty cells ------------------------------------------------------------------------
  {
    ReductionOptions o;
    o.TargetNumberOfTetrahedra = 20000;
    o.OmitEmptyCells = true;
    o.KeepRange[0] = 100.0;
    o.KeepRange[1] = 1000.0;
    ReductionResult r, full;
    std::string err;
    const bool ok = Run(sph, o, r, err);
    ReductionOptions of = o;
    of.OmitEmptyCells = false;
    Run(sph, of, full, err);
    // The count target counts the kept cells: the dropped ones do not take the target's cells.
    const std::size_t kept = r.Tets.size() / 4;
    Check(ok && kept >= 0.95 * o.TargetNumberOfTetrahedra &&
        kept <= 1.01 * o.TargetNumberOfTetrahedra,
      "OmitEmptyCells: the count target is the number of kept cells",
      std::to_string(kept) + " kept for a target of " +
        std::to_string(o.TargetNumberOfTetrahedra) + " (" + std::to_string(full.Tets.size() / 4) +
        " without omitting)");
    CheckValidMesh("sphere/omit-empty", r, sph, false);
    // Every kept cell touches the range: some vertex value or voxel inside [lo, hi] or both sides.
    double keptVol = 0;
    for (std::size_t t = 0; t < r.Tets.size() / 4; ++t)
    {
      const double* P[4];
      for (int i = 0; i < 4; ++i)
      {
        P[i] = &r.Points[3 * r.Tets[4 * t + i]];
      }
      keptVol += Orient6(P[0], P[1], P[2], P[3]) / 6.0;
    }
    const double sphereVol = 4.0 / 3.0 * M_PI * R * R * R;
    Check(keptVol >= 0.9 * sphereVol && keptVol < 47.0 * 47 * 47 * 0.5,
      "kept region covers the sphere and is much smaller than the box",
      "kept volume " + Num(keptVol) + ", sphere " + Num(sphereVol));
  }

  // --- Bad and degenerate input ------------------------------------------------------------------
  {
    ReductionOptions o;
    o.TargetNumberOfTetrahedra = 1000;
    ReductionResult r;
    std::string err;
    Volume empty;
    Check(!Run(empty, o, r, err) && !err.empty(), "empty image -> false", err);
    const Volume flat = rtest::MakeVolume(16, 16, 1, [](int i, int, int) { return i; });
    Check(!Run(flat, o, r, err) && err.find("at least 2 samples") != std::string::npos,
      "2-D image -> false",
      err);
    const Volume line = rtest::MakeVolume(16, 1, 1, [](int i, int, int) { return i; });
    Check(!Run(line, o, r, err), "1-D image -> false", err);
    // Memory running out inside a parallel loop (the VTK layer's vtkSMPTools adapter hands a
    // worker's exception to the calling thread): an error and an empty result, nothing thrown.
    {
      const Volume cube = rtest::MakeVolume(16, 16, 16, [](int i, int j, int k) {
        return i + j * k;
      });
      ReductionOptions oom = o;
      oom.For = [](std::int64_t, std::int64_t, const std::function<void(std::int64_t, std::int64_t)>&)
      { throw std::bad_alloc(); };
      bool threw = false, ok = true;
      try
      {
        ok = Run(cube, oom, r, err);
      }
      catch (...)
      {
        threw = true;
      }
      Check(!threw && !ok && err == "out of memory" && r.Tets.empty(),
        "std::bad_alloc inside the reduction -> false, \"out of memory\"",
        err);
    }
    const Volume one = rtest::MakeVolume(1, 1, 1, [](int, int, int) { return 1; });
    Check(!Run(one, o, r, err), "single voxel -> false", err);
    const Volume nan = rtest::MakeVolume(8, 8, 8, [](int, int, int) { return std::nan(""); });
    Check(!Run(nan, o, r, err) && !err.empty(), "all-NaN -> false", err);
    Volume neg = rtest::MakeVolume(8, 8, 8, [](int i, int, int) { return i; });
    neg.Spacing[1] = -1.0;
    Check(!Run(neg, o, r, err), "negative spacing -> false", err);
    neg.Spacing[1] = 0.0;
    Check(!Run(neg, o, r, err), "zero spacing -> false", err);
    ReductionOptions bad = o;
    bad.TargetNumberOfTetrahedra = -5;
    Check(!Run(smo, bad, r, err), "negative target count -> false", err);
    bad = o;
    bad.TargetRelativeError = -0.1;
    Check(!Run(smo, bad, r, err), "negative target error -> false", err);
    bad = o;
    bad.TargetRelativeError = std::nan("");
    Check(!Run(smo, bad, r, err), "NaN target error -> false", err);
    bad = o;
    bad.MaximumLevel = -1;
    Check(!Run(smo, bad, r, err), "negative MaximumLevel -> false", err);
    bad = o;
    bad.OmitEmptyCells = true;
    bad.KeepRange[0] = 5;
    bad.KeepRange[1] = 1;
    Check(!Run(smo, bad, r, err), "inverted KeepRange -> false", err);

    const Volume cst = rtest::MakeVolume(20, 17, 9, [](int, int, int) { return 42.5; });
    ReductionOptions oc;
    oc.TargetNumberOfTetrahedra = 5000;
    bool ok = Run(cst, oc, r, err);
    bool allConst = true;
    for (float v : r.PointValues)
    {
      allConst = allConst && v == 42.5f;
    }
    Check(ok && r.Tets.size() / 4 == static_cast<std::size_t>(r.CoarseNumberOfTetrahedra) &&
        allConst && r.RelativeRmsError == 0 && r.RelativeMaxError == 0,
      "constant data -> coarse mesh, exact values, zero error",
      std::to_string(r.Tets.size() / 4) + " tets; " + r.Warning);
    CheckValidMesh("constant", r, cst, true);

    Volume holes = smo;
    for (std::size_t i = 0; i < holes.V.size(); i += 7)
    {
      holes.V[i] = (i % 2) ? std::nanf("") : INFINITY;
    }
    ok = Run(holes, o, r, err);
    const MeshReport m = Validate(r, holes);
    Check(ok && m.FiniteValues && std::isfinite(r.RelativeRmsError) && !r.Warning.empty(),
      "NaN/Inf voxels are ignored",
      Num(r.RelativeRmsError) + "; " + r.Warning);

    Volume huge = smo;
    for (float& v : huge.V)
    {
      v *= 1e36f;
    }
    ReductionResult rh, rn;
    // Without the edge collapses, and with the quality floors at half, the pipeline is scale
    // free to float round-off. The collapses' greedy order, and the relocation where the lower
    // default floors let more moves compete, break near-ties of the symmetric synthetic data
    // differently when the normalised values differ in their last float bits, so with them the
    // mesh may differ: the error must still agree closely (no overflow, no loss of precision).
    ReductionOptions noCollapse = o;
    noCollapse.CoarseningFraction = 0.0;
    noCollapse.QualityFraction = 0.5;
    ok = Run(huge, noCollapse, rh, err);
    Run(smo, noCollapse, rn, err);
    const MeshReport mh = Validate(rh, huge);
    Check(ok && mh.FiniteValues &&
        std::fabs(rh.RelativeRmsError - rn.RelativeRmsError) < 1e-4 * rn.RelativeRmsError + 1e-7,
      "huge value range (1e38) gives the same relative error (CoarseningFraction 0, "
      "QualityFraction 0.5)",
      Num(rh.RelativeRmsError) + " vs " + Num(rn.RelativeRmsError));
    ok = Run(huge, o, rh, err);
    Run(smo, o, rn, err);
    const MeshReport mh2 = Validate(rh, huge);
    Check(ok && mh2.FiniteValues &&
        std::fabs(rh.RelativeRmsError - rn.RelativeRmsError) < 0.02 * rn.RelativeRmsError,
      "huge value range (1e38) gives the same relative error within 2 % (defaults)",
      Num(rh.RelativeRmsError) + " vs " + Num(rn.RelativeRmsError));

    ReductionOptions small;
    small.TargetNumberOfTetrahedra = 10;
    ok = Run(smo, small, r, err);
    Check(ok && static_cast<std::int64_t>(r.Tets.size() / 4) == r.CoarseNumberOfTetrahedra &&
        !r.Warning.empty(),
      "target below the coarse mesh -> coarse mesh with a warning",
      r.Warning);
    ReductionOptions big;
    big.TargetNumberOfTetrahedra = 100000000;
    const Volume noisy = rtest::MakeVolume(12,
      12,
      12,
      [](int i, int j, int k)
      { return static_cast<double>((i * 7919 + j * 104729 + k * 1299709) % 251); });
    ok = Run(noisy, big, r, err);
    Check(ok && r.Tets.size() / 4 < 12 * 12 * 12 * 6 && !r.Warning.empty(),
      "target above what the voxels support -> finest useful level with a warning",
      std::to_string(r.Tets.size() / 4) + " tets, level " + std::to_string(r.Levels) + "; " +
        r.Warning);
    CheckValidMesh("noisy/finest", r, noisy, true);
    ReductionOptions none;
    ok = Run(smo, none, r, err);
    Check(ok && r.EffectiveTargetRelativeError == 0.01 && !r.Warning.empty() &&
        r.RelativeRmsError <= 0.01,
      "no target -> default relative error 0.01 with a remark",
      r.Warning);
    const Volume tiny = rtest::MakeVolume(2, 2, 2, [](int i, int j, int k) { return i + 2 * j + 4 * k; });
    ok = Run(tiny, o, r, err);
    Check(ok && r.RelativeRmsError < 1e-5,
      "2x2x2 linear volume is fitted exactly (up to the 1e-6 regularisation)",
      std::to_string(r.Tets.size() / 4) + " tets, error " + Num(r.RelativeRmsError));
  }

  // --- Abort and progress
  // -------------------------------------------------------------------------
  {
    ReductionOptions o;
    o.TargetNumberOfTetrahedra = 30000;
    std::vector<double> prog;
    o.Progress = [&](double f) { prog.push_back(f); };
    ReductionResult r;
    std::string err;
    Run(sph, o, r, err);
    bool mono = !prog.empty() && prog.back() == 1.0;
    for (std::size_t i = 1; i < prog.size(); ++i)
    {
      mono = mono && prog[i] >= prog[i - 1];
    }
    Check(mono && prog.size() >= 10,
      "progress is monotone, ends at 1, reported often",
      std::to_string(prog.size()) + " reports");
    int calls = 0;
    o.Abort = [&]() { return ++calls > 3; };
    ReductionResult ra;
    const bool ok = Run(sph, o, ra, err);
    Check(ok && ra.Aborted && ra.Tets.empty(),
      "abort returns promptly with Aborted and no mesh",
      std::to_string(calls) + " abort checks");
  }

  // --- Real data: adaptive L2 vs uniform downsampling ------------------------------------------
  {
    Volume brain;
    if (rtest::LoadBrain(dataDir, brain))
    {
      const int m[3] = { 24, 24, 16 };
      std::int64_t count = 0;
      const double uni = UniformVtkError(brain, m, count);
      ReductionOptions o;
      o.TargetNumberOfTetrahedra = count;
      ReductionResult r;
      std::string err;
      Run(brain, o, r, err);
      CheckValidMesh("brain/bisection", r, brain, true);
      // The project's goal is a ratio of 0.5; this MRI volume reaches about 0.55 at this count
      // with the default flips and vertex relocation (0.59 with the relocation alone, 0.69
      // without either; its error curves are flat: texture and noise everywhere, see the
      // benchmark), so the test guards the measured level of improvement against regressions.
      Check(r.RelativeRmsError <= 0.57 * uni,
        "brainsmall: adaptive L2 RMS error at most 0.57x uniform vtkImageResample + "
        "vtkDataSetTriangleFilter at equal count",
        "ratio " + Num(r.RelativeRmsError / uni) + " (goal 0.5): adaptive " +
          Num(r.RelativeRmsError) + " (" + std::to_string(r.Tets.size() / 4) + " tets), uniform " +
          Num(uni) + " (" + std::to_string(count) + " tets)");
      // The refinement itself, without the flips (after them the local estimator's mesh ends
      // about 3% lower at this count, 2% higher at 107k cells).
      ReductionOptions of = o;
      of.FlipRounds = 0;
      ReductionResult rf;
      Run(brain, of, rf, err);
      ReductionOptions ol = of;
      ol.FitDrivenRefinement = false;
      ReductionResult rl;
      Run(brain, ol, rl, err);
      Check(rf.RelativeRmsError < rl.RelativeRmsError,
        "brainsmall: fit-driven refinement beats the local estimator alone at equal count "
        "(no flips)",
        Num(rf.RelativeRmsError) + " vs " + Num(rl.RelativeRmsError));
      Check(r.RelativeRmsError < 0.95 * rf.RelativeRmsError,
        "brainsmall: the default flips lower the error by at least 5%",
        Num(rf.RelativeRmsError) + " -> " + Num(r.RelativeRmsError));
    }
    else
    {
      std::printf("[SKIP] brainsmall.den not found in %s\n", dataDir.c_str());
    }
    Volume iron;
    if (rtest::LoadIron(dataDir, iron))
    {
      const int m[3] = { 25, 25, 25 };
      std::int64_t count = 0;
      const double uni = UniformVtkError(iron, m, count);
      ReductionOptions o;
      o.TargetNumberOfTetrahedra = count;
      ReductionResult r;
      std::string err;
      Run(iron, o, r, err);
      CheckValidMesh("iron/bisection", r, iron, true);
      // Sharp data at a high count: here the goal of 0.5 is met (measured 0.233 with the default
      // vertex relocation, 0.38 without).
      Check(r.RelativeRmsError <= 0.26 * uni,
        "ironProt: adaptive L2 RMS error at most 0.26x uniform vtkImageResample + "
        "vtkDataSetTriangleFilter at equal count",
        "ratio " + Num(r.RelativeRmsError / uni) + ": adaptive " + Num(r.RelativeRmsError) +
          " (" + std::to_string(r.Tets.size() / 4) + " tets), uniform " + Num(uni) + " (" +
          std::to_string(count) + " tets)");
    }
    else
    {
      std::printf("[SKIP] ironProt.vtk not found in %s\n", dataDir.c_str());
    }
  }

  std::printf("%d failure(s)\n", Failures);
  return Failures == 0 ? 0 : 1;
}
