// SPDX-License-Identifier: BSD-3-Clause
#include "VoxelSubsample.h"

#include "TetraBisection.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>

namespace tetracast
{
namespace detail
{

//------------------------------------------------------------------------------------------------
namespace
{
/// Element systems and value ranges of every cell from its voxels (mesh.Begin / End), without
/// keeping the moments.
void CellSystems(LeafMesh& mesh,
  const VoxelSet& vox,
  const ParallelFor& pf,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec)
{
  const std::int64_t nt = mesh.NumberOfTets();
  em.resize(10 * static_cast<std::size_t>(nt));
  eb.resize(4 * static_cast<std::size_t>(nt));
  ec.resize(static_cast<std::size_t>(nt));
  mesh.FLo.resize(static_cast<std::size_t>(nt));
  mesh.FHi.resize(static_cast<std::size_t>(nt));
  std::vector<Moments>().swap(mesh.Mom);
  RunFor(pf,
    nt,
    256,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        const double* P[4];
        for (int i = 0; i < 4; ++i)
        {
          P[i] = &mesh.X[3 * static_cast<std::size_t>(mesh.Tets[4 * t + i])];
        }
        RangeSystem(vox, mesh.Begin[t], mesh.End[t], P, &em[10 * t], &eb[4 * t], ec[t],
          mesh.FLo[t], mesh.FHi[t]);
      }
    });
}
} // namespace

//------------------------------------------------------------------------------------------------
double VoxelScaleRoughness(const VolumeGrid& grid, double invRange, const ParallelFor& pf)
{
  const int* d = grid.Dims;
  if (d[0] < 3 || d[1] < 3 || d[2] < 3)
  {
    return 0.0;
  }
  const std::size_t nx = static_cast<std::size_t>(d[0]);
  const std::size_t nxy = nx * static_cast<std::size_t>(d[1]);
  const float* f = grid.Values;
  std::vector<double> sum(static_cast<std::size_t>(d[2]), 0.0), count(sum.size(), 0.0);
  RunFor(pf,
    d[2] - 2,
    1,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t k = b + 1; k < e + 1; ++k)
      {
        double s = 0.0, n = 0.0;
        for (int j = 1; j + 1 < d[1]; ++j)
        {
          const std::size_t row = nx * j + nxy * k;
          for (int i = 1 + ((j + k) & 1); i + 1 < d[0]; i += 2) // i + j + k odd
          {
            const std::size_t q = row + i;
            const double c = f[q];
            const double m = (static_cast<double>(f[q - 1]) + f[q + 1] + f[q - nx] + f[q + nx] +
                               f[q - nxy] + f[q + nxy]) /
              6.0;
            const double r = (c - m) * invRange;
            if (std::isfinite(r))
            {
              s += r * r;
              n += 1.0;
            }
          }
        }
        sum[k] = s;
        count[k] = n;
      }
    });
  double s = 0.0, n = 0.0;
  for (std::size_t k = 0; k < sum.size(); ++k)
  {
    s += sum[k];
    n += count[k];
  }
  return n > 0.0 ? std::sqrt(s / n) : 0.0;
}

//------------------------------------------------------------------------------------------------
void SubsampleVoxels(LeafMesh& mesh,
  VoxelSet& vox,
  int stride,
  const ParallelFor& pf,
  VoxelSet& spare,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec)
{
  const std::int64_t nt = mesh.NumberOfTets();
  auto kept = [&](std::uint32_t p)
  {
    int i, j, k;
    vox.Decode(p, i, j, k);
    return OnLattice(i, j, k, stride);
  };
  std::vector<std::uint32_t> start(static_cast<std::size_t>(nt) + 1, 0);
  RunFor(pf,
    nt,
    1024,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        std::uint32_t n = 0;
        for (std::uint32_t q = mesh.Begin[t]; q < mesh.End[t]; ++q)
        {
          n += kept(vox.Pos[q]) ? 1u : 0u;
        }
        start[t + 1] = n;
      }
    });
  for (std::int64_t t = 0; t < nt; ++t)
  {
    start[t + 1] += start[t];
  }
  decltype(vox.Pos) pos(start[nt]);
  decltype(vox.Val) val(start[nt]);
  RunFor(pf,
    nt,
    1024,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        std::uint32_t at = start[t];
        for (std::uint32_t q = mesh.Begin[t]; q < mesh.End[t]; ++q)
        {
          if (kept(vox.Pos[q]))
          {
            pos[at] = vox.Pos[q];
            val[at] = vox.Val[q];
            ++at;
          }
        }
      }
    });
  vox.Pos.swap(pos);
  vox.Val.swap(val);
  // The positions' array is kept for PartitionAllVoxels (its cell-per-voxel table: memory
  // touched again rather than taken afresh); the values go, which keeps the peak below that
  // of the passes on every voxel.
  spare.Pos.swap(pos);
  decltype(vox.Val)().swap(val);
  for (std::int64_t t = 0; t < nt; ++t)
  {
    mesh.Begin[t] = start[t];
    mesh.End[t] = start[t + 1];
  }
  CellSystems(mesh, vox, pf, em, eb, ec);
}

