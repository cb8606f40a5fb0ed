// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file BoundaryEntry.h
 * @brief Private: a bounding volume hierarchy over the boundary triangles of a tetrahedral mesh.
 *
 * Generalises the paper's ray entrance (section 2.2 clips with the data cube) to any domain, as
 * its section 5 proposes: the boundary triangles are extracted and every entry point of a ray is
 * found, so non-convex meshes, meshes with omitted empty cells and disconnected pieces are
 * entered again after each exit. Instead of the suggested sorted z-buffer fragments, the walk
 * asks for the next entering triangle beyond its current exit, which needs no per-pixel lists.
 *
 * The triangle test is watertight (Woop, Benthin, Wald, "Watertight ray/triangle intersection",
 * JCGT 2013) with every edge function evaluated with its lower vertex id first, so a ray through
 * a shared boundary edge or vertex hits at least one of the triangles there whatever rounding
 * and FMA contraction do. The hit parameter comes from the owner tetrahedron's face plane, the
 * same number the walk computes for that face.
 */
#ifndef tetracast_BoundaryEntry_h
#define tetracast_BoundaryEntry_h

#include <cstddef>
#include <cstdint>
#include <vector>

namespace tetracast
{

/// Size in doubles of PreparedMesh::Impl::TetRecord, the stride of the planes BoundaryBVH reads.
constexpr int TetRecordDoubles = 24;

/// One boundary triangle: sorted vertex ids, their local positions, and the owning tet face.
struct BoundaryTriangle
{
  std::int64_t Ids[3];
  double P[9];
  std::int32_t Owner; ///< tet * 4 + face
};

/// Per-ray constants of the watertight test.
struct BoundaryRay
{
  double O[3];
  double D[3];
  double InvD[3];
  int Kx, Ky, Kz;
  double Sx, Sy, Sz;
  void Set(const double o[3], const double d[3]);
};

class BoundaryBVH
{
public:
  /// Builds the hierarchy; triangles are reordered (their final index is the face id).
  void Build(std::vector<BoundaryTriangle>&& triangles, double diagonal);
  void Clear();

  /// Finds the nearest triangle crossing with t in [tMin, tMax] whose id is not in
  /// exclude[0..nExclude): entering faces only (outward normal against the ray), or any face
  /// crossed transversally when @a allowExit. @a planes is the first plane of
  /// PreparedMesh::Impl::Cells (records of TetRecordDoubles doubles, the 16 plane values first).
  /// Returns the triangle index or -1; @a t and @a entering describe the hit.
  std::int32_t Next(const BoundaryRay& ray,
    double tMin,
    double tMax,
    const std::int32_t* exclude,
    int nExclude,
    bool allowExit,
    const double* planes,
    double& t,
    bool& entering) const;

  /// The test Next() applies to one triangle: true when the ray crosses triangle @a i with t in
  /// [tMin, tMax] (entering only unless @a allowExit). Lets a caller try a guess first (the
  /// previous ray's entry face, paper 2.2) before searching the hierarchy.
  bool Hit(const BoundaryRay& ray,
    std::int32_t i,
    double tMin,
    double tMax,
    bool allowExit,
    const double* planes,
    double& t,
    bool& entering) const;

  /// Edge adjacency of the triangles (for a closed boundary such as a box's): the triangle
  /// across each edge (edge v joins vertices v and v + 1 mod 3), -1 where the edge does not
  /// join exactly two triangles. Needed by WalkTo().
  void BuildAdjacency();

  /// Paper 2.2's coherent entry: from triangle @a start (the previous ray's entry), walk over
  /// the boundary towards the point @a p on it, crossing the edge that @a p lies farthest
  /// beyond, until a triangle passes Hit() (entering, t in [tMin, tMax]). At most @a maxSteps
  /// triangles; -1 when the walk fails (the caller then searches the hierarchy).
  std::int32_t WalkTo(const BoundaryRay& ray,
    std::int32_t start,
    const double p[3],
    double tMin,
    double tMax,
    const double* planes,
    int maxSteps,
    double& t,
    bool& entering) const;

  std::int64_t GetNumberOfTriangles() const
  {
    return static_cast<std::int64_t>(this->Triangles.size());
  }
  const BoundaryTriangle& GetTriangle(std::int32_t i) const { return this->Triangles[i]; }
  std::size_t GetMemoryBytes() const;

private:
  struct Node
  {
    double Min[3];
    double Max[3];
    std::int32_t First; ///< first child (inner) or first triangle (leaf)
    std::int32_t Count; ///< 0 for inner nodes
  };
  std::vector<Node> Nodes;
  std::vector<BoundaryTriangle> Triangles;
  std::vector<std::int32_t> EdgeNeighbor; ///< 3 per triangle (BuildAdjacency)
  double Pad = 0.0;
};

} // namespace tetracast

#endif
