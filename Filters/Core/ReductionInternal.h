// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file ReductionInternal.h
 * @brief Private building blocks shared by the adaptive reduction core (not installed).
 *
 * - VoxelSet: the finite voxels as a structure of arrays (packed grid position + value
 *   normalised to [0,1]), 8 bytes per voxel. Every mesh cell owns one contiguous range of it, so
 *   refinement only ever partitions a cell's range in place (no per-level point location).
 * - Moments: the 15 sums over a cell's voxels from which the element matrix of the L2 fit and the
 *   local best-fit error follow exactly (the local linear basis is an affine function of x).
 * - LeafMesh: the final cells as plain arrays, the common input of the fit and of the output.
 * - Deterministic parallel helpers: fixed-size blocks reduced in a fixed order, so results do not
 *   depend on how ParallelFor splits a range.
 */
#ifndef tetracast_ReductionInternal_h
#define tetracast_ReductionInternal_h

#include "AdaptiveReduction.h"

#include <algorithm>
#include <cstdint>
#include <functional>
#include <memory>
#include <new>
#include <utility>
#include <vector>

// GCC counts a function that only issues cache hints as free of side effects and drops its
// calls (its results are unused): keep it out of that analysis.
#if defined(__GNUC__) && !defined(__clang__)
#define TETRACAST_KEEP_HINTS __attribute__((noipa))
#else
#define TETRACAST_KEEP_HINTS
#endif

namespace tetracast
{
namespace detail
{

/// The calling thread's instance of T (work space reused from call to call). Out of GCC's
/// interprocedural analysis on purpose: with `thread_local T s;` in a loop body, GCC cloned the
/// callees that take s by reference with s propagated as a constant, and in a shared library
/// every access of s in those clones became a __tls_get_addr call (48 in the relocation's
/// Visit, 15 in each Evaluate, one inside the collapses' voxel loop, with the registers spilled
/// around it).
/// Through this function the callers hold a plain reference.
template <typename T>
#if defined(__GNUC__) && !defined(__clang__)
__attribute__((noipa))
#elif defined(__GNUC__)
__attribute__((noinline))
#endif
T& ThreadLocal()
{
  thread_local T instance;
  return instance;
}

/// Large blocks on Linux (from 1 MB): whole 2 MB pages, aligned and advised for transparent huge
/// pages, so that first touching the voxel arrays (134 MB at 256^3) costs a few hundred page
/// faults instead of tens of thousands, and the per-pass temporaries (LargeVector) a few each
/// time. Elsewhere (or for small blocks) plain operator new.
constexpr std::size_t HugeBlockBytes = std::size_t(1) << 20;
void* AllocateLarge(std::size_t bytes);
void FreeLarge(void* p, std::size_t bytes);

/// std::allocator whose large blocks come from AllocateLarge (the big refinement arrays).
template <typename T>
struct LargeAllocator : std::allocator<T>
{
  using value_type = T;
  template <typename U>
  struct rebind
  {
    using other = LargeAllocator<U>;
  };
  LargeAllocator() = default;
  template <typename U>
  LargeAllocator(const LargeAllocator<U>&) noexcept
  {
  }
  T* allocate(std::size_t n) { return static_cast<T*>(AllocateLarge(n * sizeof(T))); }
  void deallocate(T* p, std::size_t n) noexcept { FreeLarge(p, n * sizeof(T)); }
};

/// A vector whose large blocks come from AllocateLarge (value-initialised as usual): for the
/// big temporaries made afresh by every call (every pass of the edge flips and the relocation,
/// every fit), whose first touch would otherwise fault page by page each time.
template <typename T>
using LargeVector = std::vector<T, LargeAllocator<T>>;

/// LargeAllocator that default-initialises (leaves trivial elements uninitialised) on resize:
/// the voxel arrays are filled right after sizing, a zero fill first would be a wasted pass.
template <typename T>
struct NoInitAllocator : LargeAllocator<T>
{
  using value_type = T;
  template <typename U>
  struct rebind
  {
    using other = NoInitAllocator<U>;
  };
  NoInitAllocator() = default;
  template <typename U>
  NoInitAllocator(const NoInitAllocator<U>&) noexcept
  {
  }
  template <typename U>
  void construct(U* p) noexcept
  {
    ::new (static_cast<void*>(p)) U;
  }
  template <typename U, typename... A>
  void construct(U* p, A&&... a)
  {
    ::new (static_cast<void*>(p)) U(std::forward<A>(a)...);
  }
};

/// Element system arrays of the L2 fit (10 + 4 + 1 doubles per cell): every entry is written
/// when they are computed, so sizing them does not zero them first.
using SystemArray = std::vector<double, NoInitAllocator<double>>;

/// A voxel's value as the voxel arrays hold it, (f - fmin) * invRange clamped to [0, 1]: the
/// bisection's partition and the final one after the passes on a voxel sublattice
/// (PartitionAllVoxels) must store the same floats.
inline float NormalisedVoxel(float value, double fmin, double invRange)
{
  const double v = (static_cast<double>(value) - fmin) * invRange;
  return static_cast<float>(std::min(1.0, std::max(0.0, v)));
}

/// The offsets of a counting sort by cell that is stable in grid order over chunks of the grid:
/// @a count[c * ncells + cell] holds how many voxels of chunk c go to the cell and becomes that
/// chunk's first slot in the cell's range; the ranges follow one another in cell order and
/// @a range(cell, begin, end) receives each. Returns the total.
template <typename Range>
std::uint32_t ChunkOffsets(
  std::vector<std::uint32_t>& count, std::size_t ncells, std::int64_t nchunks, Range&& range)
{
  std::uint32_t n = 0;
  for (std::size_t cell = 0; cell < ncells; ++cell)
  {
    const std::uint32_t begin = n;
    for (std::int64_t c = 0; c < nchunks; ++c)
    {
      const std::uint32_t m = count[c * ncells + cell];
      count[c * ncells + cell] = n;
      n += m;
    }
    range(cell, begin, n);
  }
  return n;
}

/// Finite voxels, partitioned by cell. Positions are in voxel index space: voxel (i,j,k) sits at
/// the point (i,j,k); the mesh lives in the same space and is mapped to world coordinates at the
/// very end (origin + spacing * x), which keeps all geometric predicates scale free.
struct VoxelSet
{
  int Dims[3] = { 0, 0, 0 };
  int ShiftY = 0, ShiftZ = 0;
  std::uint32_t MaskX = 0, MaskY = 0;
  std::vector<std::uint32_t, NoInitAllocator<std::uint32_t>> Pos; ///< i | j << ShiftY | k << ShiftZ
  std::vector<float, NoInitAllocator<float>> Val;                   ///< (f - min) / range, in [0,1]

