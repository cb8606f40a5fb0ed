// SPDX-License-Identifier: BSD-3-Clause
// RenderImage: ray entrance, cell-to-cell traversal and compositing (paper sections 2.2-3).
// PreparedMesh lives in TetraMeshPrep.cxx, the boundary hierarchy in BoundaryEntry.cxx and the
// integration rules in RayIntegrator.h.
#include "TetraRayCaster.h"

#include "BoundaryEntry.h"
#include "RayIntegrator.h"
#include "TetraMeshPrep.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <limits>
#include <type_traits>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace tetracast
{

namespace
{

constexpr int TileSize = 16;
/// Boundary entries per ray: at least this, and at least the mesh's number of boundary
/// triangles (a ray can enter each piece of a soup once), so that only a ray that cycles is cut.
constexpr int MaxEntries = 4096;
constexpr int MaxExcluded = 32;   ///< recently used entry faces remembered per ray
constexpr int MaxZeroSteps = 256; ///< consecutive zero-length steps before relocating
constexpr int MaxFoldProbes = 32; ///< boundary crossings tried after an exit on folded meshes
constexpr int MaxEntryWalk = 16;  ///< box triangles walked from the previous ray's entry
/// Invisible cells walked through in one run before the boundary hierarchy is asked (skipping).
/// Render instructions on the reports' 200k meshes (callgrind, 250x250, trapezoid) for budgets
/// 0 / 4 / 8 / 16 / 32 / 64 on the MRI: 777M / 590M / 572M / 568M / 571M / 572M; at 16 the CT
/// head 472M -> 453M, Colin27 975M -> 811M (855M without skipping).
constexpr int SkipWalkBudget = 16;
constexpr int MaxRelocateSteps = 1024;
constexpr int MaxLights = 8;
constexpr double SubPieceDepth = 0.5; ///< optical-depth bound of one emission sub-piece
constexpr int MaxSubPieces = 64;
/// Largest change du of -ln(1 - alpha) across a piece for the StiffAware fast path: the
/// neglected fourth-order term of its mean extinction is about du^4 / 720 per unit distance.
constexpr double FastPieceDTau = 0.1;
constexpr int ReferenceStepsPerUnit = 16;
constexpr int ReferenceMinSteps = 16;
constexpr int ReferenceMaxSteps = 1 << 14;
constexpr double NegligibleTransmittance = 1e-12;
/// |n.d| of an exit face below which its crossing parameter is checked against the next cell
/// (Walk): the parameter's rounding error is about 1e-16 / |n.d| of the ray's scale, and the
/// walk's tolerances are 1e-10 of it.
constexpr double IllConditioned = 1e-6;

using Impl = PreparedMesh::Impl;

// ---------------------------------------------------------------------------------------------
// Geometry shared by the forward walk, the backward location walk and recovery.

/// Paper 2.3 "alpha-clipping": the exit among the faces the ray leaves through (outward normal
/// along the ray), excluding the entry face. Ties keep the lower face index. Shared faces give
/// bit-identical parameters in both cells (TetraMeshPrep.h), so the choice is consistent.
#if defined(__SSE2__)
/// The ray broadcast into SSE2 registers once per walk rather than once per step.
struct RayRegs
{
  __m128d Dx, Dy, Dz, Ox, Oy, Oz;
  RayRegs() = default;
  RayRegs(const double o[3], const double d[3])
    : Dx(_mm_set1_pd(d[0]))
    , Dy(_mm_set1_pd(d[1]))
    , Dz(_mm_set1_pd(d[2]))
    , Ox(_mm_set1_pd(o[0]))
    , Oy(_mm_set1_pd(o[1]))
    , Oz(_mm_set1_pd(o[2]))
  {
  }
};

/// Two faces per SSE2 register, branch-free selection. The arithmetic is the scalar formula
/// (ExitFace below, non-SSE2 branch) operation for operation (no FMA on baseline x86-64), so
/// the parameters stay bit-identical to BoundaryBVH::Next() and to the neighbour's view of a
/// shared face.
TETRACAST_INLINE int ExitFaceRegs(const double* __restrict pl,
  const RayRegs& r,
  int entry,
  double& tExit,
  int& illMask)
{
  const __m128d nx0 = _mm_loadu_pd(pl), nx1 = _mm_loadu_pd(pl + 2);
  const __m128d ny0 = _mm_loadu_pd(pl + 4), ny1 = _mm_loadu_pd(pl + 6);
  const __m128d nz0 = _mm_loadu_pd(pl + 8), nz1 = _mm_loadu_pd(pl + 10);
  const __m128d w0 = _mm_loadu_pd(pl + 12), w1 = _mm_loadu_pd(pl + 14);
  const __m128d den0 =
    _mm_add_pd(_mm_add_pd(_mm_mul_pd(nx0, r.Dx), _mm_mul_pd(ny0, r.Dy)), _mm_mul_pd(nz0, r.Dz));
  const __m128d den1 =
    _mm_add_pd(_mm_add_pd(_mm_mul_pd(nx1, r.Dx), _mm_mul_pd(ny1, r.Dy)), _mm_mul_pd(nz1, r.Dz));
  const __m128d num0 = _mm_sub_pd(w0,
    _mm_add_pd(_mm_add_pd(_mm_mul_pd(nx0, r.Ox), _mm_mul_pd(ny0, r.Oy)), _mm_mul_pd(nz0, r.Oz)));
  const __m128d num1 = _mm_sub_pd(w1,
    _mm_add_pd(_mm_add_pd(_mm_mul_pd(nx1, r.Ox), _mm_mul_pd(ny1, r.Oy)), _mm_mul_pd(nz1, r.Oz)));
  const __m128d t0 = _mm_div_pd(num0, den0), t1 = _mm_div_pd(num1, den1);
  const __m128d zero = _mm_setzero_pd();
  const __m128d inf = _mm_set1_pd(std::numeric_limits<double>::infinity());
  // A face qualifies when the ray leaves through it, it is not the entry face, and its
  // parameter is finite (t < inf also rejects NaN), exactly as the scalar rule. The masks
  // stay in vector registers: the walk is latency bound, and a detour through integer masks
  // and a table load lengthens every step's dependency chain.
  const __m128d ent = _mm_set1_pd(static_cast<double>(entry));
  const __m128d ok0 = _mm_and_pd(_mm_and_pd(_mm_cmpgt_pd(den0, zero), _mm_cmplt_pd(t0, inf)),
    _mm_cmpneq_pd(_mm_set_pd(1.0, 0.0), ent));
  const __m128d ok1 = _mm_and_pd(_mm_and_pd(_mm_cmpgt_pd(den1, zero), _mm_cmplt_pd(t1, inf)),
    _mm_cmpneq_pd(_mm_set_pd(3.0, 2.0), ent));
  const __m128d s0 = _mm_or_pd(_mm_and_pd(ok0, t0), _mm_andnot_pd(ok0, inf));
  const __m128d s1 = _mm_or_pd(_mm_and_pd(ok1, t1), _mm_andnot_pd(ok1, inf));
  const __m128d m2 = _mm_min_pd(s0, s1);
  const __m128d m = _mm_min_pd(m2, _mm_unpackhi_pd(m2, m2));
  const __m128d bt = _mm_unpacklo_pd(m, m);
  const int hits =
    (_mm_movemask_pd(_mm_cmpeq_pd(s0, bt)) | (_mm_movemask_pd(_mm_cmpeq_pd(s1, bt)) << 2)) &
    (_mm_movemask_pd(ok0) | (_mm_movemask_pd(ok1) << 2));
  // Faces nearly parallel to the ray (bit f set): their parameters are ill-conditioned.
  const __m128d ill = _mm_set1_pd(IllConditioned);
  illMask =
    _mm_movemask_pd(_mm_cmplt_pd(den0, ill)) | (_mm_movemask_pd(_mm_cmplt_pd(den1, ill)) << 2);
  if (hits == 0)
  {
    tExit = std::numeric_limits<double>::infinity();
    return -1;
  }
  // Ties keep the lower face index; its parameter is the minimum itself.
  tExit = _mm_cvtsd_f64(m);
  return __builtin_ctz(static_cast<unsigned>(hits));
}
#endif

/// Paper 2.3 "alpha-clipping": the exit among the faces the ray leaves through (outward normal
/// along the ray), excluding the entry face. Ties keep the lower face index. Shared faces give
/// bit-identical parameters in both cells (TetraMeshPrep.h), so the choice is consistent.
inline int ExitFace(const double* pl,
  const double o[3],
  const double d[3],
  int entry,
  double& tExit)
{
#if defined(__SSE2__)
  int illMask;
  return ExitFaceRegs(pl, RayRegs(o, d), entry, tExit, illMask);
#else
  double den[4], num[4];
  for (int f = 0; f < 4; ++f)
  {
    den[f] = pl[f] * d[0] + pl[4 + f] * d[1] + pl[8 + f] * d[2];
    num[f] = pl[12 + f] - (pl[f] * o[0] + pl[4 + f] * o[1] + pl[8 + f] * o[2]);
  }
  int best = -1;
  double bt = std::numeric_limits<double>::infinity();
  for (int f = 0; f < 4; ++f)
  {
    if (f != entry && den[f] > 0.0)
    {
      const double t = num[f] / den[f];
      if (t < bt)
      {
        bt = t;
        best = f;
      }
    }
  }
  tExit = bt;
  return best;
#endif
}

/// Largest signed distance of @a p outside the face planes of @a cell, and that face.
inline double Outside(const Impl& m, std::int32_t cell, const double p[3], int& worst)
{
  const double* pl = m.PlanesOf(cell);
  double dmax = -std::numeric_limits<double>::infinity();
  worst = 0;
  for (int f = 0; f < 4; ++f)
  {
    const double dist = pl[f] * p[0] + pl[4 + f] * p[1] + pl[8 + f] * p[2] - pl[12 + f];
    if (dist > dmax)
    {
      dmax = dist;
      worst = f;
    }
  }
  return dmax;
}

/// A flat cell's planes say nothing about where a point is. Searches the connected flat cells
/// around @a cell (bounded) for the adjacent regular cell that the point violates least.
inline std::int32_t LeaveDegenerate(const Impl& m, const double p[3], std::int32_t cell)
{
  constexpr int MaxVisit = 256;
  std::int32_t visit[MaxVisit];
  int nv = 0, head = 0;
  visit[nv++] = cell;
  std::int32_t best = -1;
  double bestOut = std::numeric_limits<double>::infinity();
  while (head < nv)
  {
    const std::int32_t c = visit[head++];
    for (int f = 0; f < 4; ++f)
    {
      const std::int32_t nb = m.NeighborOf(c, f);
      if (nb < 0)
      {
        continue;
      }
      const std::int32_t n = nb >> 2;
      if (m.Flags[n] & TetDegenerate)
      {
        bool seen = false;
        for (int i = 0; i < nv && !seen; ++i)
        {
          seen = visit[i] == n;
        }
        if (!seen && nv < MaxVisit)
        {
          visit[nv++] = n;
        }
        continue;
      }
      int w;
      const double out = Outside(m, n, p, w);
      if (out < bestOut || (out == bestOut && n < best))
      {
        bestOut = out;
        best = n;
      }
    }
  }
  return best;
}

/// Walk helper for an exit parameter @a tx from a face nearly parallel to the ray: the
/// neighbour across it (slot @a nb) gives its own exit; when that one is well conditioned and
/// lies before @a tx (but not before @a t), it is the better estimate of where the ray leaves.
#if defined(__GNUC__)
__attribute__((noinline))
#endif
double CheckIllConditionedExit(const Impl& m,
  const double o[3],
  const double d[3],
  std::int32_t nb,
  double t,
  double tx)
{
  if (nb < 0 || (m.Flags[nb >> 2] & TetDegenerate))
  {
    return tx;
  }
  const double* pl = m.PlanesOf(nb >> 2);
  double tn;
  const int g = ExitFace(pl, o, d, nb & 3, tn);
  if (g < 0 || !(tn < tx))
  {
    return tx;
  }
  const double den = pl[g] * d[0] + pl[4 + g] * d[1] + pl[8 + g] * d[2];
  return den >= IllConditioned ? std::max(t, tn) : tx;
}

/// The ray's parameter interval [tIn, tOut] inside the half-spaces of @a cell (the same
/// face arithmetic as the walk). False when the ray misses the cell: a face (nearly) parallel
/// to the ray with the ray point at @a t outside it by more than @a tol.
inline bool CellInterval(const Impl& m,
  std::int32_t cell,
  const double o[3],
  const double d[3],
  double t,
  double tol,
  double& tIn,
  double& tOut)
{
  const double* pl = m.PlanesOf(cell);
  tIn = -std::numeric_limits<double>::infinity();
  tOut = std::numeric_limits<double>::infinity();
  for (int f = 0; f < 4; ++f)
  {
    const double den = pl[f] * d[0] + pl[4 + f] * d[1] + pl[8 + f] * d[2];
    const double num = pl[12 + f] - (pl[f] * o[0] + pl[4 + f] * o[1] + pl[8 + f] * o[2]);
    // A face (nearly) parallel to the ray gives an arbitrary parameter: only its side counts.
    if (den >= IllConditioned)
    {
      tOut = std::min(tOut, num / den);
    }
    else if (den <= -IllConditioned)
    {
      tIn = std::max(tIn, num / den);
    }
    else if (num - den * t < -tol)
    {
      return false;
    }
  }
  return tIn <= tOut + tol;
}

/// Result of CrossFlat().
enum class FlatCrossing
{
  Cell,     ///< continue in the returned cell
  Boundary, ///< the ray leaves the mesh here (the flat cells carry the boundary)
  Failed    ///< nothing consistent found: fall back to nudge and relocation
};

/// A zero-volume cell has no inside, and its planes say nothing about where the ray goes. The
/// ray that reaches it at parameter @a t (from @a prev through @a prevFace, or from the
/// boundary when @a prev < 0) continues in one of the regular cells around the connected flat
/// cells: the one whose ray interval contains t (within @a tol) and reaches furthest beyond
/// it. The previous cell is the last resort (continue in it without the face that led into the
/// flat cell), for a ray that lies in that face's plane and only seemed to cross it. Bounded
/// search.
inline FlatCrossing CrossFlat(const Impl& m,
  const double o[3],
  const double d[3],
  double t,
  double tol,
  std::int32_t flat,
  std::int32_t prev,
  int prevFace,
  std::int32_t& cell,
  int& entry)
{
  // Breadth-first through the flat cells and through the regular cells that contain the ray
  // point at t: where the ray passes an edge or a vertex, the cell it continues in may be
  // several face steps away from the flat cell, around that edge or vertex.
  constexpr int MaxVisit = 384;
  std::int32_t visit[MaxVisit];
  int nv = 0, head = 0;
  visit[nv++] = flat;
  bool boundary = false;
  std::int32_t best = -1;
  double bestOut = -std::numeric_limits<double>::infinity();
  const double p[3] = { o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2] };
  while (head < nv)
  {
    const std::int32_t c = visit[head++];
    for (int f = 0; f < 4; ++f)
    {
      const std::int32_t nb = m.NeighborOf(c, f);
      if (nb < 0)
      {
        // A boundary face through the point: the ray may leave the mesh here.
        const double* pl = m.PlanesOf(c);
        boundary = boundary ||
          std::fabs(pl[f] * p[0] + pl[4 + f] * p[1] + pl[8 + f] * p[2] - pl[12 + f]) <= tol;
        continue;
      }
      const std::int32_t n = nb >> 2;
      bool seen = false;
      for (int i = 0; i < nv && !seen; ++i)
      {
        seen = visit[i] == n;
      }
      if (seen || nv >= MaxVisit)
      {
        continue;
      }
      if (m.Flags[n] & TetDegenerate)
      {
        // Only flat cells whose plane holds the point (the plane of any face with an area).
        const double* pl = m.PlanesOf(n);
        bool near = true;
        for (int g = 0; g < 4 && near; ++g)
        {
          near = std::fabs(pl[g] * p[0] + pl[4 + g] * p[1] + pl[8 + g] * p[2] - pl[12 + g]) <= tol;
        }
        if (near)
        {
          visit[nv++] = n;
        }
        continue;
      }
      double tIn, tOut;
      // Regular cells: only those whose closure holds the point at t (ray interval around t).
      if (!CellInterval(m, n, o, d, t, tol, tIn, tOut) || !(tIn <= t + tol && tOut >= t - tol))
      {
        continue;
      }
      visit[nv++] = n;
      if (n != prev && (tOut > bestOut || (tOut == bestOut && n < best)))
      {
        best = n;
        bestOut = tOut;
      }
    }
  }
  // A cell the ray only touches here (zero length) is a valid continuation, as at edges and
  // vertices of regular cells; but where the ray also touches the boundary it may be leaving.
  if (best >= 0 && (bestOut > t + tol || !boundary))
  {
    cell = best;
    entry = -1;
    return FlatCrossing::Cell;
  }
  if (prev >= 0 && prevFace >= 0)
  {
    // Only a face nearly parallel to the ray can be a false crossing; without it, the walk
    // still has the cell's well-conditioned exit (the outward normals span all directions).
    const double* pl = m.PlanesOf(prev);
    const double den = pl[prevFace] * d[0] + pl[4 + prevFace] * d[1] + pl[8 + prevFace] * d[2];
    double tx;
    if (den < IllConditioned && ExitFace(pl, o, d, prevFace, tx) >= 0 && tx > t + tol)
    {
      cell = prev;
      entry = prevFace;
      return FlatCrossing::Cell;
    }
  }
  return boundary ? FlatCrossing::Boundary : FlatCrossing::Failed;
}

/// Paper 2.2 search: move to the neighbour across the face whose plane the point violates
/// most. Flat cells are stepped over (LeaveDegenerate). Returns 1 when a regular cell containing
/// the point is found, 0 when the walk leaves the mesh, -1 when it does not settle.
inline int GreedyLocate(const Impl& m, const double p[3], double tol, std::int32_t& cell)
{
  for (int it = 0; it < MaxRelocateSteps; ++it)
  {
    if (m.Flags[cell] & TetDegenerate)
    {
      const std::int32_t next = LeaveDegenerate(m, p, cell);
      if (next < 0)
      {
        return -1;
      }
      cell = next;
    }
    int worst;
    if (Outside(m, cell, p, worst) <= tol)
    {
      return 1;
    }
    const std::int32_t nb = m.NeighborOf(cell, worst);
    if (nb < 0)
    {
      return 0;
    }
    cell = nb >> 2;
  }
  return -1;
}

/// Finds the cell containing the ray point at @a tTarget by walking the ray backwards from a
/// boundary face it leaves through at @a tHit (camera inside the mesh, recovery). Uses the same
/// consistent exit rule as the forward walk, on the reversed ray. @a stepLimited (optional)
/// tells a walk stopped by @a maxSteps, still inside the mesh, from one that failed.
bool LocateBackward(const Impl& m,
  const double o[3],
  const double d[3],
  std::int32_t slot,
  double tTarget,
  std::int64_t maxSteps,
  std::int32_t& cell,
  bool* stepLimited = nullptr)
{
  if (stepLimited)
  {
    *stepLimited = false;
  }
  const double nd[3] = { -d[0], -d[1], -d[2] };
  cell = slot >> 2;
  int entry = slot & 3;
  const double target = -tTarget;
  for (std::int64_t s = 0; s < maxSteps; ++s)
  {
    double tx;
    const int f = ExitFace(m.PlanesOf(cell), o, nd, entry, tx);
    if (f < 0)
    {
      return false;
    }
    if (tx >= target)
    {
      return true;
    }
    const std::int32_t nb = m.NeighborOf(cell, f);
    if (nb < 0)
    {
      return false;
    }
    cell = nb >> 2;
    entry = nb & 3;
  }
  if (stepLimited)
  {
    *stepLimited = true;
  }
  return false;
}

inline void GradientAt(const Impl& m,
  std::int32_t cell,
  const double o[3],
  const double d[3],
  double t,
  double g[3])
{
  if (!m.GradientCoeffs.empty())
  {
    const float* gc = m.GradientCoeffs.data() + 12 * static_cast<std::size_t>(cell);
    const double p[3] = { o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2] };
    for (int k = 0; k < 3; ++k)
    {
      g[k] = gc[4 * k] + gc[4 * k + 1] * p[0] + gc[4 * k + 2] * p[1] + gc[4 * k + 3] * p[2];
    }
  }
  else
  {
    const double* c = m.Cells[cell].Coeff;
    g[0] = c[1];
    g[1] = c[2];
    g[2] = c[3];
  }
}