//------------------------------------------------------------------------------------------------
namespace
{
/// Point location by walking: from a cell, across the face opposite its most negative
/// barycentric coordinate, until one holds the point.
struct Walker
{
  const std::vector<double>& R;        ///< 12 per cell (BarycentricMap)
  const std::vector<std::int32_t>& N;  ///< 4 per cell, neighbour opposite vertex i, -1 none
  std::int64_t NumberOfCells;
  /// Searches over all cells left (each costs a pass over the cells: a mesh that needed many
  /// is not a partition of the box, and gets an error rather than hours of searching).
  std::atomic<std::int64_t>* FullSearches;

  /// The smallest barycentric coordinate of (x, y, z) in cell t and its index.
  int Worst(std::int64_t t, double x, double y, double z, double& lmin) const
  {
    const double* r = &this->R[12 * static_cast<std::size_t>(t)];
    const double qx = x - r[9], qy = y - r[10], qz = z - r[11];
    double l[4];
    l[1] = r[0] * qx + r[1] * qy + r[2] * qz;
    l[2] = r[3] * qx + r[4] * qy + r[5] * qz;
    l[3] = r[6] * qx + r[7] * qy + r[8] * qz;
    l[0] = 1.0 - l[1] - l[2] - l[3];
    int w = 0;
    for (int i = 1; i < 4; ++i)
    {
      if (l[i] < l[w])
      {
        w = i;
      }
    }
    lmin = std::isnan(l[w]) ? -std::numeric_limits<double>::infinity() : l[w];
    return w;
  }

  /// The cell that holds (x, y, z), from cell @a t; -1 when none does (beyond rounding).
  std::int64_t Locate(std::int64_t t, double x, double y, double z) const
  {
    // Voxels on a face (most of them lie on the bisection's lattice planes) take the first
    // cell reached that holds them within rounding.
    constexpr double Inside = -1e-12;
    constexpr int MaxSteps = 256;
    for (int step = 0; step < MaxSteps; ++step)
    {
      double lmin;
      const int w = this->Worst(t, x, y, z, lmin);
      if (lmin >= Inside)
      {
        return t;
      }
      const std::int32_t n = this->N[4 * static_cast<std::size_t>(t) + w];
      if (n < 0)
      {
        if (lmin > -1e-9)
        {
          return t; // on the box's boundary, beyond it only by rounding
        }
        break;
      }
      t = n;
    }
    // A walk can circle in a mesh that is not Delaunay (rare, and never far from the start):
    // the cell whose smallest coordinate is the largest, over all cells.
    if (this->FullSearches->fetch_sub(1) <= 0)
    {
      return -1;
    }
    std::int64_t best = -1;
    double bestL = -std::numeric_limits<double>::infinity();
    for (std::int64_t c = 0; c < this->NumberOfCells; ++c)
    {
      double lmin;
      this->Worst(c, x, y, z, lmin);
      if (lmin > bestL)
      {
        bestL = lmin;
        best = c;
      }
    }
    return bestL > -1e-6 ? best : -1;
  }
};
} // namespace

