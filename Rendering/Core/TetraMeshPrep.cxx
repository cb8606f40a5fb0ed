// SPDX-License-Identifier: BSD-3-Clause
// PreparedMesh: the preprocessing of paper section 2.1 (and the gradient interpolants of
// section 3). See TetraMeshPrep.h for the data layout and the shared-plane invariant.
#include "TetraMeshPrep.h"

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <limits>
#include <utility>

namespace tetracast
{

namespace
{

struct FaceRecord
{
  std::int32_t Key[3]; ///< sorted vertex ids (16 bytes a face: the list is 4 per cell)
  std::int32_t Slot;   ///< tet * 4 + face
};

/// Ids, then slot: ids and slots are non-negative, so two 64-bit words compare in that order.
inline bool FaceLess(const FaceRecord& a, const FaceRecord& b)
{
  const auto hi = [](const FaceRecord& r)
  { return static_cast<std::uint64_t>(r.Key[0]) << 32 | static_cast<std::uint32_t>(r.Key[1]); };
  const auto lo = [](const FaceRecord& r)
  { return static_cast<std::uint64_t>(r.Key[2]) << 32 | static_cast<std::uint32_t>(r.Slot); };
  const std::uint64_t ha = hi(a), hb = hi(b);
  return ha < hb || (ha == hb && lo(a) < lo(b));
}

inline bool SameFace(const FaceRecord& a, const FaceRecord& b)
{
  return a.Key[0] == b.Key[0] && a.Key[1] == b.Key[1] && a.Key[2] == b.Key[2];
}

inline void Cross(const double a[3], const double b[3], double c[3])
{
  c[0] = a[1] * b[2] - a[2] * b[1];
  c[1] = a[2] * b[0] - a[0] * b[2];
  c[2] = a[0] * b[1] - a[1] * b[0];
}

inline double Dot(const double a[3], const double b[3])
{
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

/// Solves eq. 2 for the linear function through four vertex values, relative to vertex 0 (the
/// per-tet origin that keeps the solve well conditioned), returning a in the local frame and the
/// gradient. Returns false for a numerically flat tetrahedron (@a flat set) or a non-finite
/// result.
bool SolveLinear(const double* p[4],
  const double f[4],
  double& a,
  double g[3],
  double& volume6,
  bool& flat)
{
  double e[3][3];
  double lmax2 = 0.0;
  for (int i = 0; i < 3; ++i)
  {
    for (int k = 0; k < 3; ++k)
    {
      e[i][k] = p[i + 1][k] - p[0][k];
    }
    lmax2 = std::max(lmax2, Dot(e[i], e[i]));
  }
  double c23[3], c31[3], c12[3];
  Cross(e[1], e[2], c23);
  Cross(e[2], e[0], c31);
  Cross(e[0], e[1], c12);
  const double det = Dot(e[0], c23);
  volume6 = det;
  // Relative threshold: the solve amplifies rounding by about lmax^3 / |det|.
  const double lmax3 = lmax2 * std::sqrt(lmax2);
  flat = !(std::fabs(det) > 1e-13 * lmax3);
  if (flat)
  {
    return false;
  }
  const double d1 = f[1] - f[0], d2 = f[2] - f[0], d3 = f[3] - f[0];
  for (int k = 0; k < 3; ++k)
  {
    g[k] = (d1 * c23[k] + d2 * c31[k] + d3 * c12[k]) / det;
  }
  a = f[0] - Dot(g, p[0]);
  return std::isfinite(a) && std::isfinite(g[0]) && std::isfinite(g[1]) && std::isfinite(g[2]);
}

void RunFor(const ParallelFor& pf,
  std::int64_t n,
  std::int64_t grain,
  const std::function<void(std::int64_t, std::int64_t)>& body)
{
  if (pf)
  {
    pf(n, grain, body);
  }
  else
  {
    body(0, n);
  }
}

/// 21 bits of @a x spread to every third bit (a Morton code's axis).
inline std::uint64_t SpreadBits(std::uint64_t x)
{
  x &= 0x1FFFFF;
  x = (x | x << 32) & 0x1F00000000FFFFULL;
  x = (x | x << 16) & 0x1F0000FF0000FFULL;
  x = (x | x << 8) & 0x100F00F00F00F00FULL;
  x = (x | x << 4) & 0x10C30C30C30C30C3ULL;
  x = (x | x << 2) & 0x1249249249249249ULL;
  return x;
}

/// The tetrahedra (and their cell scalars) sorted by the Morton code of their centroids, ties
/// in input order. A walk step loads its cell's record (three cache lines) by the neighbour
/// index: with neighbours near in memory, consecutive steps and neighbouring rays share cache
/// lines and pages. Measured on the report's 200k-cell scenes (500x500, two threads): 2-12 %
/// less frame time on the reduction's output, whose refinement order is already coherent;
/// unordered inputs gain more. Planes, neighbours and the face matching depend on vertex ids,
/// not on the cell order; what does follow the stored order are sums over cells (the mean edge,
/// the vertex gradients: last bits) and the orientation of a face between two flat cells.
/// The replayed report scenes and TestCellOrder render bit-identically in both orders.
/// @a lp: the points in the local frame, @a lo / @a hi the local bounds.
void SpatialOrder(const TetMeshInput& mesh,
  const double* lp,
  const double lo[3],
  const double hi[3],
  const ParallelFor& parallelFor,
  std::vector<std::int64_t, DefaultInitAllocator<std::int64_t>>& tets,
  std::vector<double, DefaultInitAllocator<double>>& cellScalars)
{
  const std::int64_t nt = mesh.NumberOfTets;
  // One scale for the three axes (cubic Morton cells on elongated boxes), 2^21 - 1 cells along
  // the longest; Build has refused zero and infinite extents.
  const double extent = std::max(hi[0] - lo[0], std::max(hi[1] - lo[1], hi[2] - lo[2]));
  const double scale = 2097151.0 / extent;
  std::vector<std::pair<std::uint64_t, std::int64_t>,
    DefaultInitAllocator<std::pair<std::uint64_t, std::int64_t>>>
    key(nt); // all set below
  RunFor(parallelFor,
    nt,
    4096,
    [&](std::int64_t begin, std::int64_t end)
    {
      for (std::int64_t t = begin; t < end; ++t)
      {
        std::uint64_t code = 0;
        for (int k = 0; k < 3; ++k)
        {
          double c = 0.0;
          for (int v = 0; v < 4; ++v)
          {
            c += 0.25 * lp[3 * mesh.Tets[4 * t + v] + k];
          }
          const double q = (c - lo[k]) * scale;
          const double clamped = q > 0.0 ? std::min(2097151.0, q) : 0.0; // NaN: 0
          code |= SpreadBits(static_cast<std::uint64_t>(clamped)) << k;
        }
        key[t] = { code, t };
      }
    });
  std::sort(key.begin(), key.end());
  tets.resize(4 * static_cast<std::size_t>(nt));
  if (mesh.CellScalars)
  {
    cellScalars.resize(nt);
  }
  for (std::int64_t i = 0; i < nt; ++i)
  {
    const std::int64_t t = key[i].second;
    std::copy(mesh.Tets + 4 * t, mesh.Tets + 4 * t + 4, tets.data() + 4 * i);
    if (mesh.CellScalars)
    {
      cellScalars[i] = mesh.CellScalars[t];
    }
  }
}

} // namespace

PreparedMesh::PreparedMesh()
  : Internal(new Impl)
{
}

PreparedMesh::~PreparedMesh() = default;

bool PreparedMesh::HasGradients() const
{
  return this->Internal->Gradients;
}

bool PreparedMesh::HasCellScalars() const
{
  return this->Internal->CellData;
}

bool PreparedMesh::HasSmoothGradients() const
{
  return this->Internal->SmoothGradients;
}

void PreparedMesh::ReleaseGradients()
{
  this->Internal->Gradients = false;
  this->Internal->SmoothGradients = false;
  std::vector<float>().swap(this->Internal->GradientCoeffs);
}

bool PreparedMesh::HasVertices() const
{
  return !this->Internal->TetIds.empty();
}

void PreparedMesh::ReleaseVertices()
{
  std::vector<std::int32_t>().swap(this->Internal->TetIds);
  std::vector<double>().swap(this->Internal->LocalPoints);
}

std::int64_t PreparedMesh::GetNumberOfTets() const
{
  return this->Internal->NumberOfTets;
}

std::int64_t PreparedMesh::GetNumberOfBoundaryFaces() const
{
  return this->Internal->Boundary.GetNumberOfTriangles();
}

std::int64_t PreparedMesh::GetNumberOfUnmatchedFaces() const
{
  return this->Internal->NumberOfUnmatchedFaces;
}

std::int64_t PreparedMesh::GetNumberOfDegenerateTets() const
{
  return this->Internal->NumberOfDegenerate;
}

void PreparedMesh::GetScalarRange(double range[2]) const
{
  range[0] = this->Internal->ScalarRange[0];
  range[1] = this->Internal->ScalarRange[1];
}

void PreparedMesh::GetBounds(double bounds[6]) const
{
  std::copy(this->Internal->Bounds, this->Internal->Bounds + 6, bounds);
}

std::size_t PreparedMesh::GetMemoryBytes() const
{
  const Impl& m = *this->Internal;
  return m.Cells.capacity() * sizeof(Impl::TetRecord) + m.Flags.capacity() +
    m.GradientCoeffs.capacity() * sizeof(float) + m.Boundary.GetMemoryBytes() +
    m.LocalPoints.capacity() * sizeof(double) + m.TetIds.capacity() * sizeof(std::int32_t);
}

bool PreparedMesh::Build(const TetMeshInput& input,
  bool needGradients,
  bool smoothGradients,
  std::string& error,
  const ParallelFor& parallelFor,
  bool keepVertices)
{
  // What was built before memory ran out is freed at once; assigning an empty record
  // allocates nothing, so the cleanup cannot throw again.
  return ReportExceptions(
    "PreparedMesh",
    error,
    [&]
    {
      return this->BuildUnguarded(
        input, needGradients, smoothGradients, error, parallelFor, keepVertices);
    },
    [&] { *this->Internal = Impl(); });
}

bool PreparedMesh::BuildUnguarded(const TetMeshInput& input,
  bool needGradients,
  bool smoothGradients,
  std::string& error,
  const ParallelFor& parallelFor,
  bool keepVertices)
{
  this->Internal.reset(new Impl);
  Impl& m = *this->Internal;
  // The cells in spatial order (below) once the local frame is set; checks and messages see
  // the input's order.
  TetMeshInput mesh = input;
  const std::int64_t nt = mesh.NumberOfTets;
  const std::int64_t np = mesh.NumberOfPoints;
  const bool cellData = mesh.CellScalars != nullptr;
  m.CellData = cellData;
  if (nt <= 0 || np <= 0 || !mesh.Tets || !mesh.Points || (!mesh.Scalars && !cellData))
  {
    error = "PreparedMesh: the mesh has no tetrahedra, no points or no scalars";
    return false;
  }
  // Neighbour slots are tet * 4 + face in 32 bits, and so are the point ids of the face list.
  if (nt > (std::int64_t(1) << 29))
  {
    error = "PreparedMesh: more than 2^29 tetrahedra are not supported";
    return false;
  }
  for (std::int64_t i = 0; i < 4 * nt; ++i)
  {
    if (mesh.Tets[i] < 0 || mesh.Tets[i] >= np)
    {
      error = "PreparedMesh: tetrahedron " + std::to_string(i / 4) + " has a point id out of range";
      return false;
    }
    if (mesh.Tets[i] > std::numeric_limits<std::int32_t>::max())
    {
      error = "PreparedMesh: point ids above 2^31 - 1 are not supported (tetrahedron " +
        std::to_string(i / 4) + ")";
      return false;
    }
  }
  double bmin[3], bmax[3];
  for (int k = 0; k < 3; ++k)
  {
    bmin[k] = std::numeric_limits<double>::infinity();
    bmax[k] = -bmin[k];
  }
  // Bounds over the points the tetrahedra use: stray unused points must not move the frame.
  for (std::int64_t i = 0; i < 4 * nt; ++i)
  {
    const double* p = mesh.Points + 3 * mesh.Tets[i];
    for (int k = 0; k < 3; ++k)
    {
      if (!std::isfinite(p[k]))
      {
        error = "PreparedMesh: non-finite point coordinates";
        return false;
      }
      bmin[k] = std::min(bmin[k], p[k]);
      bmax[k] = std::max(bmax[k], p[k]);
    }
  }
  double diag2 = 0.0;
  for (int k = 0; k < 3; ++k)
  {
    m.Bounds[2 * k] = bmin[k];
    m.Bounds[2 * k + 1] = bmax[k];
    m.Origin[k] = 0.5 * (bmin[k] + bmax[k]);
    diag2 += (bmax[k] - bmin[k]) * (bmax[k] - bmin[k]);
  }
  m.Diagonal = std::sqrt(diag2);
  if (!(m.Diagonal > 0.0) || !std::isfinite(m.Diagonal))
  {
    error = "PreparedMesh: the mesh has zero or infinite extent";
    return false;
  }
  m.NumberOfTets = nt;

  // Local frame: differences to the box centre are exact to the cells' own precision.
  std::vector<double> lp(3 * static_cast<std::size_t>(np));
  for (std::int64_t i = 0; i < np; ++i)
  {
    for (int k = 0; k < 3; ++k)
    {
      lp[3 * i + k] = mesh.Points[3 * i + k] - m.Origin[k];
    }
  }

  std::vector<std::int64_t, DefaultInitAllocator<std::int64_t>> orderedTets;
  std::vector<double, DefaultInitAllocator<double>> orderedCellScalars;
  if (!input.KeepCellOrder)
  {
    const double lo[3] = { bmin[0] - m.Origin[0], bmin[1] - m.Origin[1], bmin[2] - m.Origin[2] };
    const double hi[3] = { bmax[0] - m.Origin[0], bmax[1] - m.Origin[1], bmax[2] - m.Origin[2] };
    SpatialOrder(mesh, lp.data(), lo, hi, parallelFor, orderedTets, orderedCellScalars);
    mesh.Tets = orderedTets.data();
    if (cellData)
    {
      mesh.CellScalars = orderedCellScalars.data();
    }
  }
  // The records are written in place, without a zero fill first: on a 1.8M-cell mesh,
  // zero-filled separate arrays packed into the records at the end cost as much time in page
  // faults and copies as the rest of the preprocessing (perf).
  m.Cells.resize(nt);
  Impl::TetRecord* const cells = m.Cells.data();

  m.Flags.assign(nt, 0);
  std::vector<double, DefaultInitAllocator<double>> volume(nt); // set for every cell below
  RunFor(parallelFor,
    nt,
    4096,
    [&](std::int64_t begin, std::int64_t end)
    {
      for (std::int64_t t = begin; t < end; ++t)
      {
        const double* p[4];
        double f[4];
        bool finite = true;
        for (int v = 0; v < 4; ++v)
        {
          const std::int64_t id = mesh.Tets[4 * t + v];
          p[v] = lp.data() + 3 * id;
          f[v] = cellData ? mesh.CellScalars[t] : mesh.Scalars[id];
          finite = finite && std::isfinite(f[v]);
        }
        double a = 0.0, g[3] = { 0.0, 0.0, 0.0 }, v6 = 0.0;
        bool flat = false;
        const bool solved = SolveLinear(p, f, a, g, v6, flat);
        Impl::TetRecord& rec = cells[t];
        for (int i = 0; i < 4; ++i)
        {
          rec.Coeff[i] = 0.0;
          rec.Neighbor[i] = -1;
        }
        rec.Range[0] = rec.Range[1] = 0.0;
        if (cellData && solved)
        {
          // Exactly constant (the solve leaves rounding in a and g).
          a = f[0];
          g[0] = g[1] = g[2] = 0.0;
        }
        volume[t] = std::fabs(v6) / 6.0;
        // Degeneracy is geometric only: cells without data must still be walked normally.
        std::uint8_t flags = flat ? TetDegenerate : 0;
        if (!finite || (!solved && !flat))
        {
          flags |= TetNoData;
        }
        else
        {
          const double fmin = std::min(std::min(f[0], f[1]), std::min(f[2], f[3]));
          const double fmax = std::max(std::max(f[0], f[1]), std::max(f[2], f[3]));
          rec.Range[0] = fmin;
          rec.Range[1] = fmax;
          if (!solved)
          {
            // A flat cell has no well-defined gradient; its mean value stands for it.
            a = 0.25 * (f[0] + f[1] + f[2] + f[3]);
            g[0] = g[1] = g[2] = 0.0;
            if (!std::isfinite(a))
            {
              a = 0.5 * fmin + 0.5 * fmax;
            }
          }
          rec.Coeff[0] = a;
          rec.Coeff[1] = g[0];
          rec.Coeff[2] = g[1];
          rec.Coeff[3] = g[2];
        }
        m.Flags[t] = flags;
      }
    });

  double srange[2] = { std::numeric_limits<double>::infinity(),
    -std::numeric_limits<double>::infinity() };
  double edgeSum = 0.0;
  for (std::int64_t t = 0; t < nt; ++t)
  {
    if (m.Flags[t] & TetDegenerate)
    {
      ++m.NumberOfDegenerate;
    }
    if (!(m.Flags[t] & TetNoData))
    {
      srange[0] = std::min(srange[0], cells[t].Range[0]);
      srange[1] = std::max(srange[1], cells[t].Range[1]);
    }
    edgeSum += std::cbrt(6.0 * volume[t]);
  }
  if (!(srange[0] <= srange[1]))
  {
    srange[0] = srange[1] = 0.0;
  }
  m.ScalarRange[0] = srange[0];
  m.ScalarRange[1] = srange[1];
  m.MeanEdge = edgeSum / static_cast<double>(nt);
  if (!(m.MeanEdge > 0.0))
  {
    m.MeanEdge = m.Diagonal / std::cbrt(static_cast<double>(nt));
  }

  // Face matching by sorting the sorted vertex triples (a deterministic stand-in for hashing).
  std::vector<FaceRecord, DefaultInitAllocator<FaceRecord>> faces(4 * nt); // all set below
  RunFor(parallelFor,
    nt,
    4096,
    [&](std::int64_t begin, std::int64_t end)
    {
      for (std::int64_t t = begin; t < end; ++t)
      {
        const std::int64_t* c = mesh.Tets + 4 * t;
        for (int f = 0; f < 4; ++f)
        {
          std::int64_t k[3];
          int j = 0;
          for (int v = 0; v < 4; ++v)
          {
            if (v != f)
            {
              k[j++] = c[v];
            }
          }
          std::sort(k, k + 3);
          FaceRecord& r = faces[4 * t + f];
          for (int i = 0; i < 3; ++i)
          {
            r.Key[i] = static_cast<std::int32_t>(k[i]);
          }
          r.Slot = static_cast<std::int32_t>(4 * t + f);
        }
      }
    });
  std::sort(faces.begin(),
    faces.end(),
    [](const FaceRecord& a, const FaceRecord& b) { return FaceLess(a, b); });

  // Signed plane of one face for one tet; returns the orientation sign that was applied.
  auto setPlane = [&](const FaceRecord& r, const double n[3], double w) -> int
  {
    const std::int32_t t = r.Slot >> 2;
    const int f = r.Slot & 3;
    const double* opp = lp.data() + 3 * mesh.Tets[4 * t + f];
    const double side = Dot(n, opp) - w;
    // Outward: the opposite vertex lies on the negative side.
    const double s = side > 0.0 ? -1.0 : 1.0;
    double* pl = cells[t].Plane;
    pl[f] = s * n[0];
    pl[4 + f] = s * n[1];
    pl[8 + f] = s * n[2];
    pl[12 + f] = s * w;
    // A flat cell's opposite vertex lies in the face plane up to rounding: it has no side,
    // and must not make a shared face look like two cells on the same side.
    if (m.Flags[t] & TetDegenerate)
    {
      return 0;
    }
    return side > 0.0 ? -1 : (side < 0.0 ? 1 : 0);
  };
  auto addBoundary = [&](const FaceRecord& r, std::vector<BoundaryTriangle>& boundary)
  {
    BoundaryTriangle tri;
    for (int v = 0; v < 3; ++v)
    {
      tri.Ids[v] = r.Key[v];
      for (int k = 0; k < 3; ++k)
      {
        tri.P[3 * v + k] = lp[3 * r.Key[v] + k];
      }
    }
    tri.Owner = r.Slot;
    boundary.push_back(tri);
  };
  // Faces in parallel: the sorted records are cut into chunks, each handling the groups of
  // equal faces that start in it. Every (cell, face) slot belongs to one group, so planes and
  // neighbours are written by one chunk only; the boundary triangles and unmatched faces of a
  // chunk are kept apart and joined in chunk order afterwards (the serial order), and the
  // flags of unmatched faces set then (a cell's flags are read by the chunks of its other
  // faces). The result does not depend on the number of threads.
  struct FacePart
  {
    std::vector<BoundaryTriangle> Boundary;
    std::vector<std::int32_t> Unmatched; ///< slots of faces shared in a non-conforming way
  };
  constexpr std::size_t FaceChunk = 1 << 16;
  const std::size_t nf = faces.size();
  const std::size_t nchunks = (nf + FaceChunk - 1) / FaceChunk;
  std::vector<FacePart> parts(nchunks);
  RunFor(parallelFor,
    static_cast<std::int64_t>(nchunks),
    1,
    [&](std::int64_t cb, std::int64_t ce)
    {
      for (std::int64_t chunk = cb; chunk < ce; ++chunk)
      {
        FacePart& part = parts[static_cast<std::size_t>(chunk)];
        std::size_t i = static_cast<std::size_t>(chunk) * FaceChunk;
        const std::size_t stop = std::min(nf, i + FaceChunk);
        while (i > 0 && i < stop && SameFace(faces[i - 1], faces[i]))
        {
          ++i; // the group started in the previous chunk
        }
        while (i < stop)
        {
          std::size_t j = i + 1;
          while (j < faces.size() && SameFace(faces[i], faces[j]))
          {
            ++j;
          }
          // One plane per distinct face, from its sorted vertices: the shared-plane invariant.
          const double* pa = lp.data() + 3 * faces[i].Key[0];
          const double* pb = lp.data() + 3 * faces[i].Key[1];
          const double* pc = lp.data() + 3 * faces[i].Key[2];
          double e1[3] = { pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2] };
          double e2[3] = { pc[0] - pa[0], pc[1] - pa[1], pc[2] - pa[2] };
          double n[3];
          Cross(e1, e2, n);
          const double len = std::sqrt(Dot(n, n));
          if (len > 0.0 && std::isfinite(len))
          {
            n[0] /= len;
            n[1] /= len;
            n[2] /= len;
          }
          else
          {
            n[0] = n[1] = n[2] = 0.0;
          }
          const double w = Dot(n, pa);
          int sides[2] = { 0, 0 };
          for (std::size_t r = i; r < j; ++r)
          {
            const int s = setPlane(faces[r], n, w);
            if (r - i < 2)
            {
              sides[r - i] = s;
            }
          }
          // A conforming interior face has two cells on opposite sides; anything else
          // (non-manifold, overlapping or hanging faces) is boundary, and the walk re-enters
          // through it.
          if (j - i == 2 && sides[0] * sides[1] <= 0)
          {
            cells[faces[i].Slot >> 2].Neighbor[faces[i].Slot & 3] = faces[i + 1].Slot;
            cells[faces[i + 1].Slot >> 2].Neighbor[faces[i + 1].Slot & 3] = faces[i].Slot;
            // Store exact negations, taking the sign from a cell that is not flat at this face, so
            // that crossing the face stays consistent even next to a degenerate cell.
            const bool firstKeeps = sides[0] != 0;
            const std::int32_t keep = firstKeeps ? faces[i].Slot : faces[i + 1].Slot;
            const std::int32_t other = firstKeeps ? faces[i + 1].Slot : faces[i].Slot;
            const double* q = cells[keep >> 2].Plane;
            double* pl = cells[other >> 2].Plane;
            const int g = keep & 3, f = other & 3;
            for (int c = 0; c < 4; ++c)
            {
              pl[4 * c + f] = -q[4 * c + g];
            }
          }
          else
          {
            for (std::size_t r = i; r < j; ++r)
            {
              addBoundary(faces[r], part.Boundary);
              if (j - i >= 2)
              {
                part.Unmatched.push_back(faces[r].Slot);
              }
            }
          }
          i = j;
        }
      }
    });
  std::vector<BoundaryTriangle> boundary;
  {
    std::size_t total = 0;
    for (const FacePart& part : parts)
    {
      total += part.Boundary.size();
    }
    boundary.reserve(total);
  }
  for (FacePart& part : parts)
  {
    boundary.insert(boundary.end(), part.Boundary.begin(), part.Boundary.end());
    decltype(part.Boundary)().swap(part.Boundary); // freed as it is joined
    for (const std::int32_t slot : part.Unmatched)
    {
      ++m.NumberOfUnmatchedFaces;
      m.Flags[slot >> 2] |= static_cast<std::uint8_t>(TetUnmatchedFace0 << (slot & 3));
    }
  }
  decltype(parts)().swap(parts);
  decltype(faces)().swap(faces);
  // A boundary face owned by a flat cell got an arbitrary orientation (its opposite vertex lies
  // in its plane), so entry would mistake it for an exit half of the time. Its outside is the
  // side away from the regular cells next to the flat cells: orient it by the regular vertex
  // farthest from its plane (bounded search through the connected flat cells).
  if (m.NumberOfDegenerate > 0)
  {
    for (const BoundaryTriangle& tri : boundary)
    {
      const std::int32_t owner = tri.Owner >> 2;
      const int f = tri.Owner & 3;
      if (!(m.Flags[owner] & TetDegenerate))
      {
        continue;
      }
      double* pl = cells[owner].Plane;
      constexpr int MaxVisit = 64;
      std::int32_t visit[MaxVisit];
      int nv = 0, head = 0;
      visit[nv++] = owner;
      double farSide = 0.0;
      while (head < nv)
      {
        const std::int32_t c = visit[head++];
        for (int g = 0; g < 4; ++g)
        {
          const std::int32_t nb = cells[c].Neighbor[g];
          if (nb < 0)
          {
            continue;
          }
          const std::int32_t n = nb >> 2;
          if (m.Flags[n] & TetDegenerate)
          {
            if (nv < MaxVisit && std::find(visit, visit + nv, n) == visit + nv)
            {
              visit[nv++] = n;
            }
            continue;
          }
          for (int v = 0; v < 4; ++v)
          {
            const double* p = lp.data() + 3 * mesh.Tets[4 * n + v];
            const double side = pl[f] * p[0] + pl[4 + f] * p[1] + pl[8 + f] * p[2] - pl[12 + f];
            if (std::fabs(side) > std::fabs(farSide))
            {
              farSide = side;
            }
          }
        }
      }
      if (farSide > 0.0)
      {
        for (int c = 0; c < 4; ++c)
        {
          pl[4 * c + f] = -pl[4 * c + f];
        }
      }
    }
  }
  // Box domain test: each boundary triangle has all three vertices on one bounding-box plane.
  m.BoxDomain = !boundary.empty();
  const double boxTol = 1e-12 * m.Diagonal;
  for (const BoundaryTriangle& tri : boundary)
  {
    bool onPlane = false;
    for (int k = 0; k < 3 && !onPlane; ++k)
    {
      for (int side = 0; side < 2 && !onPlane; ++side)
      {
        const double plane = (side ? bmax[k] : bmin[k]) - m.Origin[k];
        onPlane = std::fabs(tri.P[k] - plane) <= boxTol &&
          std::fabs(tri.P[3 + k] - plane) <= boxTol && std::fabs(tri.P[6 + k] - plane) <= boxTol;
      }
    }
    if (!onPlane)
    {
      m.BoxDomain = false;
      break;
    }
  }
  m.Boundary.Build(std::move(boundary), m.Diagonal);
  if (m.BoxDomain)
  {
    m.Boundary.BuildAdjacency(); // coherent entry: walks over the box from the previous entry
  }