// ---------------------------------------------------------------------------------------------
// Segment policies. Segment() returns true when the ray should stop (opaque enough).

struct PolicyBase
{
  const Impl* M = nullptr;
  const PreparedTF* TF = nullptr;
  RayShader* Shader = nullptr;
  const double* O = nullptr;
  const double* D = nullptr;
  double StopTransmittance = 0.0;
  double FirstHit = std::numeric_limits<double>::infinity();
  /// World length per unit of the ray parameter (RenderSettings::MeshToWorld; 1 without it):
  /// optical depths multiply segment lengths by it, positions along the ray do not.
  double LengthScale = 1.0;
  /// Per cell, the gradient opacity factor (PreparedTF::GradientFactor of its gradient); null
  /// without gradient opacity. It scales the cell's extinction, i.e. its optical depths, which
  /// is the same as scaling its segment lengths: every integration rule stays as exact as it is.
  const float* Gamma = nullptr;

  /// LengthScale times the gradient opacity factor of @a cell.
  TETRACAST_INLINE double DepthScale(std::int32_t cell) const
  {
    return this->Gamma ? this->LengthScale * static_cast<double>(this->Gamma[cell])
                       : this->LengthScale;
  }
};

inline void StoreComposite(const RayAccum& acc, float* px)
{
  const double a = 1.0 - acc.Transmittance;
  px[0] = static_cast<float>(std::min(1.0, std::max(0.0, acc.R)));
  px[1] = static_cast<float>(std::min(1.0, std::max(0.0, acc.G)));
  px[2] = static_cast<float>(std::min(1.0, std::max(0.0, acc.B)));
  px[3] = static_cast<float>(std::min(1.0, std::max(0.0, a)));
}

template<bool Shaded>
struct TrapezoidPolicy : PolicyBase
{
  RayAccum Acc;
  double LastS = std::numeric_limits<double>::quiet_NaN();
  double LastTau = 0.0, LastC[3] = { 0.0, 0.0, 0.0 };

  void Reset()
  {
    this->Acc = RayAccum();
    this->LastS = std::numeric_limits<double>::quiet_NaN();
    this->FirstHit = std::numeric_limits<double>::infinity();
  }
  bool Segment(std::int32_t cell, double t0, double t1, double s0, double s1)
  {
    const PreparedTF& tf = *this->TF;
    double c0[3], c1[3], tau0, tau1;
    // The exit value of one cell is the entry value of the next: reuse its table lookup.
    if (s0 == this->LastS)
    {
      tau0 = this->LastTau;
      c0[0] = this->LastC[0];
      c0[1] = this->LastC[1];
      c0[2] = this->LastC[2];
    }
    else
    {
      tf.LookUp<false>(s0, tau0, c0);
    }
    tf.LookUp<false>(s1, tau1, c1);
    this->LastS = s1;
    this->LastTau = tau1;
    this->LastC[0] = c1[0];
    this->LastC[1] = c1[1];
    this->LastC[2] = c1[2];
    const double T = (t1 - t0) * this->DepthScale(cell) * 0.5 * (tau0 + tau1);
    if (!(T > 0.0))
    {
      return false;
    }
    this->FirstHit = std::min(this->FirstHit, t0);
    double c[3] = { 0.5 * (c0[0] + c1[0]), 0.5 * (c0[1] + c1[1]), 0.5 * (c0[2] + c1[2]) };
    if (Shaded)
    {
      double g[3], sc[3];
      GradientAt(*this->M, cell, this->O, this->D, 0.5 * (t0 + t1), g);
      this->Shader->Shade(g, c, sc);
      std::copy(sc, sc + 3, c);
    }
    EmitConstant(this->Acc, T, c);
    return this->Acc.Transmittance <= this->StopTransmittance;
  }
  void Finish(float* px) const { StoreComposite(this->Acc, px); }
};

template<bool Shaded>
struct StiffPolicy : PolicyBase
{
  RayAccum Acc;
  // The end of one piece is the start of the next (also across cells, see Walk): its
  // extinction, the one logarithm per piece end, is reused.
  int LastK = -1;
  double LastS = 0.0, LastTau = 0.0;
  int SegK1 = -1;
  double SegS1 = std::numeric_limits<double>::quiet_NaN();
  // Table values at the last exit of the fast path.
  double FastS = std::numeric_limits<double>::quiet_NaN();
  double FastTau = 0.0, FastC[3] = { 0.0, 0.0, 0.0 };
  double SegScale = 1.0; ///< DepthScale() of the segment's cell (Segment, Piece)

  void Reset()
  {
    this->Acc = RayAccum();
    this->FirstHit = std::numeric_limits<double>::infinity();
    this->FastS = std::numeric_limits<double>::quiet_NaN();
    this->LastK = -1;
    this->SegK1 = -1;
    this->SegS1 = std::numeric_limits<double>::quiet_NaN();
  }