bool PartitionAllVoxels(const VolumeGrid& grid,
  double fmin,
  double invRange,
  int stride,
  LeafMesh& mesh,
  VoxelSet& vox,
  VoxelSet& spare,
  const ParallelFor& pf,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec)
{
  const int* d = grid.Dims;
  const std::size_t nx = static_cast<std::size_t>(d[0]);
  const std::size_t nxy = nx * static_cast<std::size_t>(d[1]);
  const std::size_t nvox = nxy * static_cast<std::size_t>(d[2]);
  const std::int64_t nt = mesh.NumberOfTets();
  const std::int64_t nv = static_cast<std::int64_t>(mesh.X.size() / 3);
  if (nt <= 0)
  {
    return vox.Pos.empty();
  }

  // The cell of every voxel, None for none (non-finite), in the memory of the set-aside
  // positions (as many as the finite voxels: all of them, as a rule): first those of the
  // lattice voxels.
  constexpr std::uint32_t None = ~std::uint32_t(0);
  decltype(vox.Pos) own;
  own.swap(spare.Pos);
  own.resize(nvox);
  RunFor(pf,
    d[2],
    1,
    [&](std::int64_t k0, std::int64_t k1)
    { std::fill(own.begin() + k0 * nxy, own.begin() + k1 * nxy, None); });
  RunFor(pf,
    nt,
    1024,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        for (std::uint32_t q = mesh.Begin[t]; q < mesh.End[t]; ++q)
        {
          int i, j, k;
          vox.Decode(vox.Pos[q], i, j, k);
          own[i + nx * j + nxy * k] = static_cast<std::uint32_t>(t);
        }
      }
    });
  // The lattice voxels are no longer needed as such.
  decltype(vox.Pos)().swap(vox.Pos);
  decltype(vox.Val)().swap(vox.Val);

  // Face neighbours (opposite vertex i) and barycentric maps of the cells.
  std::vector<std::int64_t> vtStart;
  std::vector<std::int32_t> vtList;
  VertexCorners(mesh.Tets, nv, vtStart, vtList);
  std::vector<std::int32_t> nbr(4 * static_cast<std::size_t>(nt), -1);
  std::vector<double> maps(12 * static_cast<std::size_t>(nt));
  RunFor(pf,
    nt,
    1024,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        const std::int32_t* tv = &mesh.Tets[4 * t];
        const double* P[4];
        for (int i = 0; i < 4; ++i)
        {
          P[i] = &mesh.X[3 * static_cast<std::size_t>(tv[i])];
        }
        if (!BarycentricMap(P, &maps[12 * t]))
        {
          // A flat cell holds no voxel: every coordinate NaN, so that no walk stops there.
          std::fill(&maps[12 * t], &maps[12 * t] + 12, std::numeric_limits<double>::quiet_NaN());
        }
        for (int i = 0; i < 4; ++i)
        {
          const std::int32_t a = tv[(i + 1) & 3], fb = tv[(i + 2) & 3], fc = tv[(i + 3) & 3];
          for (std::int64_t q = vtStart[a]; q < vtStart[a + 1]; ++q)
          {
            const std::int32_t s = vtList[q] / 4;
            if (s == t)
            {
              continue;
            }
            const std::int32_t* sv = &mesh.Tets[4 * static_cast<std::size_t>(s)];
            const bool hasB = sv[0] == fb || sv[1] == fb || sv[2] == fb || sv[3] == fb;
            const bool hasC = sv[0] == fc || sv[1] == fc || sv[2] == fc || sv[3] == fc;
            if (hasB && hasC)
            {
              nbr[4 * t + i] = s;
              break;
            }
          }
        }
      }
    });
  std::vector<std::int64_t>().swap(vtStart);
  std::vector<std::int32_t>().swap(vtList);

  // Every other finite voxel, row by row: a voxel the current cell still holds takes it (its
  // coordinates stepped along the row), else a walk starts across the face it left by (or, at
  // the start of a row, at the cell of the first lattice voxel ahead): about 2.4 cells visited
  // per walk, a walk for 2 voxels in 5 (Colin27 resampled to 256^3, 200k cells, 1 in 4).
  std::atomic<std::int64_t> fullSearches(1024);
  const Walker walker{ maps, nbr, nt, &fullSearches };
  const float* f = grid.Values;
  std::atomic<bool> lost(false);
  RunFor(pf,
    d[2],
    1,
    [&](std::int64_t k0, std::int64_t k1)
    {
      for (std::int64_t k = k0; k < k1; ++k)
      {
        for (int j = 0; j < d[1]; ++j)
        {
          const std::size_t row = nx * j + nxy * k;
          // The walk's cell t and the voxel's coordinates in it, stepped along the row by the
          // map's first column (a few ulps from Locate's own values; the same tolerance).
          std::uint32_t t = None;
          double l1 = 0.0, l2 = 0.0, l3 = 0.0;
          const double* r = nullptr;
          for (int i = 0; i < d[0]; ++i)
          {
            if (t != None)
            {
              l1 += r[0];
              l2 += r[3];
              l3 += r[6];
            }
            if (own[row + i] != None || !std::isfinite(f[row + i]))
            {
              continue; // a lattice voxel (its cell known) or none to place
            }
            if (t != None && l1 >= -1e-12 && l2 >= -1e-12 && l3 >= -1e-12 &&
              1.0 - l1 - l2 - l3 >= -1e-12)
            {
              own[row + i] = t;
              continue;
            }
            std::uint32_t start = t;
            if (t != None)
            {
              // Left the cell: start across the face of the most negative coordinate.
              const double l[4] = { 1.0 - l1 - l2 - l3, l1, l2, l3 };
              int w = 0;
              for (int a = 1; a < 4; ++a)
              {
                if (l[a] < l[w])
                {
                  w = a;
                }
              }
              const std::int32_t across = nbr[4 * static_cast<std::size_t>(t) + w];
              start = across >= 0 ? static_cast<std::uint32_t>(across) : t;
            }
            for (int a = 1; start == None && a <= stride && i + a < d[0]; ++a)
            {
              start = own[row + i + a];
            }
            const std::int64_t found = walker.Locate(start == None ? 0 : start,
              static_cast<double>(i), static_cast<double>(j), static_cast<double>(k));
            if (found < 0)
            {
              lost = true;
              t = None;
              continue;
            }
            t = static_cast<std::uint32_t>(found);
            own[row + i] = t;
            r = &maps[12 * static_cast<std::size_t>(t)];
            const double qx = i - r[9], qy = j - r[10], qz = k - r[11];
            l1 = r[0] * qx + r[1] * qy + r[2] * qz;
            l2 = r[3] * qx + r[4] * qy + r[5] * qz;
            l3 = r[6] * qx + r[7] * qy + r[8] * qz;
          }
        }
      }
    });
  if (lost)
  {
    return false;
  }
  std::vector<double>().swap(maps);
  std::vector<std::int32_t>().swap(nbr);

  // Counting sort by cell, stable in grid order (the order does not depend on the chunks).
  const std::int64_t nchunks = std::min<std::int64_t>(d[2], 8);
  auto chunkK = [&](std::int64_t c) { return static_cast<std::size_t>(d[2] * c / nchunks); };
  std::vector<std::uint32_t> count(static_cast<std::size_t>(nchunks * nt), 0);
  // Both passes visit the placed voxels of one chunk of slabs in grid order.
  auto forPlaced = [&](std::int64_t c, auto&& visit)
  {
    for (std::size_t q = chunkK(c) * nxy; q < chunkK(c + 1) * nxy; ++q)
    {
      if (own[q] != None)
      {
        visit(q, own[q]);
      }
    }
  };
  RunFor(pf,
    nchunks,
    1,
    [&](std::int64_t c0, std::int64_t c1)
    {
      for (std::int64_t c = c0; c < c1; ++c)
      {
        std::uint32_t* cnt = &count[c * nt];
        forPlaced(c, [&](std::size_t, std::uint32_t t) { ++cnt[t]; });
      }
    });
  const std::uint32_t n = ChunkOffsets(count,
    static_cast<std::size_t>(nt),
    nchunks,
    [&](std::size_t t, std::uint32_t begin, std::uint32_t end)
    {
      mesh.Begin[t] = begin;
      mesh.End[t] = end;
    });
  vox.Pos.resize(n);
  vox.Val.resize(n);
  RunFor(pf,
    nchunks,
    1,
    [&](std::int64_t c0, std::int64_t c1)
    {
      for (std::int64_t c = c0; c < c1; ++c)
      {
        std::uint32_t* at = &count[c * nt];
        forPlaced(c,
          [&](std::size_t q, std::uint32_t t)
          {
            const std::uint32_t s = at[t]++;
            const std::uint32_t i = static_cast<std::uint32_t>(q % nx);
            const std::uint32_t j =
              static_cast<std::uint32_t>((q / nx) % static_cast<std::size_t>(d[1]));
            const std::uint32_t k = static_cast<std::uint32_t>(q / nxy);
            vox.Pos[s] = i | (j << vox.ShiftY) | (k << vox.ShiftZ);
            vox.Val[s] = NormalisedVoxel(f[q], fmin, invRange);
          });
      }
    });
  decltype(own)().swap(own);
  CellSystems(mesh, vox, pf, em, eb, ec);
  return true;
}

} // namespace detail
} // namespace tetracast
