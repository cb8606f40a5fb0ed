// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file TetraMeshPrep.h
 * @brief Private: the precomputed per-tetrahedron arrays behind tetracast::PreparedMesh.
 *
 * Paper section 2.1: "for every tetrahedron an interpolation function is computed" (eq. 1-2) and
 * "the normal forms of the triangles" are stored, with the neighbour across each face implicit
 * in the enumeration. What one walk step reads (planes, coefficients, scalar range, neighbours)
 * is packed into one 192-byte record per tetrahedron (three cache lines instead of five separate
 * array touches); flags and the optional gradient interpolants stay separate arrays. All of it is
 * in a mesh-local frame (origin at the centre of the bounding box), so that a mesh translated far
 * from the origin keeps the full double precision of its cell sizes.
 *
 * Robustness rests on one invariant: each shared face's plane is computed once, from its vertex
 * ids in sorted order, and stored in both tetrahedra with opposite signs. A ray's crossing
 * parameter and direction test for that face are therefore bit-identical (up to sign) in the two
 * cells, so the walk can never disagree with itself about which side of a face the ray is on.
 */
#ifndef tetracast_TetraMeshPrep_h
#define tetracast_TetraMeshPrep_h

#include "BoundaryEntry.h"
#include "TetraRayCaster.h"