  double EndTau(int k, double s, double a)
  {
    if (k == this->LastK && s == this->LastS)
    {
      return this->LastTau;
    }
    return this->TF->Tau(a);
  }

  /// EmitLinear() of a (sub-)piece with end colours @a ca and @a cb; shaded, both lit with the
  /// gradient at @a tMid (one normal and one specular term for the two).
  void EmitPiece(std::int32_t cell,
    double tMid,
    double T,
    double e,
    double E,
    const double ca[3],
    const double cb[3])
  {
    if (Shaded)
    {
      double g[3], diff[3], spec[3], sa[3], sb[3];
      GradientAt(*this->M, cell, this->O, this->D, tMid, g);
      this->Shader->Light(g, diff, spec);
      this->Shader->Apply(diff, spec, ca, sa);
      this->Shader->Apply(diff, spec, cb, sb);
      EmitLinear(this->Acc, T, e, E, sa, sb);
    }
    else
    {
      EmitLinear(this->Acc, T, e, E, ca, cb);
    }
  }

  /// One piece on which alpha and colour are linear in distance (interval @a k of the TF);
  /// @a len in ray parameter units (positions), optical depths in world lengths.
  bool Piece(int k, double sa, double sb, std::int32_t cell, double tStart, double len)
  {
    double aa, ab, ca[3], cb[3];
    this->TF->Eval(k, sa, aa, ca);
    this->TF->Eval(k, sb, ab, cb);
    if (!(len > 0.0) || (aa <= 0.0 && ab <= 0.0))
    {
      return false;
    }
    const double ta = this->EndTau(k, sa, aa);
    const double tb = this->TF->Tau(ab);
    this->LastK = k;
    this->LastS = sb;
    this->LastTau = tb;
    const double tm = this->TF->MeanTauFromEnds(aa, ab, ta, tb);
    const double lenW = len * this->SegScale;
    const double T = lenW * tm;
    if (!(T > 0.0))
    {
      return false;
    }
    this->FirstHit = std::min(this->FirstHit, tStart);
    const double dc = std::max(
      std::fabs(cb[0] - ca[0]), std::max(std::fabs(cb[1] - ca[1]), std::fabs(cb[2] - ca[2])));
    if (!Shaded && T <= SubPieceDepth)
    {
      const double e = T <= FastEmissionDepth ? fastmath::ExpNegSmall(T) : fastmath::Exp(-T);
      EmitLinear(this->Acc, T, e, this->TF->EmissionE(aa, ab, ta, tb, tm, lenW, dc, e), ca, cb);
      return this->Acc.Transmittance <= this->StopTransmittance;
    }
    // Optically deep pieces are cut into sub-pieces of bounded depth so that the emission
    // rule stays accurate for very opaque cells (unit distance far below the cell size).
    const int n = T <= SubPieceDepth
      ? 1
      : static_cast<int>(std::min<double>(MaxSubPieces, std::ceil(T / SubPieceDepth)));
    const double inv = 1.0 / n;
    double a0 = aa, t0 = ta, c0[3] = { ca[0], ca[1], ca[2] };
    for (int j = 0; j < n; ++j)
    {
      const double u1 = (j + 1) * inv;
      const double a1 = j + 1 == n ? ab : aa + (ab - aa) * u1;
      const double t1 = j + 1 == n ? tb : this->TF->Tau(a1);
      double c1[3];
      for (int q = 0; q < 3; ++q)
      {
        c1[q] = j + 1 == n ? cb[q] : ca[q] + (cb[q] - ca[q]) * u1;
      }
      const double tmj = n == 1 ? tm : this->TF->MeanTauFromEnds(a0, a1, t0, t1);
      const double Tj = lenW * inv * tmj;
      const double ej = fastmath::Exp(-Tj);
      const double Ej = this->TF->EmissionE(a0, a1, t0, t1, tmj, lenW * inv, dc * inv, ej);
      this->EmitPiece(cell, tStart + (j + 0.5) * inv * len, Tj, ej, Ej, c0, c1);
      if (this->Acc.Transmittance <= this->StopTransmittance)
      {
        return true;
      }
      a0 = a1;
      t0 = t1;
      std::copy(c1, c1 + 3, c0);
    }
    return false;
  }

  bool Segment(std::int32_t cell, double t0, double t1, double s0, double s1)
  {
    const PreparedTF& tf = *this->TF;
    const double len = t1 - t0;
    this->SegScale = this->DepthScale(cell);
    // Entry value = previous exit value (Walk), so its interval is known already.
    const int k0 = s0 == this->SegS1 ? this->SegK1 : tf.LocateFrom(this->SegK1, s0);
    const int k1 = tf.LocateFrom(k0, s1);
    this->SegS1 = s1;
    this->SegK1 = k1;
    if (k0 == k1)
    {
      // No node crossed: one piece, nothing at all in a fully transparent interval.
      if (tf.Iv[k0].Transparent)
      {
        return false;
      }
      {
        // Shallow, nearly homogeneous piece (the common case): face values from the table,
        // the mean extinction to second order and the emission from the moment series, one
        // exponential in all; shaded, both face colours lit at the segment's midpoint (as
        // Piece() lights a single sub-piece). Anything else takes the exact route below.
        double ta, tb, ca[3], cb[3];
        if (s0 == this->FastS)
        {
          ta = this->FastTau;
          ca[0] = this->FastC[0];
          ca[1] = this->FastC[1];
          ca[2] = this->FastC[2];
        }
        else
        {
          tf.LookUp(s0, ta, ca);
        }
        tf.LookUp(s1, tb, cb);
        this->FastS = s1;
        this->FastTau = tb;
        this->FastC[0] = cb[0];
        this->FastC[1] = cb[1];
        this->FastC[2] = cb[2];
        const double dt = tb - ta;
        // Exponential convention: -ln(1 - alpha) is convex in alpha, its mean over a linear
        // alpha is the trapezoid value minus (dt u)^2 / 12 / u + O(dt^4) (u = unit distance).
        const double du = dt * tf.UnitDistance;
        if (std::fabs(du) <= FastPieceDTau)
        {
          const double tm = tf.Exponential
            ? std::max(0.0, 0.5 * (ta + tb) - du * du * (1.0 / 12.0) * tf.InvUnit)
            : 0.5 * (ta + tb);
          const double lenW = len * this->SegScale;
          const double T = lenW * tm;
          if (T <= FastEmissionDepth)
          {
            if (!(T > 0.0))
            {
              return false;
            }
            this->FirstHit = std::min(this->FirstHit, t0);
            const double e = fastmath::ExpNegSmall(T);
            const double E = ConstantE(T, e) + lenW * dt * (1.0 / 12.0) -
              lenW * lenW * (ta * dt * (1.0 / 24.0) + dt * dt * (1.0 / 60.0));
            this->EmitPiece(cell, 0.5 * (t0 + t1), T, e, E, ca, cb);
            return this->Acc.Transmittance <= this->StopTransmittance;
          }
        }
      }
      return this->Piece(k0, s0, s1, cell, t0, len);
    }
    // The scalar is linear along the segment: split where it crosses transfer-function nodes.
    const int dir = k1 > k0 ? 1 : -1;
    const double ds = s1 - s0;
    double ua = 0.0, sa = s0;
    for (int k = k0; k != k1; k += dir)
    {
      const double node = dir > 0 ? tf.X[k] : tf.X[k - 1];
      const double ub = std::min(1.0, std::max(ua, (node - s0) / ds));
      if (this->Piece(k, sa, node, cell, t0 + ua * len, (ub - ua) * len))
      {
        return true;
      }
      ua = ub;
      sa = node;
    }
    return this->Piece(k1, sa, s1, cell, t0 + ua * len, (1.0 - ua) * len);
  }
  void Finish(float* px) const { StoreComposite(this->Acc, px); }
};

template<bool Shaded>
struct ReferencePolicy : PolicyBase
{
  RayAccum Acc;

  void Reset()
  {
    this->Acc = RayAccum();
    this->FirstHit = std::numeric_limits<double>::infinity();
  }
  bool Segment(std::int32_t cell, double t0, double t1, double s0, double s1)
  {
    const PreparedTF& tf = *this->TF;
    const double len = t1 - t0;
    double n = std::ceil(len * this->LengthScale * ReferenceStepsPerUnit / tf.UnitDistance);
    if (tf.MinSpacing > 0.0 && std::isfinite(tf.MinSpacing))
    {
      n = std::max(n, std::ceil(std::fabs(s1 - s0) * ReferenceStepsPerUnit / tf.MinSpacing));
    }
    const int steps = static_cast<int>(std::min<double>(
      ReferenceMaxSteps, std::max<double>(ReferenceMinSteps, std::isfinite(n) ? n : 0.0)));
    const double h = len / steps;
    const double depthScale = this->DepthScale(cell);
    for (int j = 0; j < steps; ++j)
    {
      const double u = (j + 0.5) / steps;
      double a, c[3];
      tf.Eval(s0 + (s1 - s0) * u, a, c);
      const double T = h * depthScale * tf.Tau(a);
      if (!(T > 0.0))
      {
        continue;
      }
      this->FirstHit = std::min(this->FirstHit, t0 + j * h);
      if (Shaded)
      {
        double g[3], sc[3];
        GradientAt(*this->M, cell, this->O, this->D, t0 + u * len, g);
        this->Shader->Shade(g, c, sc);
        std::copy(sc, sc + 3, c);
      }
      EmitConstant(this->Acc, T, c);
      if (this->Acc.Transmittance <= this->StopTransmittance)
      {
        return true;
      }
    }
    return false;
  }
  void Finish(float* px) const { StoreComposite(this->Acc, px); }
};

/// Maximum intensity: exact on linear cells, the maximum of a segment is at one of its ends.
struct MaximumPolicy : PolicyBase
{
  double Max = -std::numeric_limits<double>::infinity();
  bool Any = false;

  void Reset()
  {
    this->Max = -std::numeric_limits<double>::infinity();
    this->Any = false;
  }
  bool Segment(std::int32_t, double, double, double s0, double s1)
  {
    this->Max = std::max(this->Max, std::max(s0, s1));
    this->Any = true;
    return false;
  }
  void Finish(float* px) const
  {
    if (!this->Any)
    {
      px[0] = px[1] = px[2] = px[3] = 0.0f;
      return;
    }
    double a, c[3];
    this->TF->Eval(this->Max, a, c);
    px[0] = static_cast<float>(c[0] * a);
    px[1] = static_cast<float>(c[1] * a);
    px[2] = static_cast<float>(c[2] * a);
    px[3] = static_cast<float>(a);
  }
};

/// Section 3: iso-values between the entry and exit value are hit at the exact linear position,
/// in ray order; constant surface opacity, shaded with the (smoothed) gradient there.
struct IsoPolicy : PolicyBase
{
  const double* Values = nullptr; ///< sorted ascending
  const double* Opacity = nullptr;
  const double* Colors = nullptr; ///< 3 per value
  int Count = 0;
  RayAccum Acc;

  void Reset()
  {
    this->Acc = RayAccum();
    this->FirstHit = std::numeric_limits<double>::infinity();
  }
  bool Hit(int k, std::int32_t cell, double t)
  {
    double g[3], c[3];
    GradientAt(*this->M, cell, this->O, this->D, t, g);
    this->Shader->Shade(g, this->Colors + 3 * k, c);
    this->FirstHit = std::min(this->FirstHit, t);
    const double w = this->Opacity[k] * this->Acc.Transmittance;
    this->Acc.R += w * c[0];
    this->Acc.G += w * c[1];
    this->Acc.B += w * c[2];
    this->Acc.Transmittance *= 1.0 - this->Opacity[k];
    return this->Acc.Transmittance <= this->StopTransmittance;
  }
  bool Segment(std::int32_t cell, double t0, double t1, double s0, double s1)
  {
    if (s0 == s1)
    {
      return false;
    }
    const double* v = this->Values;
    const double inv = (t1 - t0) / (s1 - s0);
    // Half-open (s0, s1]: a value met exactly at a face is counted once, in the cell it enters.
    if (s1 > s0)
    {
      for (int k = static_cast<int>(std::upper_bound(v, v + this->Count, s0) - v);
           k < this->Count && v[k] <= s1;
           ++k)
      {
        if (this->Hit(k, cell, t0 + (v[k] - s0) * inv))
        {
          return true;
        }
      }
    }
    else
    {
      for (int k = static_cast<int>(std::lower_bound(v, v + this->Count, s0) - v) - 1;
           k >= 0 && v[k] >= s1;
           --k)
      {
        if (this->Hit(k, cell, t0 + (v[k] - s0) * inv))
        {
          return true;
        }
      }
    }
    return false;
  }
  void Finish(float* px) const { StoreComposite(this->Acc, px); }
};

// ---------------------------------------------------------------------------------------------
// The walk.