  void Decode(std::uint32_t p, int& i, int& j, int& k) const
  {
    i = static_cast<int>(p & this->MaskX);
    j = static_cast<int>((p >> this->ShiftY) & this->MaskY);
    k = static_cast<int>(p >> this->ShiftZ);
  }
};

/// Sums over the voxels of one cell, coordinates relative to the cell's vertex 0 (which keeps
/// the second moments small and the cancellation in the centred forms harmless).
struct Moments
{
  double N = 0.0;
  double S[3] = { 0.0, 0.0, 0.0 };
  double Sxx[6] = { 0.0, 0.0, 0.0, 0.0, 0.0, 0.0 }; ///< xx xy xz yy yz zz
  double F = 0.0;
  double FX[3] = { 0.0, 0.0, 0.0 };
  double FF = 0.0;
  float FMin = 1e30f;
  float FMax = -1e30f;

  void Add(double x, double y, double z, double f)
  {
    this->N += 1.0;
    this->S[0] += x;
    this->S[1] += y;
    this->S[2] += z;
    this->Sxx[0] += x * x;
    this->Sxx[1] += x * y;
    this->Sxx[2] += x * z;
    this->Sxx[3] += y * y;
    this->Sxx[4] += y * z;
    this->Sxx[5] += z * z;
    this->F += f;
    this->FX[0] += f * x;
    this->FX[1] += f * y;
    this->FX[2] += f * z;
    this->FF += f * f;
  }

  /// The same sums with the coordinates relative to an origin @a d further on (x - d for x).
  void MoveOrigin(const double d[3])
  {
    const int ia[6] = { 0, 0, 0, 1, 1, 2 }, ib[6] = { 0, 1, 2, 1, 2, 2 };
    for (int q = 0; q < 6; ++q)
    {
      const int a = ia[q], b = ib[q];
      this->Sxx[q] += (this->N * d[a] * d[b] - d[a] * this->S[b]) - d[b] * this->S[a];
    }
    for (int a = 0; a < 3; ++a)
    {
      this->FX[a] -= d[a] * this->F;
      this->S[a] -= this->N * d[a];
    }
  }