#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <memory>
#include <exception>
#include <new>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>
#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace tetracast
{

/// Runs @a body (returning bool) so that an exception (std::bad_alloc above all: the arrays
/// of a large mesh) becomes false with a message in @a error: the contract of the public
/// entry points, and nothing escapes into VTK's pipeline or Python, where it ends the process.
/// @a cleanup (must not throw) then frees what the body had built.
template <class Body, class Cleanup>
bool ReportExceptions(const char* where, std::string& error, Body&& body, Cleanup&& cleanup)
{
  try
  {
    return body();
  }
  catch (const std::bad_alloc&)
  {
    cleanup();
    error = std::string(where) + ": out of memory";
  }
  catch (const std::exception& e)
  {
    cleanup();
    error = std::string(where) + ": " + e.what();
  }
  return false;
}

template <class Body>
bool ReportExceptions(const char* where, std::string& error, Body&& body)
{
  return ReportExceptions(where, error, std::forward<Body>(body), [] {});
}

/// Bits of PreparedMesh::Impl::Flags.
enum TetFlags : std::uint8_t
{
  TetDegenerate = 1, ///< (near) zero volume: traversed with zero length, never integrated
  TetNoData = 2,     ///< a vertex scalar is NaN/Inf: transparent, ignored by MIP and iso
  TetSkip = 4,       ///< ActiveRegion only: invisible for this render, the walk leaves it
  /// Bit (TetUnmatchedFace0 << f): face f is a boundary face although another cell has the same
  /// face, on the same side (folded or inverted cells) or beside two or more others. A ray
  /// leaving there may still be inside the mesh.
  TetUnmatchedFace0 = 16
};

/// std::allocator whose resize() leaves new elements default-initialised (trivial types: not
/// zero-filled) for arrays that are written in full right after their allocation. On Linux,
/// blocks of 8 MB and more are aligned to 2 MB and advised as transparent huge pages: the
/// preprocessing writes each of its arrays once, and the first touch of 4 KB pages made page
/// faults a quarter of it on this virtual machine (perf; headsq's full 1.8M-cell mesh: 172k ->
/// 35k minor faults, 3.3-6.2 s -> 2.5-2.9 s on one thread).
template<class T>
struct DefaultInitAllocator : std::allocator<T>
{
  static constexpr std::size_t HugePage = std::size_t(2) << 20;
  static constexpr std::size_t HugeBlock = 4 * HugePage; ///< smallest block on huge pages

  template<class U>
  struct rebind
  {
    using other = DefaultInitAllocator<U>;
  };
  DefaultInitAllocator() = default;
  template<class U>
  DefaultInitAllocator(const DefaultInitAllocator<U>&) noexcept
  {
  }
  T* allocate(std::size_t n)
  {
    const std::size_t bytes = n * sizeof(T);
#if defined(__linux__)
    if (bytes >= HugeBlock)
    {
      void* p = nullptr;
      if (posix_memalign(&p, HugePage, bytes) != 0 || !p)
      {
        throw std::bad_alloc();
      }
      madvise(p, bytes, MADV_HUGEPAGE);
      return static_cast<T*>(p);
    }
#endif
    return std::allocator<T>::allocate(n);
  }
  void deallocate(T* p, std::size_t n) noexcept
  {
#if defined(__linux__)
    if (n * sizeof(T) >= HugeBlock)
    {
      std::free(p);
      return;
    }
#endif
    std::allocator<T>::deallocate(p, n);
  }
  template<class U>
  void construct(U* p) noexcept(std::is_nothrow_default_constructible<U>::value)
  {
    ::new (static_cast<void*>(p)) U;
  }
  template<class U, class... Args>
  void construct(U* p, Args&&... args)
  {
    ::new (static_cast<void*>(p)) U(std::forward<Args>(args)...);
  }
};

struct PreparedMesh::Impl
{
  std::int64_t NumberOfTets = 0;
  std::int64_t NumberOfDegenerate = 0;
  /// Faces shared by cells that do not form a conforming pair (folded or overlapping cells on
  /// the same side, or more than two cells): boundary faces inside the mesh.
  std::int64_t NumberOfUnmatchedFaces = 0;
  double Origin[3] = { 0.0, 0.0, 0.0 }; ///< world position of the local frame's origin
  double Bounds[6] = { 0.0, 0.0, 0.0, 0.0, 0.0, 0.0 }; ///< world bounds
  double ScalarRange[2] = { 0.0, 0.0 };
  double Diagonal = 0.0; ///< bounding-box diagonal (local and world alike)
  double MeanEdge = 0.0; ///< mean edge length: the scale of relocation nudges

  /// Everything one walk step reads about a tetrahedron, in one record of three cache lines
  /// (the separate arrays cost five line touches per step).
  struct alignas(64) TetRecord
  {
    /// nx[4], ny[4], nz[4], w[4]; face f (opposite vertex f) is {x : n.x <= w}, n outward and
    /// of unit length (zero for a zero-area face).
    double Plane[16];
    /// f(x) = a + g.x in the local frame (eq. 1): a, gx, gy, gz.
    double Coeff[4];
    /// Min and max vertex scalar; exit values are clamped into it, which keeps slivers (where
    /// a + g.x amplifies rounding) within what linear interpolation can produce.
    double Range[2];
    /// Neighbour tet * 4 + its face index across face f, or -1 (boundary).
    std::int32_t Neighbor[4];
  };
  std::vector<TetRecord, DefaultInitAllocator<TetRecord>> Cells; ///< written in full by Build()
  const double* PlanesOf(std::int64_t cell) const { return this->Cells[cell].Plane; }
  std::int32_t NeighborOf(std::int64_t cell, int f) const { return this->Cells[cell].Neighbor[f]; }
  std::vector<std::uint8_t> Flags; ///< TetFlags per tet

  BoundaryBVH Boundary; ///< boundary triangles for entry and re-entry (section 5)
  /// Every boundary triangle lies on a face of the bounding box: the domain is the box (the
  /// paper's case), so it is convex and a ray enters it at most once.
  bool BoxDomain = false;

  /// Kept for ActiveRegion, whose boundary triangles run between cells: the local vertex
  /// positions and each tetrahedron's vertex ids (in the stored cell order).
  std::vector<double> LocalPoints;
  std::vector<std::int32_t> TetIds;
  /// Unique per Build() in the process: an ActiveRegion recognises the mesh it was made for.
  std::uint64_t Generation = 0;

  /// TetMeshInput::CellScalars: constant per cell, so the walk does not carry a cell's exit
  /// value into the next one, and the gradients (always in GradientCoeffs) are those of the
  /// volume-weighted vertex means.
  bool CellData = false;
  bool Gradients = false;
  bool SmoothGradients = false;
  /// 12 per tet when smooth: for each gradient component k, a_k, b_k (3): the linear interpolant
  /// of the volume-weighted vertex gradients (section 3, eq. 2 per component). With CellData
  /// also when not smooth: then b_k = 0 and a_k the cell's gradient of the vertex means.
  std::vector<float> GradientCoeffs;
};

static_assert(sizeof(PreparedMesh::Impl::TetRecord) == sizeof(double) * TetRecordDoubles,
  "BoundaryBVH reads the planes with a stride of TetRecordDoubles");

} // namespace tetracast

#endif