struct RayCounters
{
  std::int64_t Steps = 0;
  int Entries = 0;
  bool Recovered = false;
  bool Lost = false;
  bool StepLimit = false;
  bool Terminated = false;
  bool UnmatchedExit = false; ///< the last walk left through a face with TetUnmatchedFace0
  bool MeshExit = false;      ///< the last walk left through a face without neighbour
  /// Where the last walk left the mesh from an invisible cell (skipping), or NaN: a ray that
  /// leaves a box-shaped mesh there cannot come back.
  double SkipExitT = std::numeric_limits<double>::quiet_NaN();
};

enum class WalkEnd
{
  Exited,   ///< left through a boundary face at t
  Done,     ///< reached the end of the ray
  Stopped,  ///< the policy stopped the ray (opaque)
  Relocate, ///< inconsistency; the point at t must be located through the boundary structure
  StepLimit
};

struct RayFrame
{
  const std::uint8_t* Flags; ///< TetFlags per tet (with TetSkip when skipping empty space)
  double O[3];
  double D[3];
  double Nudge;
  double Tol;
  double BoxTol; ///< slab-clip versus face-plane parameter mismatch allowed at a box entry
  std::int64_t MaxSteps;
};

/// A walk's position between two steps.
struct WalkState
{
  std::int32_t Cell = -1;
  int Entry = -1;
  /// The cell the walk came from and the face it left through (for flat cells).
  std::int32_t Prev = -1;
  int PrevFace = -1;
  int ZeroSteps = 0;
  int SkipBudget = SkipWalkBudget;
  /// The linear interpolants of face neighbours agree on the shared face, so the exit value of
  /// one cell is used as the entry value of the next: no rounding jump between cells.
  bool HavePrev = false;
  double SPrev = 0.0;

  void Start(std::int32_t cell, int entry)
  {
    *this = WalkState();
    this->Cell = cell;
    this->Entry = entry;
  }
};

/// What a walk step changes: the ray's parameter, its place in the mesh, the policy's running
/// integral and the counters. RenderTiles keeps it in locals while it walks rays, so that the
/// compiler can hold it in registers.
template<class Policy>
struct LaneState
{
  double T = 0.0;
  WalkState W;
  Policy Pol;
  RayCounters Rc;
  std::int64_t CellSteps = 0;
};

/// Everything one ray carries from its first entry to its pixel: the walk's state, the
/// boundary bookkeeping between walks (section 5) and the pixel. Rays are resumable at every
/// step, so that one thread can walk several of them in turn (RenderTiles).
template<class Policy>
struct RayTask
{
  RayFrame Ray;
#if defined(__SSE2__)
  RayRegs Regs;
#endif
  /// The part of the ray that is rendered, [TStart, TEnd]: from the near plane (or the clipping
  /// planes) to the far plane, the opaque geometry of the depth buffer or the clipping planes.
  double TStart = 0.0, TEnd = 0.0;
  RayShader Shader;
  LaneState<Policy> S;
  // Between walks (TraceBegin / TraceNextWalk / TraceAfterWalk).
  BoundaryRay Br;
  std::int32_t Excluded[MaxExcluded];
  int NExcluded = 0, NextSlot = 0;
  /// Inside-check: the nearest boundary crossing of any kind tells whether the point at T lies
  /// inside the mesh (it is then an exit). Needed at the ray start and after an inconsistency.
  bool Inside = true;
  bool Recovering = false;
  bool AfterExit = false; ///< the last walk left through an unmatched shared face
  bool BoxFast = false;
  std::int64_t Queries = 0, MaxEntriesPerRay = 0;
  double BoxIn = 0.0, BoxOut = 0.0;
  // The pixel.
  float* Px = nullptr;
  std::size_t Pixel = 0;
};

/// One step of the walk (paper 2.3): the exit face of the current cell, its segment handed to
/// the policy, the neighbour across. Returns false, with @a result, when the walk ends.
template<class Policy>
TETRACAST_INLINE bool WalkStep(const Impl& m,
  const RayTask<Policy>& task,
  LaneState<Policy>& ls,
  WalkEnd& result)
{
  const RayFrame& ray = task.Ray;
  WalkState& w = ls.W;
  RayCounters& rc = ls.Rc;
  const double* o = ray.O;
  const double* d = ray.D;
  const Impl::TetRecord* __restrict cells = m.Cells.data();
  const std::uint8_t* __restrict flags = ray.Flags;
  const double tEnd = task.TEnd;
  const std::int32_t cell = w.Cell;
  const int entry = w.Entry;
  double t = ls.T;
  if (++rc.Steps > ray.MaxSteps)
  {
    result = WalkEnd::StepLimit;
    return false;
  }
  double tx;
  const std::uint8_t fl = flags[cell];
#if defined(__GNUC__)
  // The next cell is one of the neighbours: start loading all of their records now, while
  // this step computes which. The walk waits on that load otherwise (about half of its time
  // when rays are far apart, as in the first passes of image refinement, whose frames this
  // made 19-28 % faster on the reports' 200k meshes); the entry face's neighbour (the cell just
  // left) and the boundary faces (the cell itself) are in cache already, so their prefetches
  // cost next to nothing.
  for (int k = 0; k < 4; ++k)
  {
    const std::int32_t nbk = cells[cell].Neighbor[k];
    const char* rec = reinterpret_cast<const char*>(cells + (nbk < 0 ? cell : (nbk >> 2)));
    static_assert(sizeof(Impl::TetRecord) == 192, "three cache lines per record");
    __builtin_prefetch(rec);
    __builtin_prefetch(rec + 64);
    __builtin_prefetch(rec + 128);
  }
#endif
  if (fl & TetSkip)
  {
    // An invisible cell (ActiveRegion). If the ray only touches it (passes through an edge
    // or a vertex it shares with visible cells: no length inside), the walk goes on through
    // it like through any cell, without integrating: the ray has not left the visible region
    // (found on brainsmall's full mesh seen along a voxel-diagonal plane, where the walk
    // stopped at such a touch and the hierarchy, rightly, had no entry to offer). Otherwise,
    // past a short gap (below), the ray leaves the visible region here and the boundary
    // hierarchy finds where it comes back.
    double tz;
    int illz = 0;
#if defined(__SSE2__)
    const int fz = ExitFaceRegs(cells[cell].Plane, task.Regs, entry, tz, illz);
#else
    const int fz = ExitFace(cells[cell].Plane, o, d, entry, tz);
    if (fz >= 0)
    {
      const double* pl = cells[cell].Plane;
      illz = (pl[fz] * d[0] + pl[4 + fz] * d[1] + pl[8 + fz] * d[2] < IllConditioned) << fz;
    }
#endif
    const std::int32_t nz = fz >= 0 ? cells[cell].Neighbor[fz] : -1;
    // Short runs of invisible cells are walked through too, without integrating: a boundary
    // query costs about as much as SkipWalkBudget such steps (callgrind), and adaptive
    // meshes mesh their empty space coarsely, so many gaps end within a few cells. Once the
    // budget of a run is spent, or at an ill-conditioned exit, the boundary hierarchy takes
    // over. Exact either way: shared faces give bit-identical parameters (TetraMeshPrep.h),
    // so the visible cell is entered at the same point as through the hierarchy.
    const bool touch = tz <= t + ray.Tol;
    if (nz >= 0 && w.ZeroSteps <= MaxZeroSteps &&
      (touch || (w.SkipBudget > 0 && !((illz >> fz) & 1))))
    {
      if (touch)
      {
        ++w.ZeroSteps;
      }
      else
      {
        --w.SkipBudget;
        if (tz >= tEnd)
        {
          ls.T = tEnd;
          result = WalkEnd::Done;
          return false;
        }
        w.ZeroSteps = 0;
        ls.T = tz;
      }
      w.HavePrev = false;
      w.Prev = cell;
      w.PrevFace = fz;
      w.Cell = nz >> 2;
      w.Entry = nz & 3;
      return true;
    }
    if (fz >= 0 && nz < 0)
    {
      rc.SkipExitT = tz;
    }
    result = WalkEnd::Exited;
    return false;
  }
  w.SkipBudget = SkipWalkBudget;
  const bool flat = (fl & TetDegenerate) != 0;
  int f = -1, illMask = 0;
  if (flat)
  {
    std::int32_t next = -1;
    int nextEntry = -1;
    const FlatCrossing fc = w.ZeroSteps > MaxZeroSteps
      ? FlatCrossing::Failed
      : CrossFlat(m, o, d, t, ray.Tol, cell, w.Prev, w.PrevFace, next, nextEntry);
    if (fc == FlatCrossing::Cell)
    {
      // Zero-length moves: the step bound and the zero-step guard bound them.
      ++w.ZeroSteps;
      w.HavePrev = false;
      w.Prev = -1;
      w.Cell = next;
      w.Entry = nextEntry;
      return true;
    }
    if (fc == FlatCrossing::Boundary)
    {
      result = WalkEnd::Exited;
      return false;
    }
  }
  else
  {
#if defined(__SSE2__)
    f = ExitFaceRegs(cells[cell].Plane, task.Regs, entry, tx, illMask);
#else
    f = ExitFace(cells[cell].Plane, o, d, entry, tx);
    if (f >= 0)
    {
      const double* pl = cells[cell].Plane;
      illMask = (pl[f] * d[0] + pl[4 + f] * d[1] + pl[8 + f] * d[2] < IllConditioned) << f;
    }
#endif
  }
  if (f < 0 || w.ZeroSteps > MaxZeroSteps)
  {
    // No face to leave through, no progress, or flat cells that could not be crossed: move
    // the point a little along the ray (the paper's correction, section 2.3) and find its
    // cell again. These are inconsistencies, counted as recovered rays.
    rc.Recovered = true;
    t += ray.Nudge;
    ls.T = t;
    if (t >= tEnd)
    {
      result = WalkEnd::Done;
      return false;
    }
    const double p[3] = { o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2] };
    w.HavePrev = false;
    w.Prev = -1;
    std::int32_t located = cell;
    if (GreedyLocate(m, p, ray.Tol, located) == 1)
    {
      w.Cell = located;
      w.Entry = -1;
      w.ZeroSteps = 0;
      return true;
    }
    result = WalkEnd::Relocate;
    return false;
  }
  // An exit face nearly parallel to the ray has a parameter good only to about eps / |n.d|
  // (1e-4 of a cell next to 1e-12 caps). The neighbour sees the same crossing (shared
  // planes), but when its own well-conditioned exit lies before it, the ray has left both
  // cells there: the walk must not run past it.
  if (((illMask >> f) & 1) && tx > t)
  {
    tx = CheckIllConditionedExit(m, o, d, cells[cell].Neighbor[f], t, tx);
  }
  tx = tx < t ? t : tx;
  const bool last = tx >= tEnd;
  tx = last ? tEnd : tx;
  if (tx > t)
  {
    w.ZeroSteps = 0;
    if (fl & TetNoData)
    {
      w.HavePrev = false;
    }
    else
    {
      const double* c = cells[cell].Coeff;
      const double* r = cells[cell].Range;
      const double lo = r[0], hi = r[1];
      // Eq. 1 along the ray: f(o + t d) = (a + g.o) + t (g.d).
      const double A = c[0] + c[1] * o[0] + c[2] * o[1] + c[3] * o[2];
      const double B = c[1] * d[0] + c[2] * d[1] + c[3] * d[2];
      const double s0 = w.HavePrev ? w.SPrev : std::min(hi, std::max(lo, A + t * B));
      const double s1 = std::min(hi, std::max(lo, A + tx * B));
      w.SPrev = s1;
      w.HavePrev = !m.CellData;
      ++ls.CellSteps;
      if (ls.Pol.Segment(cell, t, tx, s0, s1))
      {
        ls.T = tx;
        result = WalkEnd::Stopped;
        return false;
      }
    }
  }
  else
  {
    ++w.ZeroSteps;
  }
  ls.T = tx;
  if (last)
  {
    result = WalkEnd::Done;
    return false;
  }
  const std::int32_t nb = cells[cell].Neighbor[f];
  if (nb < 0)
  {
    rc.UnmatchedExit = (fl & (TetUnmatchedFace0 << f)) != 0;
    rc.MeshExit = true;
    result = WalkEnd::Exited;
    return false;
  }
  w.Prev = cell;
  w.PrevFace = f;
  w.Cell = nb >> 2;
  w.Entry = nb & 3;
  return true;
}

/// What the rays of one render share.
struct TraceContext
{
  const Impl* M;
  const BoundaryBVH* Boundary;
  /// The boundary is the mesh's bounding box (section 2.2; not when skipping, whose boundary
  /// is the visible region's).
  bool BoxDomain;
  /// The mesh fills its bounding box (with or without skipping).
  bool BoxMesh;
};