  /// The sums of a voxel set less those of its subset @a o (same origin; the value range is
  /// not subtracted).
  Moments& operator-=(const Moments& o)
  {
    this->N -= o.N;
    for (int a = 0; a < 3; ++a)
    {
      this->S[a] -= o.S[a];
      this->FX[a] -= o.FX[a];
    }
    for (int a = 0; a < 6; ++a)
    {
      this->Sxx[a] -= o.Sxx[a];
    }
    this->F -= o.F;
    this->FF -= o.FF;
    return *this;
  }

  Moments& operator+=(const Moments& o)
  {
    this->N += o.N;
    for (int a = 0; a < 3; ++a)
    {
      this->S[a] += o.S[a];
      this->FX[a] += o.FX[a];
    }
    for (int a = 0; a < 6; ++a)
    {
      this->Sxx[a] += o.Sxx[a];
    }
    this->F += o.F;
    this->FF += o.FF;
    this->FMin = this->FMin < o.FMin ? this->FMin : o.FMin;
    this->FMax = this->FMax > o.FMax ? this->FMax : o.FMax;
    return *this;
  }
};

/// Sum of squared errors of the best linear function on the cell alone (discontinuous local L2
/// projection), from the centred moments: q - r^T C^-1 r. This is the local best-approximation
/// error e(T) of adaptive tree approximation (Binev/DeVore): it is a lower bound of the error of
/// any continuous fit on T and equivalent to it for shape-regular meshes, and it needs no global
/// solve, so greedy refinement can use it after every single bisection.
double LocalBestFitSSE(const Moments& m);

/// Element system of the L2 fit on one cell: M = sum lambda lambda^T (packed upper 4x4:
/// 00 01 02 03 11 12 13 22 23 33), B = sum f lambda, C = sum f^2, where lambda are the barycentric
/// coordinates of the voxels. P holds the 4 vertex positions (index space); the moments are
/// relative to P[0]. Returns false for a degenerate cell.
bool ElementSystem(const Moments& m,
  const double* const P[4],
  double M[10],
  double B[4],
  double& C);

/// Affine barycentric map of a cell: lambda_(1..3) = R[0..8] (x - R[9..11]) (row major),
/// lambda_0 = 1 - lambda_1 - lambda_2 - lambda_3. Returns false (R zero) for a degenerate cell.
bool BarycentricMap(const double* const P[4], double R[12]);

/// The two vertices @a k < @a l of a tetrahedron that are not on its edge (i, j): the faces
/// opposite them meet at that edge (its dihedral angle).
inline void OtherTwo(int i, int j, int& k, int& l)
{
  k = -1;
  l = -1;
  for (int m = 0; m < 4; ++m)
  {
    if (m != i && m != j)
    {
      (k < 0 ? k : l) = m;
    }
  }
}

/// Squared norms of the four face cross products of tetrahedron @a P (face k is opposite vertex
/// k): four times the squared face areas. Shared by the quality measures of the relocation and
/// the flips.
inline void FaceCross2(const double* const P[4], double n2[4])
{
  for (int k = 0; k < 4; ++k)
  {
    const double* a = P[(k + 1) % 4];
    const double* b = P[(k + 2) % 4];
    const double* c = P[(k + 3) % 4];
    const double u[3] = { b[0] - a[0], b[1] - a[1], b[2] - a[2] };
    const double w[3] = { c[0] - a[0], c[1] - a[1], c[2] - a[2] };
    const double x = u[1] * w[2] - u[2] * w[1];
    const double y = u[2] * w[0] - u[0] * w[2];
    const double z = u[0] * w[1] - u[1] * w[0];
    n2[k] = x * x + y * y + z * z;
  }
}

/// Six times the signed volume of tetrahedron P.
inline double SignedVolume6(const double* const P[4])
{
  const double a[3] = { P[1][0] - P[0][0], P[1][1] - P[0][1], P[1][2] - P[0][2] };
  const double b[3] = { P[2][0] - P[0][0], P[2][1] - P[0][1], P[2][2] - P[0][2] };
  const double c[3] = { P[3][0] - P[0][0], P[3][1] - P[0][1], P[3][2] - P[0][2] };
  return a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0]) +
    a[2] * (b[0] * c[1] - b[1] * c[0]);
}