  static std::atomic<std::uint64_t> generations{ 0 };
  m.Generation = ++generations;
  if (keepVertices) // ids below 2^31 (checked above)
  {
    m.TetIds.resize(4 * nt);
    for (std::int64_t i = 0; i < 4 * nt; ++i)
    {
      m.TetIds[i] = static_cast<std::int32_t>(mesh.Tets[i]);
    }
  }

  if (needGradients)
  {
    m.Gradients = true;
    m.SmoothGradients = smoothGradients;
  }
  // Cell data has no gradient inside a cell: shading uses that of the linear interpolant of the
  // vertex means of the cell values, weighted by cell volume (vtkCellDataToPointData takes
  // plain means; on adaptive meshes the volumes differ much), one per cell in place of coeffs'
  // zero gradients.
  std::vector<double> cellGrad;
  if (needGradients && cellData)
  {
    std::vector<double> fv(np, 0.0), wv(np, 0.0);
    for (std::int64_t t = 0; t < nt; ++t)
    {
      if (m.Flags[t] & (TetDegenerate | TetNoData))
      {
        continue;
      }
      for (int v = 0; v < 4; ++v)
      {
        const std::int64_t id = mesh.Tets[4 * t + v];
        fv[id] += volume[t] * cells[t].Coeff[0];
        wv[id] += volume[t];
      }
    }
    for (std::int64_t i = 0; i < np; ++i)
    {
      fv[i] = wv[i] > 0.0 ? fv[i] / wv[i] : 0.0;
    }
    cellGrad.assign(3 * nt, 0.0);
    RunFor(parallelFor,
      nt,
      4096,
      [&](std::int64_t begin, std::int64_t end)
      {
        for (std::int64_t t = begin; t < end; ++t)
        {
          if (m.Flags[t] & (TetDegenerate | TetNoData))
          {
            continue;
          }
          const double* p[4];
          double f[4], a = 0.0, g[3] = { 0.0, 0.0, 0.0 }, v6 = 0.0;
          for (int v = 0; v < 4; ++v)
          {
            const std::int64_t id = mesh.Tets[4 * t + v];
            p[v] = lp.data() + 3 * id;
            f[v] = fv[id];
          }
          bool flat = false;
          if (SolveLinear(p, f, a, g, v6, flat))
          {
            std::copy(g, g + 3, &cellGrad[3 * t]);
          }
        }
      });
    if (!smoothGradients)
    {
      m.GradientCoeffs.assign(12 * nt, 0.0f);
      for (std::int64_t t = 0; t < nt; ++t)
      {
        for (int k = 0; k < 3; ++k)
        {
          m.GradientCoeffs[12 * t + 4 * k] = static_cast<float>(cellGrad[3 * t + k]);
        }
      }
    }
  }
  if (needGradients && smoothGradients)
  {
    // Section 3: every tetrahedron adds its volume-weighted gradient to its vertices; the
    // vertex gradient is the volume-weighted mean.
    std::vector<double> vg(3 * np, 0.0), vw(np, 0.0);
    for (std::int64_t t = 0; t < nt; ++t)
    {
      if (m.Flags[t] & (TetDegenerate | TetNoData))
      {
        continue;
      }
      for (int v = 0; v < 4; ++v)
      {
        const std::int64_t id = mesh.Tets[4 * t + v];
        for (int k = 0; k < 3; ++k)
        {
          vg[3 * id + k] +=
            volume[t] * (cellData ? cellGrad[3 * t + k] : cells[t].Coeff[1 + k]);
        }
        vw[id] += volume[t];
      }
    }
    for (std::int64_t i = 0; i < np; ++i)
    {
      if (vw[i] > 0.0)
      {
        for (int k = 0; k < 3; ++k)
        {
          vg[3 * i + k] /= vw[i];
        }
      }
    }
    // Then eq. 2 once more per gradient component gives the linear gradient interpolants.
    m.GradientCoeffs.assign(12 * nt, 0.0f);
    RunFor(parallelFor,
      nt,
      4096,
      [&](std::int64_t begin, std::int64_t end)
      {
        for (std::int64_t t = begin; t < end; ++t)
        {
          const double* p[4];
          std::int64_t ids[4];
          for (int v = 0; v < 4; ++v)
          {
            ids[v] = mesh.Tets[4 * t + v];
            p[v] = lp.data() + 3 * ids[v];
          }
          float* out = m.GradientCoeffs.data() + 12 * t;
          for (int k = 0; k < 3; ++k)
          {
            double f[4], a = 0.0, g[3] = { 0.0, 0.0, 0.0 }, v6 = 0.0;
            for (int v = 0; v < 4; ++v)
            {
              f[v] = vg[3 * ids[v] + k];
            }
            bool flat = false;
            if ((m.Flags[t] & TetDegenerate) || !SolveLinear(p, f, a, g, v6, flat))
            {
              a = 0.25 * (f[0] + f[1] + f[2] + f[3]);
              g[0] = g[1] = g[2] = 0.0;
            }
            out[4 * k] = static_cast<float>(a);
            out[4 * k + 1] = static_cast<float>(g[0]);
            out[4 * k + 2] = static_cast<float>(g[1]);
            out[4 * k + 3] = static_cast<float>(g[2]);
          }
        }
      });
  }
  if (!m.TetIds.empty())
  {
    m.LocalPoints = std::move(lp);
  }
  return true;
}

} // namespace tetracast