/// What the rays of one tile pass on to the next (reset per tile, so that the image does not
/// depend on which thread ran which tiles): the last entry triangle into a box domain, and the
/// cell the last ray that started inside the mesh started in.
struct TileHints
{
  std::int32_t Entry = -1;
  std::int32_t Start = -1;
};

/// Starts a ray from its TStart to its TEnd (RayFrame, TStart and TEnd set). Box domain
/// (section 2.2): the ray is clipped with the box first; the entry query then only searches
/// around the entry point, and a ray that leaves the box cannot come back. False when it misses
/// the box.
template<class Policy>
bool TraceBegin(const TraceContext& ctx, RayTask<Policy>& task)
{
  const Impl& m = *ctx.M;
  const RayFrame& ray = task.Ray;
  task.Br.Set(ray.O, ray.D);
#if defined(__SSE2__)
  task.Regs = RayRegs(ray.O, ray.D);
#endif
  task.NExcluded = 0;
  task.NextSlot = 0;
  task.S.T = task.TStart;
  task.Inside = true;
  task.Recovering = false;
  task.AfterExit = false;
  task.Queries = 0;
  task.MaxEntriesPerRay =
    std::max<std::int64_t>(MaxEntries, ctx.Boundary->GetNumberOfTriangles());
  task.BoxIn = 0.0;
  task.BoxOut = task.TEnd;
  task.BoxFast = false;
  if (ctx.BoxMesh)
  {
    double t0 = task.TStart, t1 = task.TEnd;
    for (int k = 0; k < 3; ++k)
    {
      const double lo = m.Bounds[2 * k] - m.Origin[k], hi = m.Bounds[2 * k + 1] - m.Origin[k];
      if (ray.D[k] == 0.0)
      {
        if (ray.O[k] < lo || ray.O[k] > hi)
        {
          return false;
        }
        continue;
      }
      double a = (lo - ray.O[k]) / ray.D[k], b = (hi - ray.O[k]) / ray.D[k];
      if (a > b)
      {
        std::swap(a, b);
      }
      t0 = std::max(t0, a);
      t1 = std::min(t1, b);
    }
    if (t1 < t0 - ray.Tol)
    {
      return false;
    }
    task.BoxIn = t0;
    task.BoxOut = t1;
    task.BoxFast = ctx.BoxDomain && t0 > task.TStart + ray.Tol;
  }
  return true;
}

/// The next entry of the ray into the mesh (section 5) from its current T, or its location
/// when it starts inside the mesh or after an inconsistency: sets up the walk from there.
/// False when the ray has no further entry.
template<class Policy>
bool TraceNextWalk(const TraceContext& ctx, RayTask<Policy>& task, TileHints& hints)
{
  const Impl& m = *ctx.M;
  const BoundaryBVH& boundary = *ctx.Boundary;
  const RayFrame& ray = task.Ray;
  const BoundaryRay& br = task.Br;
  RayCounters& rc = task.S.Rc;
  const double tEnd = task.TEnd;
  double& t = task.S.T;
  std::int32_t* excluded = task.Excluded;
  std::int32_t& entryHint = hints.Entry;
  // A ray that starts inside the mesh (a camera inside it, a clipping plane through it) starts
  // next to where the tile's previous such ray started: a short greedy walk from that cell
  // locates it, instead of the boundary query and the walk back from the first exit (which
  // lies far behind: clipping the CT head's 200k mesh at its centre cost 50-90 % more than the
  // half it integrates). Not on meshes with unmatched faces, whose overlapping cells make
  // containment ambiguous; a failed walk falls back to the query.
  if (task.Inside && !task.BoxFast && hints.Start >= 0 && t == task.TStart && t < tEnd &&
    m.NumberOfUnmatchedFaces == 0)
  {
    const double p[3] = { ray.O[0] + t * ray.D[0], ray.O[1] + t * ray.D[1],
      ray.O[2] + t * ray.D[2] };
    std::int32_t cell = hints.Start;
    if (GreedyLocate(m, p, ray.Tol, cell) == 1)
    {
      task.Inside = false;
      hints.Start = cell;
      ++rc.Entries;
      task.S.W.Start(cell, -1);
      return true;
    }
    hints.Start = -1;
  }
  while (t < tEnd)
  {
    if (rc.Entries >= task.MaxEntriesPerRay || task.Queries++ >= 2 * task.MaxEntriesPerRay)
    {
      // The per-ray bounds on mesh entries and boundary queries cut the ray short: count it
      // like the per-walk step bound, never return a silently truncated ray.
      rc.StepLimit = true;
      return false;
    }
    double tHit;
    bool entering = false;
    std::int32_t bf = -1;
    if (task.BoxFast)
    {
      // Paper 2.2 coherence: neighbouring rays usually enter the box through the same face,
      // so the previous ray's entry triangle is tried before the hierarchy. In a box any
      // entering triangle at the clip point is a valid entry.
      task.BoxFast = false;
      const double boxIn = task.BoxIn;
      const double lo = boxIn - ray.BoxTol, hi = std::min(tEnd, boxIn + ray.BoxTol);
      // When it misses, the walk goes from it over the box's triangles towards the clip point
      // (paper 2.2: the entry is found by walking from the previous ray's); the hierarchy is
      // the fallback when that walk fails.
      if (entryHint >= 0 &&
        boundary.Hit(br, entryHint, lo, hi, false, m.Cells.front().Plane, tHit, entering))
      {
        bf = entryHint;
      }
      else
      {
        const double p[3] = { ray.O[0] + boxIn * ray.D[0], ray.O[1] + boxIn * ray.D[1],
          ray.O[2] + boxIn * ray.D[2] };
        bf = boundary.WalkTo(
          br, entryHint, p, lo, hi, m.Cells.front().Plane, MaxEntryWalk, tHit, entering);
        if (bf < 0)
        {
          bf =
            boundary.Next(br, lo, hi, excluded, 0, false, m.Cells.front().Plane, tHit, entering);
        }
        entryHint = bf >= 0 ? bf : entryHint;
      }
    }
    if (bf < 0)
    {
      // Whether the point at t lies inside the mesh (Inside) is told by the nearest crossing
      // of any kind, which may lie beyond the end of the rendered part: a camera inside the
      // mesh, looking at opaque geometry inside it too, or a clipping plane through it.
      bf = boundary.Next(br, t - ray.Tol,
        task.Inside ? std::numeric_limits<double>::infinity() : tEnd, excluded, task.NExcluded,
        task.Inside, m.Cells.front().Plane, tHit, entering);
      if (bf >= 0 && entering && tHit > tEnd)
      {
        return false;
      }
    }
    if (task.AfterExit)
    {
      // The walk left through a face that another cell shares on the same side (folded or
      // inverted cells, as in the tetrahedralized combustion chamber): the ray may still be
      // inside the mesh. A consistent boundary is entered again before it is left again; a
      // nearer exit crossing means the ray is inside cells it reached without crossing the
      // boundary. It is located there and walked on, and counted as recovered, instead of
      // skipping to the next entry (which lost segments silently).
      task.AfterExit = false;
      // An exit at the next entry's point is a touch (the ray grazes an edge or vertex of the
      // boundary), not a sign of being inside.
      const double lo = t + ray.Tol, hi = bf >= 0 ? std::min(tHit - ray.Tol, tEnd) : tEnd;
      double tx;
      bool enters;
      const std::int32_t bx = hi > lo
        ? boundary.Next(br, lo, hi, nullptr, 0, true, m.Cells.front().Plane, tx, enters)
        : -1;
      if (bx >= 0 && !enters)
      {
        bf = bx;
        tHit = tx;
        entering = false;
        t = lo;
        rc.Recovered = true;
        task.Recovering = true;
      }
      else if (m.NumberOfUnmatchedFaces > 0)
      {
        // Folded cells may also reach past the next entry (the cells entered there overlap
        // them): an exit crossing further on whose cells lead back to here, walked backwards,
        // shows that the ray is inside them (docs/STABILITY.md R9). A few crossings are tried.
        // Crossings found are excluded rather than stepped over: the two faces of a fold
        // coincide, and only one of them may lead back.
        std::int32_t probed[MaxFoldProbes];
        for (int k = 0; k < MaxFoldProbes; ++k)
        {
          const std::int32_t b =
            boundary.Next(br, lo, tEnd, probed, k, true, m.Cells.front().Plane, tx, enters);
          if (b < 0)
          {
            break;
          }
          probed[k] = b;
          std::int32_t c;
          if (!enters &&
            LocateBackward(m, ray.O, ray.D, boundary.GetTriangle(b).Owner, lo, ray.MaxSteps, c))
          {
            bf = b;
            (void)c;
            tHit = tx;
            entering = false;
            t = lo;
            rc.Recovered = true;
            task.Recovering = true;
            break;
          }
        }
      }
    }
    if (bf < 0)
    {
      return false;
    }
    const std::int32_t slot = boundary.GetTriangle(bf).Owner;
    std::int32_t cell;
    int entry;
    if (!entering)
    {
      const bool start = task.Inside && t == task.TStart;
      task.Inside = false;
      bool stepLimited = false;
      bool found = LocateBackward(m, ray.O, ray.D, slot, t, ray.MaxSteps, cell, &stepLimited);
      if (!found)
      {
        // The backward walk met a flat or inconsistent cell, or the step bound: search from
        // the exit face's cell.
        const double p[3] = {
          ray.O[0] + t * ray.D[0], ray.O[1] + t * ray.D[1], ray.O[2] + t * ray.D[2]
        };
        cell = slot >> 2;
        found = GreedyLocate(m, p, ray.Tol, cell) == 1;
      }
      if (!found)
      {
        // A backward walk stopped by the step bound was inside the mesh for all its steps:
        // the part of the ray up to the crossing is inside, and stays unrendered when the
        // greedy walk cannot reach it either (a small MaxStepsPerRay, the start more than
        // MaxRelocateSteps cells away). The ray is counted as cut by the bound, never
        // silently shortened. A walk that failed otherwise (it left the mesh: the start is
        // outside and the crossing was a touch; flat cells) leaves nothing out.
        rc.Lost = rc.Lost || task.Recovering;
        rc.StepLimit = rc.StepLimit || stepLimited;
        t = std::max(t, tHit);
        continue;
      }
      hints.Start = start ? cell : hints.Start;
      entry = -1;
    }
    else
    {
      task.Inside = false;
      cell = slot >> 2;
      entry = slot & 3;
      t = std::max(t, tHit);
      excluded[task.NextSlot] = bf;
      task.NextSlot = (task.NextSlot + 1) % MaxExcluded;
      task.NExcluded = std::min(task.NExcluded + 1, MaxExcluded);
    }
    task.Recovering = false;
    ++rc.Entries;
    task.S.W.Start(cell, entry);
    return true;
  }
  return false;
}

/// After a walk ended with @a end: false when the ray is finished, true when it goes on with
/// the next entry (TraceNextWalk).
template<class Policy>
bool TraceAfterWalk(const TraceContext& ctx, RayTask<Policy>& task, WalkEnd end)
{
  RayCounters& rc = task.S.Rc;
  if (end == WalkEnd::Done)
  {
    return false;
  }
  if (end == WalkEnd::Stopped)
  {
    rc.Terminated = true;
    return false;
  }
  if (end == WalkEnd::StepLimit)
  {
    rc.StepLimit = true;
    return false;
  }
  // A ray that leaves a box domain cannot come back, unless it only touched the boundary
  // (entered at an edge or vertex, or through flat cells): then the next entry follows.
  if (end == WalkEnd::Exited && ctx.BoxDomain && task.S.T >= task.BoxOut - task.Ray.BoxTol)
  {
    return false;
  }
  // With skipping the same holds for the mesh's own boundary, left from a visible cell or from
  // an invisible one: no boundary query for the rest of the ray.
  if (end == WalkEnd::Exited && ctx.BoxMesh && !ctx.BoxDomain)
  {
    const double exitT = rc.MeshExit ? task.S.T : rc.SkipExitT;
    if (exitT >= task.BoxOut - task.Ray.BoxTol)
    {
      return false;
    }
  }
  if (end == WalkEnd::Relocate)
  {
    task.Inside = true;
    task.Recovering = true;
  }
  // On a mesh with unmatched faces every exit from the mesh is checked, not only exits through
  // such a face: folded cells that stick out of the mesh cover ordinary boundary faces from
  // outside, so a ray leaving through one of those may be inside the folded cells already.
  // (Leaving the visible region for invisible cells, with skipping, is no exit from the mesh.)
  task.AfterExit = end == WalkEnd::Exited &&
    (rc.UnmatchedExit || (ctx.M->NumberOfUnmatchedFaces > 0 && rc.MeshExit));
  rc.UnmatchedExit = false;
  rc.MeshExit = false;
  rc.SkipExitT = std::numeric_limits<double>::quiet_NaN();
  return true;
}