/// Whether the cell with world-space vertices @a W has a mean ratio of at least @a fq and a
/// sine of each of its dihedral angles of at least @a fs, without roots: 1728 (3V)^2 >= fq^3
/// (sum l^2)^3 and det^2 l_ij^2 >= fs^2 |n_k|^2 |n_l|^2 (MeanRatio() and MinDihedralSine() of
/// VertexRelocation.h squared out). Shared by the edge flips and the edge collapses.
inline bool QualityAtLeast(const double W[4][3], double fq, double fs)
{
  const double* const Wp[4] = { W[0], W[1], W[2], W[3] };
  const double det = SignedVolume6(Wp);
  double e2[4][4], l2 = 0.0;
  for (int i = 0; i < 4; ++i)
  {
    for (int j = i + 1; j < 4; ++j)
    {
      const double dx = W[i][0] - W[j][0], dy = W[i][1] - W[j][1], dz = W[i][2] - W[j][2];
      e2[i][j] = e2[j][i] = dx * dx + dy * dy + dz * dz;
      l2 += e2[i][j];
    }
  }
  const double v3 = 0.5 * det;
  if (!(1728.0 * v3 * v3 >= fq * fq * fq * l2 * l2 * l2))
  {
    return false;
  }
  double n2[4];
  FaceCross2(Wp, n2);
  const double d2 = det * det, f2 = fs * fs;
  for (int i = 0; i < 4; ++i)
  {
    for (int j = i + 1; j < 4; ++j)
    {
      int k, l;
      OtherTwo(i, j, k, l);
      if (!(d2 * e2[i][j] >= f2 * n2[k] * n2[l]))
      {
        return false;
      }
    }
  }
  return true;
}

/// Vertex -> incident corners (4 t + local index), in cell order: those of vertex v are
/// list[start[v] .. start[v + 1]) (@a tets: 4 vertex ids per cell, each below @a nv).
template <typename List>
void VertexCorners(const std::vector<std::int32_t>& tets,
  std::int64_t nv,
  std::vector<std::int64_t>& start,
  List& list)
{
  const std::int64_t n = static_cast<std::int64_t>(tets.size());
  start.assign(static_cast<std::size_t>(nv) + 1, 0);
  for (std::int64_t i = 0; i < n; ++i)
  {
    ++start[tets[i] + 1];
  }
  for (std::int64_t v = 0; v < nv; ++v)
  {
    start[v + 1] += start[v];
  }
  list.resize(static_cast<std::size_t>(n));
  std::vector<std::int64_t> fill(start.begin(), start.end() - 1);
  for (std::int64_t i = 0; i < n; ++i)
  {
    list[fill[tets[i]]++] = static_cast<std::int32_t>(i);
  }
}

/// OmitEmptyCells: a cell whose (normalised) voxel values span [lo, hi] is empty when they all
/// lie on one side outside the keep range [keepLo, keepHi]; the refinement does not refine it
/// (whether the output drops it also depends on its vertex values, see DroppedCell).
inline bool OutsideKeep(float lo, float hi, float keepLo, float keepHi)
{
  return hi < keepLo || lo > keepHi;
}

/// Whether a cell is dropped from the output (as the reduction's last step decides): its voxels
/// (value range [lo, hi]) and its four vertex values @a u all lie on one side outside the keep
/// range. A cell with no voxel in the range but a vertex value inside is kept: its interpolant
/// reaches into the range.
inline bool DroppedCell(float lo, float hi, const double u[4], float keepLo, float keepHi)
{
  double a = lo, b = hi;
  for (int i = 0; i < 4; ++i)
  {
    a = u[i] < a ? u[i] : a;
    b = u[i] > b ? u[i] : b;
  }
  return b < keepLo || a > keepHi;
}

