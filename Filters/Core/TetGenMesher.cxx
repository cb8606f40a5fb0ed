// SPDX-License-Identifier: BSD-3-Clause
#include "TetGenMesher.h"

#include <tetgen.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <new>

namespace tetracast
{
namespace detail
{

namespace
{
/// True when the points span 3-D space. TetGen's exact predicates assert (abort the process,
/// even with TETLIBRARY) on a point set with a flat bounding box, so flat sets must not reach it.
bool SpansVolume(const double* p, std::size_t n)
{
  if (n < 4)
  {
    return false;
  }
  auto d2 = [&](std::size_t a, std::size_t b)
  {
    double s = 0.0;
    for (int k = 0; k < 3; ++k)
    {
      s += (p[3 * a + k] - p[3 * b + k]) * (p[3 * a + k] - p[3 * b + k]);
    }
    return s;
  };
  std::size_t i1 = 0;
  for (std::size_t i = 1; i < n; ++i)
  {
    i1 = d2(i, 0) > d2(i1, 0) ? i : i1;
  }
  const double scale2 = d2(i1, 0);
  if (!(scale2 > 0.0))
  {
    return false;
  }
  const double u[3] = { p[3 * i1] - p[0], p[3 * i1 + 1] - p[1], p[3 * i1 + 2] - p[2] };
  std::size_t i2 = 0;
  double best = 0.0, nrm[3] = { 0, 0, 0 };
  for (std::size_t i = 1; i < n; ++i)
  {
    const double v[3] = { p[3 * i] - p[0], p[3 * i + 1] - p[1], p[3 * i + 2] - p[2] };
    const double c[3] = { u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2],
      u[0] * v[1] - u[1] * v[0] };
    const double a = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
    if (a > best)
    {
      best = a;
      i2 = i;
      std::copy(c, c + 3, nrm);
    }
  }
  if (!(best > 1e-24 * scale2 * scale2))
  {
    return false;
  }
  (void)i2;
  const double nl = std::sqrt(best);
  for (std::size_t i = 1; i < n; ++i)
  {
    const double v[3] = { p[3 * i] - p[0], p[3 * i + 1] - p[1], p[3 * i + 2] - p[2] };
    if (std::fabs(nrm[0] * v[0] + nrm[1] * v[1] + nrm[2] * v[2]) / nl > 1e-12 * std::sqrt(scale2))
    {
      return true;
    }
  }
  return false;
}
} // namespace

bool TetGenDelaunay(const std::vector<double>& X,
  std::size_t count,
  const double spacing[3],
  LeafMesh& mesh,
  std::vector<std::int32_t>& neighbors,
  std::string& error)
{
  tetgenio in;
  tetgenio out;
  in.firstnumber = 0;
  in.numberofpoints = static_cast<int>(count);
  in.pointlist = new REAL[3 * count]; // owned (and freed) by tetgenio
  // Delaunay in physical space, where the cells are meant to be well shaped. For extreme
  // anisotropy (the fuzzer: spacing 1e5 : 1e-4 : 1e-6) TetGen's predicates see nearly coplanar
  // points everywhere and return flat tetrahedra; beyond a spacing ratio of 1e3 the axes are
  // compressed to that ratio (a monotone rescaling of each axis keeps the points' order and the
  // box, and the tetrahedralization stays valid in the true coordinates).
  double smin = std::min(std::min(spacing[0], spacing[1]), spacing[2]);
  double scale[3];
  for (int a = 0; a < 3; ++a)
  {
    scale[a] = std::min(spacing[a] / smin, 1e3);
  }
  for (std::size_t i = 0; i < count; ++i)
  {
    for (int a = 0; a < 3; ++a)
    {
      in.pointlist[3 * i + a] = X[3 * i + a] * scale[a];
    }
  }
  // z: zero-based ids, n: neighbours, Q: quiet. No quality switch: Steiner points would break
  // the error-driven vertex budget, and the Delaunay criterion alone already maximises the
  // minimum angle of the triangulation of this point set.
  if (!SpansVolume(in.pointlist, count))
  {
    error = "TetGen strategy: the selected vertices are coplanar (no tetrahedralization)";
    return false;
  }
  char switches[] = "zQn";
  try
  {
    tetrahedralize(switches, &in, &out);
  }
  catch (int code)
  {
    error = "TetGen failed with code " + std::to_string(code);
    return false;
  }
  catch (const std::bad_alloc&)
  {
    throw; // ReduceVolume reports it as out of memory
  }
  catch (...)
  {
    error = "TetGen failed";
    return false;
  }
  if (out.numberoftetrahedra <= 0 || out.numberofpoints < 4 || !out.neighborlist)
  {
    error = "TetGen returned no tetrahedra";
    return false;
  }
  const std::size_t np = static_cast<std::size_t>(out.numberofpoints);
  mesh.X.resize(3 * np);
  for (std::size_t i = 0; i < np; ++i)
  {
    for (int a = 0; a < 3; ++a)
    {
      // Input points come back unchanged; map TetGen's copy back to index space only for any
      // point it may have added.
      mesh.X[3 * i + a] = i < count ? X[3 * i + a] : out.pointlist[3 * i + a] / scale[a];
    }
  }
  const std::size_t nt = static_cast<std::size_t>(out.numberoftetrahedra);
  const int nc = out.numberofcorners;
  mesh.Tets.resize(4 * nt);
  neighbors.resize(4 * nt);
  for (std::size_t t = 0; t < nt; ++t)
  {
    std::int32_t v[4];
    std::int32_t n[4];
    for (int i = 0; i < 4; ++i)
    {
      v[i] = out.tetrahedronlist[nc * t + i];
      n[i] = out.neighborlist[4 * t + i];
    }
    const double* P[4];
    for (int i = 0; i < 4; ++i)
    {
      P[i] = &mesh.X[3 * static_cast<std::size_t>(v[i])];
    }
    const double a[3] = { P[1][0] - P[0][0], P[1][1] - P[0][1], P[1][2] - P[0][2] };
    const double b[3] = { P[2][0] - P[0][0], P[2][1] - P[0][1], P[2][2] - P[0][2] };
    const double c[3] = { P[3][0] - P[0][0], P[3][1] - P[0][1], P[3][2] - P[0][2] };
    const double det = a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0]) +
      a[2] * (b[0] * c[1] - b[1] * c[0]);
    if (det == 0.0 || !std::isfinite(det))
    {
      error = "TetGen strategy: TetGen returned a flat tetrahedron (degenerate vertex set)";
      return false;
    }
    if (det < 0.0)
    {
      std::swap(v[2], v[3]);
      std::swap(n[2], n[3]); // neighbour i stays opposite vertex i
    }
    for (int i = 0; i < 4; ++i)
    {
      mesh.Tets[4 * t + i] = v[i];
      neighbors[4 * t + i] = n[i];
    }
  }
  return true;
}