struct TileStats
{
  std::int64_t Rays = 0, Hit = 0, Steps = 0, Entries = 0, Lost = 0, Recovered = 0, Terminated = 0,
               StepLimit = 0, Interpolated = 0;
};

/// Adaptive image refinement (RenderSettings::ImageRefinementTolerance): rays first on a
/// lattice of spacing 2^RefinementLevels, then one pass per halving of the spacing. Measured
/// on the report's three 200k-cell scenes at 500x500 (rays saved against the RMS difference to
/// one ray per pixel): spacing 4 with the coarse pass held to a quarter of the tolerance beats
/// spacing 2 (which cannot save more than 3/4 of the rays), spacing 8 and 16 (misses up to
/// 69/255 for 6 % fewer cell steps) and spacing 4 with one tolerance for both passes.
constexpr int RefinementLevels = 2;
/// Tolerance factor of the passes before the last: they interpolate over twice the distance or
/// more, and what they interpolate is interpolated from again.
constexpr float CoarseToleranceFactor = 0.25f;

/// The pass a pixel belongs to: 0 on the coarsest lattice, k when its coordinates are both
/// multiples of 2^(levels - k) but not both of 2^(levels - k + 1). Each pass reads only pixels
/// of earlier passes.
inline int RefinementPass(int i, int j)
{
  const unsigned bits = static_cast<unsigned>(i | j) | (1u << RefinementLevels);
  return RefinementLevels - __builtin_ctz(bits);
}

inline bool InterpolatePixel(const float* rgba, const float* firstHit, int width, int height,
  int i, int j, int pass, float tol, float out[4], float& hit)
{
  // Spacing of this pass: both coordinates are multiples of h, at least one is an odd one.
  const int h = 1 << (RefinementLevels - pass);
  int ni[4], nj[4], n = 0;
  const bool oddI = (i & h) != 0;
  const bool oddJ = (j & h) != 0;
  if (oddI && oddJ)
  {
    const int di[4] = { -h, h, -h, h }, dj[4] = { -h, -h, h, h };
    for (int k = 0; k < 4; ++k)
    {
      ni[n] = i + di[k];
      nj[n++] = j + dj[k];
    }
  }
  else if (oddI)
  {
    ni[0] = i - h;
    nj[0] = j;
    ni[1] = i + h;
    nj[1] = j;
    n = 2;
  }
  else
  {
    ni[0] = i;
    nj[0] = j - h;
    ni[1] = i;
    nj[1] = j + h;
    n = 2;
  }
  std::size_t idx[4];
  hit = std::numeric_limits<float>::infinity();
  for (int k = 0; k < n; ++k)
  {
    if (ni[k] < 0 || nj[k] < 0 || ni[k] >= width || nj[k] >= height)
    {
      return false;
    }
    idx[k] = static_cast<std::size_t>(nj[k]) * width + ni[k];
    if (firstHit)
    {
      hit = std::min(hit, firstHit[idx[k]]);
    }
  }
#if defined(__SSE2__)
  // One pixel is one register: the report's refined CT head frame (500x500, 16/255, 215k
  // pixels interpolated) takes 3.6 % fewer instructions than with a loop over the channels
  // (callgrind). The sum is formed in the same order, so the pixels are the same; a NaN
  // neighbour (never written by the renderer) fails the test instead of being averaged in.
  __m128 sum = _mm_add_ps(_mm_setzero_ps(), _mm_loadu_ps(rgba + 4 * idx[0]));
  __m128 lo = sum, hi = sum;
  for (int k = 1; k < n; ++k)
  {
    const __m128 q = _mm_loadu_ps(rgba + 4 * idx[k]);
    lo = _mm_min_ps(lo, q);
    hi = _mm_max_ps(hi, q);
    sum = _mm_add_ps(sum, q);
  }
  if (_mm_movemask_ps(_mm_cmple_ps(_mm_sub_ps(hi, lo), _mm_set1_ps(tol))) != 0xF)
  {
    return false;
  }
  _mm_storeu_ps(out, _mm_mul_ps(sum, _mm_set1_ps(1.0f / static_cast<float>(n))));
  return true;
#else
  float lo[4], hi[4], sum[4] = { 0.0f, 0.0f, 0.0f, 0.0f };
  for (int k = 0; k < n; ++k)
  {
    const float* q = rgba + 4 * idx[k];
    for (int c = 0; c < 4; ++c)
    {
      lo[c] = k == 0 ? q[c] : std::min(lo[c], q[c]);
      hi[c] = k == 0 ? q[c] : std::max(hi[c], q[c]);
      sum[c] += q[c];
    }
  }
  for (int c = 0; c < 4; ++c)
  {
    if (!(hi[c] - lo[c] <= tol))
    {
      return false;
    }
  }
  const float inv = 1.0f / static_cast<float>(n);
  for (int c = 0; c < 4; ++c)
  {
    out[c] = sum[c] * inv;
  }
  return true;
#endif
}

inline bool Unproject(const double* M, double x, double y, double z, double out[3])
{
  double v[4];
  for (int r = 0; r < 4; ++r)
  {
    v[r] = M[4 * r] * x + M[4 * r + 1] * y + M[4 * r + 2] * z + M[4 * r + 3];
  }
  if (!(v[3] != 0.0) || !std::isfinite(v[3]))
  {
    return false;
  }
  for (int k = 0; k < 3; ++k)
  {
    out[k] = v[k] / v[3];
  }
  return std::isfinite(out[0]) && std::isfinite(out[1]) && std::isfinite(out[2]);
}

struct RenderJob
{
  const Impl* M;
  const std::uint8_t* Flags;    ///< m.Flags, or the ActiveRegion's flags
  const BoundaryBVH* Boundary;  ///< m.Boundary, or the ActiveRegion's boundary
  bool BoxDomain;
  const PreparedTF* TF;
  const RenderSettings* S;
  float* RGBA;
  int TilesX;
  /// Adaptive image refinement: -1 renders every pixel (off); 0, 1, 2 render that pass only,
  /// interpolating within that pass's tolerance.
  int Pass = -1;
  float RefineTolerance = 0.0f;
  /// The pass's pixels of a full tile in serpentine order, as cursor values (PassPixels of
  /// them; SetPass): every full tile has the pattern of the first.
  std::array<std::uint16_t, TileSize * TileSize> PassCursors;
  int PassPixels = 0;

  /// Tile origins are multiples of TileSize, itself a multiple of 2^RefinementLevels, so the
  /// list of the first tile serves all full tiles. Stepping through it instead of testing every
  /// pixel saves each pass a division and a pattern test per pixel of the image (500x500,
  /// 16/255 on the report's CT head: 3 % fewer instructions per frame, callgrind; ~1 % of the
  /// time).
  void SetPass(int pass)
  {
    static_assert(TileSize % (1 << RefinementLevels) == 0, "tiles repeat the pass pattern");
    this->Pass = pass;
    this->PassPixels = 0;
    for (int c = 0; pass >= 0 && c < TileSize * TileSize; ++c)
    {
      const int row = c / TileSize, col = c % TileSize;
      const int i = (row & 1) != 0 ? TileSize - 1 - col : col;
      if (RefinementPass(i, row) == pass)
      {
        this->PassCursors[this->PassPixels++] = static_cast<std::uint16_t>(c);
      }
    }
  }
  double StopTransmittance;
  bool TerminationEnabled;
  const float* Gamma = nullptr; ///< PolicyBase::Gamma
  // Shading
  std::vector<double> LightDir, LightColor;
  /// RenderSettings::MeshToWorld is not the identity: per-ray length scale and view direction,
  /// normals through NormalMatrix (its inverse transpose).
  bool Transformed = false;
  double NormalMatrix[9];
  // Iso
  std::vector<double> IsoValues, IsoOpacity, IsoColors;
  /// RenderSettings::ClipPlanes relative to the mesh's origin (the rays' frame): 4 per plane.
  std::vector<double> Clip;
};

/// Rays one thread walks in turn. A walk step is one long dependency chain (the exit face
/// decides which record the next step loads: ~70 cycles), so a single ray leaves much of the
/// core idle; two independent rays stepped alternately overlap their chains. Bit-identical
/// images. Measured on the report's 200k CT head scene (500x500, one thread, best of 5 runs):
/// maximum intensity 0.233 -> 0.171 s; composite, whose integration fills the core already,
/// gains 3-4 % (trapezoid 0.224 -> 0.217 s, stiff-aware 0.286 -> 0.274 s).
constexpr int RayLanes = 2;
static_assert(RayLanes == 2, "RenderTiles steps lanes 0 and 1");