/// The mesh handed to the fit and the output: vertices in index space, 4 ids per cell, each
/// cell's voxel range in the VoxelSet and its moments.
struct LeafMesh
{
  std::vector<double> X;
  std::vector<std::int32_t> Tets;
  std::vector<std::uint32_t> Begin, End;
  std::vector<Moments> Mom; ///< freed by CompactMoments() once the element systems exist
  std::vector<int> Level;
  /// Per-cell voxel value range (from CompactMoments(), or the bisection's export: there exact
  /// only with OmitEmptyCells, else the bound [0, 1]).
  std::vector<float> FLo, FHi;
  std::int64_t NumberOfTets() const { return static_cast<std::int64_t>(this->Tets.size() / 4); }
  void Swap(LeafMesh& o)
  {
    this->X.swap(o.X);
    this->Tets.swap(o.Tets);
    this->Begin.swap(o.Begin);
    this->End.swap(o.End);
    this->Mom.swap(o.Mom);
    this->Level.swap(o.Level);
    this->FLo.swap(o.FLo);
    this->FHi.swap(o.FHi);
  }
  /// Keeps only the value range of the moments (all that is needed after the element systems
  /// are built) and frees the rest: 120 bytes per cell less at the memory peak.
  void CompactMoments()
  {
    this->FLo.resize(this->Mom.size());
    this->FHi.resize(this->Mom.size());
    for (std::size_t t = 0; t < this->Mom.size(); ++t)
    {
      this->FLo[t] = this->Mom[t].FMin;
      this->FHi[t] = this->Mom[t].FMax;
    }
    std::vector<Moments>().swap(this->Mom);
  }
};

/// Vertex values of cell @a t of @a mesh.
inline void CellValues(const LeafMesh& mesh, const std::vector<double>& u, std::int64_t t,
  double ut[4])
{
  for (int i = 0; i < 4; ++i)
  {
    ut[i] = u[static_cast<std::size_t>(mesh.Tets[4 * t + i])];
  }
}

/// The cells of @a mesh, with vertex values @a u, that count towards a count target, and
/// their voxels: with @a omit those that the output keeps (not DroppedCell), else all.
struct CountedPart
{
  std::int64_t Cells = 0;
  double Voxels = 0.0;
};
inline CountedPart CountedCells(const LeafMesh& mesh, const std::vector<double>& u, bool omit,
  float keepLo, float keepHi)
{
  CountedPart n;
  for (std::int64_t t = 0; t < mesh.NumberOfTets(); ++t)
  {
    double ut[4];
    if (omit)
    {
      CellValues(mesh, u, t, ut);
    }
    if (!omit || !DroppedCell(mesh.FLo[t], mesh.FHi[t], ut, keepLo, keepHi))
    {
      ++n.Cells;
      n.Voxels += static_cast<double>(mesh.End[t] - mesh.Begin[t]);
    }
  }
  return n;
}

/// Whether @a em, @a eb, @a ec hold the element systems of @a nt cells and @a mesh's FLo/FHi
/// their value ranges: the state the fit leaves and the flips, the relocation and the edge
/// collapses update in place for the cells they change.
inline bool SystemsMatch(const LeafMesh& mesh,
  std::int64_t nt,
  const SystemArray& em,
  const SystemArray& eb,
  const SystemArray& ec)
{
  const std::size_t n = static_cast<std::size_t>(nt);
  return em.size() == 10 * n && eb.size() == 4 * n && ec.size() == n && mesh.FLo.size() == n &&
    mesh.FHi.size() == n;
}

/// Runs body over [0,n) through the seam (serially when it is empty).
void RunFor(const ParallelFor& pf,
  std::int64_t n,
  std::int64_t grain,
  const std::function<void(std::int64_t, std::int64_t)>& body);

/// Deterministic sum of term(i) over [0,n): fixed blocks of DetBlock items summed serially, block
/// results combined in block order, independent of the seam's split.
constexpr std::int64_t DetBlock = 2048;
double DeterministicSum(const ParallelFor& pf,
  std::int64_t n,
  const std::function<double(std::int64_t)>& term);

/// Monotone progress reporting and throttled abort checks.
class Monitor
{
public:
  Monitor(const ReductionOptions& o)
    : Options(o)
  {
  }
  void Progress(double f)
  {
    if (f > this->Last + 1e-3 || (f >= 1.0 && this->Last < 1.0))
    {
      this->Last = f > 1.0 ? 1.0 : f;
      if (this->Options.Progress)
      {
        this->Options.Progress(this->Last);
      }
    }
  }
  bool Aborted()
  {
    if (!this->Flag && this->Options.Abort && this->Options.Abort())
    {
      this->Flag = true;
    }
    return this->Flag;
  }
  bool Flag = false;

private:
  const ReductionOptions& Options;
  double Last = -1.0;
};

} // namespace detail
} // namespace tetracast

#endif