bool AssignVoxels(LeafMesh& mesh,
  const std::vector<std::int32_t>& neighbors,
  VoxelSet& vox,
  const ParallelFor& pf,
  Monitor* mon)
{
  const std::int64_t nt = mesh.NumberOfTets();
  // Affine maps lambda_(1..3) = R (x - P0) per cell.
  std::vector<double> aff(12 * nt);
  RunFor(pf,
    nt,
    1024,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        const double* P[4];
        for (int i = 0; i < 4; ++i)
        {
          P[i] = &mesh.X[3 * static_cast<std::size_t>(mesh.Tets[4 * t + i])];
        }
        BarycentricMap(P, &aff[12 * t]);
      }
    });
  auto bary = [&](std::int64_t t, double x, double y, double z, double l[4])
  {
    const double* R = &aff[12 * t];
    const double q[3] = { x - R[9], y - R[10], z - R[11] };
    l[1] = R[0] * q[0] + R[1] * q[1] + R[2] * q[2];
    l[2] = R[3] * q[0] + R[4] * q[1] + R[5] * q[2];
    l[3] = R[6] * q[0] + R[7] * q[1] + R[8] * q[2];
    l[0] = 1.0 - l[1] - l[2] - l[3];
  };
  // Visibility walk: step across the face with the most negative barycentric coordinate. It
  // terminates on Delaunay meshes; the step guard and the exhaustive fallback only protect
  // against rounding near degenerate configurations.
  auto locate = [&](std::int64_t start, double x, double y, double z) -> std::int64_t
  {
    std::int64_t t = start;
    double l[4];
    for (int step = 0; step < 20000; ++step)
    {
      bary(t, x, y, z, l);
      int worst = 0;
      for (int i = 1; i < 4; ++i)
      {
        if (l[i] < l[worst])
        {
          worst = i;
        }
      }
      if (l[worst] >= -1e-12)
      {
        return t;
      }
      const std::int32_t n = neighbors[4 * t + worst];
      if (n < 0)
      {
        return t; // outside the hull only by rounding: the box is the hull
      }
      t = n;
    }
    std::int64_t best = 0;
    double bestMin = -std::numeric_limits<double>::max();
    for (std::int64_t c = 0; c < nt; ++c)
    {
      bary(c, x, y, z, l);
      const double mn = std::min(std::min(l[0], l[1]), std::min(l[2], l[3]));
      if (mn > bestMin)
      {
        bestMin = mn;
        best = c;
      }
    }
    return best;
  };

  const std::int64_t nvox = static_cast<std::int64_t>(vox.Pos.size());
  std::vector<std::uint32_t> owner(nvox);
  constexpr std::int64_t Block = 4096;
  const std::int64_t nblocks = (nvox + Block - 1) / Block;
  if (mon && mon->Aborted())
  {
    return false;
  }
  RunFor(pf,
    nblocks,
    4,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t blk = b; blk < e; ++blk)
      {
        std::int64_t cur = 0; // a fixed start per block keeps the result independent of the split
        const std::int64_t i1 = std::min(nvox, (blk + 1) * Block);
        for (std::int64_t q = blk * Block; q < i1; ++q)
        {
          int x, y, z;
          vox.Decode(vox.Pos[q], x, y, z);
          cur = locate(cur, x, y, z);
          owner[q] = static_cast<std::uint32_t>(cur);
        }
      }
    });
  if (mon && mon->Aborted())
  {
    return false;
  }

  // In-place bucket permutation of the voxels by owner (American flag sort): no second copy of
  // the 8-byte voxel records, only the 4-byte owner array.
  std::vector<std::uint32_t> start(nt + 1, 0);
  for (std::int64_t q = 0; q < nvox; ++q)
  {
    ++start[owner[q] + 1];
  }
  for (std::int64_t t = 0; t < nt; ++t)
  {
    start[t + 1] += start[t];
  }
  std::vector<std::uint32_t> next(start.begin(), start.end() - 1);
  for (std::int64_t t = 0; t < nt; ++t)
  {
    while (next[t] < start[t + 1])
    {
      const std::uint32_t i = next[t];
      const std::uint32_t o = owner[i];
      if (o == static_cast<std::uint32_t>(t))
      {
        ++next[t];
        continue;
      }
      const std::uint32_t j = next[o]++;
      std::swap(vox.Pos[i], vox.Pos[j]);
      std::swap(vox.Val[i], vox.Val[j]);
      std::swap(owner[i], owner[j]);
    }
  }
  owner.clear();
  owner.shrink_to_fit();

  mesh.Begin.resize(nt);
  mesh.End.resize(nt);
  mesh.Mom.assign(nt, Moments());
  mesh.Level.assign(nt, 0);
  RunFor(pf,
    nt,
    256,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        mesh.Begin[t] = start[t];
        mesh.End[t] = start[t + 1];
        const double* o = &mesh.X[3 * static_cast<std::size_t>(mesh.Tets[4 * t])];
        Moments m;
        for (std::uint32_t q = start[t]; q < start[t + 1]; ++q)
        {
          int x, y, z;
          vox.Decode(vox.Pos[q], x, y, z);
          const float v = vox.Val[q];
          m.Add(x - o[0], y - o[1], z - o[2], v);
          m.FMin = std::min(m.FMin, v);
          m.FMax = std::max(m.FMax, v);
        }
        mesh.Mom[t] = m;
      }
    });
  return true;
}

} // namespace detail
} // namespace tetracast