template<class Policy>
void RenderTiles(const RenderJob& job, std::int64_t begin, std::int64_t end, TileStats* stats)
{
  const Impl& m = *job.M;
  const RenderSettings& s = *job.S;
  const TraceContext ctx{ &m, job.Boundary, job.BoxDomain, m.BoxDomain };
  RayTask<Policy> lanes[RayLanes];
  for (RayTask<Policy>& lane : lanes)
  {
    RayShader& shader = lane.Shader;
    shader.Ambient = s.Shade.Ambient;
    shader.Diffuse = s.Shade.Diffuse;
    shader.Specular = s.Shade.Specular;
    shader.Power = s.Shade.SpecularPower;
    shader.NumLights = static_cast<int>(job.LightDir.size() / 3);
    shader.LightDir = job.LightDir.data();
    shader.LightColor = job.LightColor.data();
    shader.NormalMatrix = job.Transformed ? job.NormalMatrix : nullptr;
    Policy& pol = lane.S.Pol;
    pol.M = &m;
    pol.TF = job.TF;
    pol.Shader = &shader;
    pol.StopTransmittance = job.StopTransmittance;
    pol.Gamma = job.Gamma;
    if constexpr (std::is_same<Policy, IsoPolicy>::value)
    {
      pol.Values = job.IsoValues.data();
      pol.Opacity = job.IsoOpacity.data();
      pol.Colors = job.IsoColors.data();
      pol.Count = static_cast<int>(job.IsoValues.size());
    }
    RayFrame& ray = lane.Ray;
    ray.Flags = job.Flags;
    pol.O = ray.O;
    pol.D = ray.D;
    ray.MaxSteps = 2 * m.NumberOfTets + 4096;
    if (s.MaxStepsPerRay > 0)
    {
      ray.MaxSteps = std::min(ray.MaxSteps, s.MaxStepsPerRay);
    }
  }

  for (std::int64_t tile = begin; tile < end; ++tile)
  {
    TileStats& ts = stats[tile];
    // Reset per tile: the image must not depend on which thread ran which tiles before.
    TileHints hints;
    const int tx = static_cast<int>(tile % job.TilesX), ty = static_cast<int>(tile / job.TilesX);
    const int i0 = tx * TileSize, j0 = ty * TileSize;
    const int i1 = std::min(s.Width, i0 + TileSize), j1 = std::min(s.Height, j0 + TileSize);
    const int tileWidth = i1 - i0;
    const int nPixels = tileWidth * (j1 - j0);
    int cursor = 0;
    // Full tiles of a refinement pass step through job.PassCursors.
    const bool listed = job.Pass >= 0 && tileWidth == TileSize && j1 - j0 == TileSize;
    int listPos = 0;

    auto finish = [&](RayTask<Policy>& lane) {
      lane.S.Pol.Finish(lane.Px);
      if (s.FirstHitDistance)
      {
        s.FirstHitDistance[lane.Pixel] = static_cast<float>(lane.S.Pol.FirstHit);
      }
      const RayCounters& rc = lane.S.Rc;
      ts.Steps += lane.S.CellSteps;
      ts.Entries += rc.Entries;
      ts.Hit += rc.Entries > 0 ? 1 : 0;
      ts.Lost += rc.Lost ? 1 : 0;
      ts.Recovered += (rc.Recovered && !rc.Lost) ? 1 : 0;
      ts.StepLimit += rc.StepLimit ? 1 : 0;
      ts.Terminated += (rc.Terminated && job.TerminationEnabled) ? 1 : 0;
    };

    // Gives @a lane the tile's next pixel whose ray enters the mesh; pixels before it that are
    // interpolated, or whose ray misses, are finished on the way. False at the tile's end.
    auto fill = [&](RayTask<Policy>& lane) -> bool {
      for (;;)
      {
        // Serpentine order (paper 2.2): every row starts next to where the previous one ended.
        int row, col;
        if (listed)
        {
          if (listPos == job.PassPixels)
          {
            break;
          }
          const int c = job.PassCursors[listPos++];
          row = c / TileSize;
          col = c % TileSize;
        }
        else
        {
          if (cursor == nPixels)
          {
            break;
          }
          row = cursor / tileWidth;
          col = cursor % tileWidth;
          ++cursor;
        }
        const int j = j0 + row;
        const int i = (row & 1) != 0 ? i1 - 1 - col : i0 + col;
        const std::size_t pixel = static_cast<std::size_t>(j) * s.Width + i;
        float* px = job.RGBA + 4 * pixel;
        if (job.Pass >= 0)
        {
          if (!listed && RefinementPass(i, j) != job.Pass)
          {
            continue;
          }
          float hit;
          if (job.Pass > 0 &&
            InterpolatePixel(job.RGBA, s.FirstHitDistance, s.Width, s.Height, i, j, job.Pass,
              job.RefineTolerance, px, hit))
          {
            if (s.FirstHitDistance)
            {
              s.FirstHitDistance[pixel] = hit;
            }
            ++ts.Interpolated;
            continue;
          }
        }
        px[0] = px[1] = px[2] = px[3] = 0.0f;
        if (s.FirstHitDistance)
        {
          s.FirstHitDistance[pixel] = std::numeric_limits<float>::infinity();
        }
        ++ts.Rays;
        const double x = 2.0 * (i + 0.5) / s.Width - 1.0;
        const double y = 2.0 * (j + 0.5) / s.Height - 1.0;
        double pn[3], pf[3];
        if (!Unproject(s.InverseViewProjection, x, y, -1.0, pn) ||
          !Unproject(s.InverseViewProjection, x, y, 1.0, pf))
        {
          continue;
        }
        double dir[3] = { pf[0] - pn[0], pf[1] - pn[1], pf[2] - pn[2] };
        const double len = std::sqrt(dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]);
        if (!(len > 0.0) || !std::isfinite(len))
        {
          continue;
        }
        RayFrame& ray = lane.Ray;
        double onorm = 0.0;
        for (int k = 0; k < 3; ++k)
        {
          ray.D[k] = dir[k] / len;
          ray.O[k] = pn[k] - m.Origin[k];
          onorm = std::max(onorm, std::fabs(ray.O[k]));
        }
        double tEnd = len;
        if (s.Depth)
        {
          const double z = s.Depth[pixel];
          double pz[3];
          if (z < 1.0 && Unproject(s.InverseViewProjection, x, y, 2.0 * z - 1.0, pz))
          {
            tEnd = std::min(tEnd,
              std::max(0.0,
                (pz[0] - pn[0]) * ray.D[0] + (pz[1] - pn[1]) * ray.D[1] +
                  (pz[2] - pn[2]) * ray.D[2]));
          }
        }
        // Clipping planes (RenderSettings::ClipPlanes): the kept part of the ray is an interval.
        double tStart = 0.0;
        for (std::size_t q = 0; q < job.Clip.size(); q += 4)
        {
          const double* c = &job.Clip[q];
          const double num = c[0] * ray.O[0] + c[1] * ray.O[1] + c[2] * ray.O[2] + c[3];
          const double den = c[0] * ray.D[0] + c[1] * ray.D[1] + c[2] * ray.D[2];
          if (den > 0.0)
          {
            tStart = std::max(tStart, -num / den);
          }
          else if (den < 0.0)
          {
            tEnd = std::min(tEnd, -num / den);
          }
          else if (num < 0.0)
          {
            tEnd = -1.0;
          }
        }
        if (!(tStart < tEnd))
        {
          continue; // clipped away (or hidden): background
        }
        // Tolerances scale with the precision of t (camera distance) and the cell size.
        const double scale = onorm + m.Diagonal + len;
        ray.Tol = 1e-10 * scale;
        ray.BoxTol = 1e-8 * scale;
        ray.Nudge = 1e-7 * m.MeanEdge + 1e-13 * scale;
        lane.S.Pol.Reset();
        if (job.Transformed)
        {
          const double* a = s.MeshToWorld;
          const double w[3] = { a[0] * ray.D[0] + a[1] * ray.D[1] + a[2] * ray.D[2],
            a[3] * ray.D[0] + a[4] * ray.D[1] + a[5] * ray.D[2],
            a[6] * ray.D[0] + a[7] * ray.D[1] + a[8] * ray.D[2] };
          const double lw = std::sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
          const double v[3] = { w[0] / lw, w[1] / lw, w[2] / lw };
          lane.S.Pol.LengthScale = lw;
          lane.Shader.SetView(v);
        }
        else
        {
          lane.Shader.SetView(ray.D);
        }
        lane.S.Rc = RayCounters();
        lane.S.CellSteps = 0;
        lane.TStart = tStart;
        lane.TEnd = tEnd;
        lane.Px = px;
        lane.Pixel = pixel;
        if (TraceBegin(ctx, lane) && TraceNextWalk(ctx, lane, hints))
        {
          return true;
        }
        finish(lane);
      }
      return false;
    };

    // A lane whose walk ended goes on with the ray's next entry, or takes the next pixel.
    bool walking[2];
    auto ended = [&](RayTask<Policy>& lane, WalkEnd e) -> bool {
      if (TraceAfterWalk(ctx, lane, e) && TraceNextWalk(ctx, lane, hints))
      {
        return true;
      }
      finish(lane);
      return fill(lane);
    };
    walking[0] = fill(lanes[0]);
    walking[1] = fill(lanes[1]);
    for (;;)
    {
      if (walking[0] && walking[1])
      {
        WalkEnd e0, e1;
        bool a, b;
        LaneState<Policy> s0 = lanes[0].S, s1 = lanes[1].S;
        do
        {
          a = WalkStep(m, lanes[0], s0, e0);
          b = WalkStep(m, lanes[1], s1, e1);
        } while (a && b);
        lanes[0].S = s0;
        lanes[1].S = s1;
        if (!a)
        {
          walking[0] = ended(lanes[0], e0);
        }
        if (!b)
        {
          walking[1] = ended(lanes[1], e1);
        }
      }
      else if (walking[0] || walking[1])
      {
        const int k = walking[0] ? 0 : 1;
        WalkEnd e;
        LaneState<Policy> sk = lanes[k].S;
        while (WalkStep(m, lanes[k], sk, e))
        {
        }
        lanes[k].S = sk;
        walking[k] = ended(lanes[k], e);
      }
      else
      {
        break;
      }
    }
  }
}

using TileFunction = void (*)(const RenderJob&, std::int64_t, std::int64_t, TileStats*);

template<template<bool> class P>
TileFunction PickShaded(bool shaded)
{
  return shaded ? &RenderTiles<P<true>> : &RenderTiles<P<false>>;
}

} // namespace

// ---------------------------------------------------------------------------------------------
// Empty-space skipping.

namespace
{
/// The gradient opacity factor of cell @a t: PreparedTF::GradientFactor of the magnitude of its
/// gradient in the mesh's coordinates (VTK's image mappers, too, measure gradients in the data's
/// coordinates, whatever the vtkVolume's matrix).
double CellGradientFactor(const PreparedMesh::Impl& m, std::int64_t t, const PreparedTF& tf)
{
  const double* c = m.Cells[t].Coeff;
  return tf.GradientFactor(std::hypot(c[1], c[2], c[3]));
}
} // namespace

struct ActiveRegion::Impl
{
  // What it was built for.
  std::uint64_t Generation = 0;
  BlendMode Blend = BlendMode::Composite;
  std::vector<double> OpacityX;
  std::vector<float> OpacityY;
  bool ClampOpacity = true;
  std::vector<double> IsoValues;
  /// The gradient opacity (TransferFunction).
  std::vector<double> GradientX;
  std::vector<float> GradientY;
  bool ClampGradient = true;
  double GradientScale = 1.0, GradientMax = 0.0;

  bool Active = false;
  std::int64_t Visible = 0;
  std::vector<std::uint8_t> Flags; ///< the mesh's flags, TetSkip on invisible cells
  BoundaryBVH Boundary;            ///< faces of visible cells next to invisible cells or outside
};

ActiveRegion::ActiveRegion() = default;
ActiveRegion::~ActiveRegion() = default;

bool ActiveRegion::IsActive() const
{
  return this->Internal && this->Internal->Active;
}

std::int64_t ActiveRegion::GetNumberOfVisibleTets() const
{
  return this->Internal ? this->Internal->Visible : 0;
}

std::int64_t ActiveRegion::GetNumberOfBoundaryFaces() const
{
  return this->Internal ? this->Internal->Boundary.GetNumberOfTriangles() : 0;
}

std::size_t ActiveRegion::GetMemoryBytes() const
{
  return this->Internal
    ? this->Internal->Flags.capacity() + this->Internal->Boundary.GetMemoryBytes()
    : 0;
}

bool ActiveRegion::Matches(
  const PreparedMesh& mesh, const TransferFunction& tf, const RenderSettings& settings) const
{
  const Impl* r = this->Internal.get();
  const PreparedMesh::Impl* m = mesh.GetImpl();
  if (!r || !m || r->Generation != m->Generation || r->Blend != settings.Blend)
  {
    return false;
  }
  if (settings.Blend == BlendMode::IsoSurface)
  {
    return r->IsoValues == settings.IsoValues;
  }
  return settings.Blend != BlendMode::Composite ||
    (r->OpacityX == tf.OpacityX && r->OpacityY == tf.OpacityY &&
      r->ClampOpacity == tf.ClampOpacity && r->GradientX == tf.GradientOpacityX &&
      r->GradientY == tf.GradientOpacityY &&
      (tf.GradientOpacityX.empty() ||
        (r->ClampGradient == tf.ClampGradientOpacity &&
          r->GradientScale == tf.GradientOpacityScale &&
          r->GradientMax == tf.GradientOpacityMaxMagnitude)));
}

bool ActiveRegion::Build(const PreparedMesh& mesh,
  const TransferFunction& tf,
  const RenderSettings& settings,
  std::string& error)
{
  return ReportExceptions(
    "ActiveRegion",
    error,
    [&] { return this->BuildUnguarded(mesh, tf, settings, error); },
    [&]
    {
      if (this->Internal)
      {
        *this->Internal = Impl(); // frees what was built, allocates nothing
      }
    });
}

bool ActiveRegion::BuildUnguarded(const PreparedMesh& mesh,
  const TransferFunction& tf,
  const RenderSettings& settings,
  std::string& error)
{
  this->Internal.reset(new Impl);
  Impl& r = *this->Internal;
  const PreparedMesh::Impl* m = mesh.GetImpl();
  if (!m || m->NumberOfTets <= 0)
  {
    error = "ActiveRegion: the mesh is empty or was not built";
    return false;
  }
  r.Generation = m->Generation;
  r.Blend = settings.Blend;
  r.OpacityX = tf.OpacityX;
  r.OpacityY = tf.OpacityY;
  r.ClampOpacity = tf.ClampOpacity;
  r.IsoValues = settings.IsoValues;
  r.GradientX = tf.GradientOpacityX;
  r.GradientY = tf.GradientOpacityY;
  r.ClampGradient = tf.ClampGradientOpacity;
  r.GradientScale = tf.GradientOpacityScale;
  r.GradientMax = tf.GradientOpacityMaxMagnitude;
  // Maximum intensity can take its value from any cell; flat cells carry their own crossing
  // rules (CrossFlat) that a region boundary through them would bypass.
  if (settings.Blend == BlendMode::MaximumIntensity || m->NumberOfDegenerate > 0 ||
    m->TetIds.empty())
  {
    return true;
  }
  PreparedTF ptf;
  std::vector<int> prefix;
  std::vector<double> iso;
  if (settings.Blend == BlendMode::Composite)
  {
    if (!ptf.Prepare(tf, error))
    {
      return false;
    }
    prefix = ptf.OpaquePrefix();
  }
  else
  {
    for (double v : settings.IsoValues)
    {
      if (std::isfinite(v))
      {
        iso.push_back(v);
      }
    }
    std::sort(iso.begin(), iso.end());
  }
  const std::int64_t nt = m->NumberOfTets;
  r.Flags = m->Flags;
  std::int64_t visible = 0;
  for (std::int64_t t = 0; t < nt; ++t)
  {
    const double lo = m->Cells[t].Range[0], hi = m->Cells[t].Range[1];
    bool invisible = (m->Flags[t] & TetNoData) != 0;
    if (!invisible)
    {
      // Closed [lo, hi]: an iso value on a vertex keeps the cell (conservative).
      invisible = settings.Blend == BlendMode::Composite
        ? ptf.TransparentOver(lo, hi, prefix) ||
          (ptf.GradientOpacity && !(CellGradientFactor(*m, t, ptf) > 0.0))
        : std::lower_bound(iso.begin(), iso.end(), lo) ==
          std::upper_bound(iso.begin(), iso.end(), hi);
    }
    if (invisible)
    {
      r.Flags[t] |= TetSkip;
    }
    else
    {
      ++visible;
    }
  }
  r.Visible = visible;
  if (visible == nt)
  {
    return true; // nothing to skip: the mesh's own boundary is the region's
  }
  // The region's boundary: faces of visible cells whose neighbour is invisible or missing,
  // oriented outward from the visible cell (its plane, the number the walk computes), with the
  // same vertex order and positions as the mesh's own boundary triangles so that shared edges
  // stay watertight.
  std::vector<BoundaryTriangle> tris;
  for (std::int64_t t = 0; t < nt; ++t)
  {
    if (r.Flags[t] & TetSkip)
    {
      continue;
    }
    for (int f = 0; f < 4; ++f)
    {
      const std::int32_t nb = m->Cells[t].Neighbor[f];
      if (nb >= 0 && !(r.Flags[nb >> 2] & TetSkip))
      {
        continue;
      }
      BoundaryTriangle tri;
      int n = 0;
      for (int v = 0; v < 4; ++v)
      {
        if (v != f)
        {
          tri.Ids[n++] = m->TetIds[4 * t + v];
        }
      }
      std::sort(tri.Ids, tri.Ids + 3);
      for (int v = 0; v < 3; ++v)
      {
        for (int k = 0; k < 3; ++k)
        {
          tri.P[3 * v + k] = m->LocalPoints[3 * tri.Ids[v] + k];
        }
      }
      tri.Owner = static_cast<std::int32_t>(4 * t + f);
      tris.push_back(tri);
    }
  }
  r.Boundary.Build(std::move(tris), m->Diagonal);
  r.Active = true;
  return true;
}

namespace
{
bool RenderImageUnguarded(const PreparedMesh& mesh,
  const TransferFunction& tf,
  const RenderSettings& settings,
  float* rgba,
  RenderStats& stats,
  std::string& error)
{
  const auto start = std::chrono::steady_clock::now();
  stats = RenderStats();
  const Impl* m = mesh.GetImpl();
  if (!m || m->NumberOfTets <= 0)
  {
    error = "RenderImage: the mesh is empty or was not built";
    return false;
  }
  if (settings.Width <= 0 || settings.Height <= 0 ||
    static_cast<std::int64_t>(settings.Width) * settings.Height > (std::int64_t(1) << 28))
  {
    error = "RenderImage: the image size must be positive (and at most 2^28 pixels)";
    return false;
  }
  if (!rgba)
  {
    error = "RenderImage: no output buffer";
    return false;
  }
  for (double v : settings.InverseViewProjection)
  {
    if (!std::isfinite(v))
    {
      error = "RenderImage: non-finite InverseViewProjection";
      return false;
    }
  }
  if (settings.ClipPlanes.size() % 4 != 0)
  {
    error = "RenderImage: ClipPlanes must hold 4 values (a, b, c, d) per plane";
    return false;
  }
  for (std::size_t p = 0; p < settings.ClipPlanes.size(); p += 4)
  {
    const double* q = &settings.ClipPlanes[p];
    const double n = std::hypot(q[0], q[1], q[2]); // no overflow or underflow of the squares
    if (!std::isfinite(q[3]) || !(n > 0.0) || !std::isfinite(n))
    {
      error = "RenderImage: a clipping plane has a zero normal or a non-finite value";
      return false;
    }
  }
  if (!(settings.ImageRefinementTolerance >= 0.0) ||
    !std::isfinite(settings.ImageRefinementTolerance))
  {
    error = "RenderImage: ImageRefinementTolerance must be a finite value >= 0";
    return false;
  }
  if (std::isnan(settings.EarlyRayTerminationThreshold))
  {
    error = "RenderImage: EarlyRayTerminationThreshold is NaN";
    return false;
  }
  PreparedTF ptf;
  if (!ptf.Prepare(tf, error))
  {
    return false;
  }

  const ActiveRegion::Impl* skip = nullptr;
  if (settings.Skip && settings.Skip->IsActive() && settings.Skip->Matches(mesh, tf, settings))
  {
    skip = settings.Skip->GetImpl();
  }
  stats.SkippedEmptySpace = skip != nullptr;

  RenderJob job;
  job.M = m;
  job.Flags = skip ? skip->Flags.data() : m->Flags.data();
  job.BoxDomain = skip ? false : m->BoxDomain;
  job.Boundary = skip ? &skip->Boundary : &m->Boundary;
  job.TF = &ptf;
  job.S = &settings;
  job.RGBA = rgba;
  job.TilesX = (settings.Width + TileSize - 1) / TileSize;
  const int tilesY = (settings.Height + TileSize - 1) / TileSize;
  job.TerminationEnabled = settings.EarlyRayTerminationThreshold < 1.0;
  // Without early termination a ray still stops once its remaining transmittance is below
  // 1e-12: nothing behind can change the image by more than that.
  job.StopTransmittance = std::max(NegligibleTransmittance,
    job.TerminationEnabled ? 1.0 - std::max(0.0, settings.EarlyRayTerminationThreshold) : 0.0);

  const Shading& sh = settings.Shade;
  for (double v : { sh.Ambient, sh.Diffuse, sh.Specular, sh.SpecularPower })
  {
    if (!std::isfinite(v))
    {
      error = "RenderImage: non-finite shading parameter";
      return false;
    }
  }
  for (std::size_t l = 0; l < sh.Lights.size() && l < static_cast<std::size_t>(MaxLights); ++l)
  {
    const Light& light = sh.Lights[l];
    const double len = std::sqrt(light.Direction[0] * light.Direction[0] +
      light.Direction[1] * light.Direction[1] + light.Direction[2] * light.Direction[2]);
    if (!(len > 0.0) || !std::isfinite(len))
    {
      error = "RenderImage: a light has a zero or non-finite direction";
      return false;
    }
    for (int k = 0; k < 3; ++k)
    {
      job.LightDir.push_back(light.Direction[k] / len);
      job.LightColor.push_back(light.Color[k]);
    }
  }

  // Clipping planes in the rays' frame (relative to the mesh's origin), normals scaled to unit
  // length (the plane parameters along a ray then have the precision of its t).
  for (std::size_t p = 0; p < settings.ClipPlanes.size(); p += 4)
  {
    const double* q = &settings.ClipPlanes[p];
    const double n = std::hypot(q[0], q[1], q[2]);
    const double a = q[0] / n, b = q[1] / n, c = q[2] / n;
    job.Clip.insert(job.Clip.end(),
      { a, b, c, q[3] / n + a * m->Origin[0] + b * m->Origin[1] + c * m->Origin[2] });
  }

  // The mesh's coordinates may be scaled or sheared against the world's (a vtkVolume matrix).
  const double* a = settings.MeshToWorld;
  static const double identity[9] = { 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0 };
  job.Transformed = !std::equal(a, a + 9, identity);
  if (job.Transformed)
  {
    // Inverse transpose from the cofactors: N[r][c] = cofactor(r, c) / det.
    double cof[9];
    for (int r = 0; r < 3; ++r)
    {
      for (int c = 0; c < 3; ++c)
      {
        const int r1 = (r + 1) % 3, r2 = (r + 2) % 3, c1 = (c + 1) % 3, c2 = (c + 2) % 3;
        cof[3 * r + c] = a[3 * r1 + c1] * a[3 * r2 + c2] - a[3 * r1 + c2] * a[3 * r2 + c1];
      }
    }
    const double det = a[0] * cof[0] + a[1] * cof[1] + a[2] * cof[2];
    double amax = 0.0;
    for (int k = 0; k < 9; ++k)
    {
      amax = std::max(amax, std::fabs(a[k]));
    }
    if (!std::isfinite(det) || !std::isfinite(amax) ||
      !(std::fabs(det) > 1e-12 * amax * amax * amax))
    {
      error = "RenderImage: MeshToWorld is singular or not finite";
      return false;
    }
    for (int k = 0; k < 9; ++k)
    {
      job.NormalMatrix[k] = cof[k] / det;
    }
  }

  // Gradient opacity: one factor per cell from its constant gradient (recomputed per frame: a
  // few milliseconds for 200k cells on two threads).
  std::vector<float> gamma;
  if (ptf.GradientOpacity && settings.Blend == BlendMode::Composite)
  {
    gamma.resize(static_cast<std::size_t>(m->NumberOfTets));
    auto fill = [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        gamma[t] = static_cast<float>(CellGradientFactor(*m, t, ptf));
      }
    };
    if (settings.For)
    {
      settings.For(m->NumberOfTets, 4096, fill);
    }
    else
    {
      fill(0, m->NumberOfTets);
    }
    job.Gamma = gamma.data();
  }

  TileFunction fn = nullptr;
  if (settings.Blend == BlendMode::MaximumIntensity)
  {
    fn = &RenderTiles<MaximumPolicy>;
  }
  else if (settings.Blend == BlendMode::IsoSurface)
  {
    if (m->CellData)
    {
      error = "RenderImage: iso-surfaces need point scalars; the mesh has cell scalars "
              "(constant in every cell)";
      return false;
    }
    if (!settings.IsoOpacities.empty() && settings.IsoOpacities.size() != settings.IsoValues.size())
    {
      error = "RenderImage: IsoOpacities must be empty or have one value per iso value";
      return false;
    }
    std::vector<std::pair<double, double>> iso;
    for (std::size_t k = 0; k < settings.IsoValues.size(); ++k)
    {
      const double op = settings.IsoOpacities.empty() ? 1.0 : settings.IsoOpacities[k];
      if (!std::isfinite(settings.IsoValues[k]) || !std::isfinite(op))
      {
        error = "RenderImage: non-finite iso value or opacity";
        return false;
      }
      iso.emplace_back(settings.IsoValues[k], std::min(1.0, std::max(0.0, op)));
    }
    std::sort(iso.begin(), iso.end());
    iso.erase(std::unique(iso.begin(),
                iso.end(),
                [](const std::pair<double, double>& a, const std::pair<double, double>& b)
                { return a.first == b.first; }),
      iso.end());
    for (const auto& v : iso)
    {
      double a, c[3];
      ptf.Eval(v.first, a, c);
      job.IsoValues.push_back(v.first);
      job.IsoOpacity.push_back(v.second);
      job.IsoColors.insert(job.IsoColors.end(), c, c + 3);
    }
    fn = &RenderTiles<IsoPolicy>;
  }
  else
  {
    const bool shaded = sh.Enabled;
    if (shaded && m->CellData && m->GradientCoeffs.empty())
    {
      // Constant cells have no gradient of their own: without the vertex-mean gradients every
      // normal would face the viewer, i.e. no shading at all.
      error = "RenderImage: shading cell scalars needs the mesh's gradients (PreparedMesh::Build "
              "with needGradients)";
      return false;
    }
    switch (settings.Integration)
    {
      case IntegrationMode::Trapezoid:
        fn = PickShaded<TrapezoidPolicy>(shaded);
        break;
      case IntegrationMode::Reference:
        fn = PickShaded<ReferencePolicy>(shaded);
        break;
      default:
        fn = PickShaded<StiffPolicy>(shaded);
        break;
    }
  }

  const std::int64_t nTiles = static_cast<std::int64_t>(job.TilesX) * tilesY;
  std::vector<TileStats> tileStats(nTiles);
  auto body = [&](std::int64_t b, std::int64_t e) { fn(job, b, e, tileStats.data()); };
  // Adaptive image refinement: three passes over all tiles, each reading only the pixels of the
  // passes before it, so the image does not depend on how tiles are spread over threads.
  const bool refine = settings.ImageRefinementTolerance > 0.0;
  const float tolerance = static_cast<float>(settings.ImageRefinementTolerance);
  for (int pass = refine ? 0 : -1; pass < (refine ? RefinementLevels + 1 : 0); ++pass)
  {
    job.SetPass(pass);
    job.RefineTolerance = tolerance * (pass < RefinementLevels ? CoarseToleranceFactor : 1.0f);
    if (settings.For)
    {
      settings.For(nTiles, 1, body);
    }
    else
    {
      body(0, nTiles);
    }
  }
  for (const TileStats& ts : tileStats)
  {
    stats.Rays += ts.Rays;
    stats.RaysHit += ts.Hit;
    stats.CellSteps += ts.Steps;
    stats.Entries += ts.Entries;
    stats.LostRays += ts.Lost;
    stats.RecoveredRays += ts.Recovered;
    stats.TerminatedRays += ts.Terminated;
    stats.StepLimitRays += ts.StepLimit;
    stats.InterpolatedPixels += ts.Interpolated;
  }
  stats.Seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return true;
}
} // namespace

bool RenderImage(const PreparedMesh& mesh,
  const TransferFunction& tf,
  const RenderSettings& settings,
  float* rgba,
  RenderStats& stats,
  std::string& error)
{
  return ReportExceptions("RenderImage",
    error,
    [&] { return RenderImageUnguarded(mesh, tf, settings, rgba, stats, error); });
}

} // namespace tetracast
