// SPDX-License-Identifier: BSD-3-Clause
#include "EdgeCollapse.h"

#include "L2Fit.h"
#include "SimdKernels.h"
#include "TetraBisection.h"
#include "VertexRelocation.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <utility>

namespace tetracast
{
namespace detail
{
namespace
{
/// Barycentric coordinates of index-space point (x, y, z) in the cell with map R; returns the
/// smallest.
inline double Lambdas(const double* R, double x, double y, double z, double l[4])
{
  const double qx = x - R[9], qy = y - R[10], qz = z - R[11];
  l[1] = R[0] * qx + R[1] * qy + R[2] * qz;
  l[2] = R[3] * qx + R[4] * qy + R[5] * qz;
  l[3] = R[6] * qx + R[7] * qy + R[8] * qz;
  l[0] = 1.0 - l[1] - l[2] - l[3];
  return std::min(std::min(l[0], l[1]), std::min(l[2], l[3]));
}

/// One cell's voxels decoded, with their coordinates in a cell and their residuals against its
/// values (CellPass): the new cells' test of the voxels of their old cells.
struct CellPassOut
{
  std::vector<double> X, Y, Z, F;      ///< index-space position and value
  std::vector<double> L[4];            ///< barycentric coordinates in the cell
  std::vector<double> Res;             ///< interpolant - value, where Inside
  std::vector<unsigned char> Inside;   ///< smallest coordinate >= -1e-9 (never for NaN)
  void Resize(std::size_t n)
  {
    const std::size_t m = (n + 3) & ~static_cast<std::size_t>(3);
    for (auto* v : { &this->X, &this->Y, &this->Z, &this->F, &this->L[0], &this->L[1],
           &this->L[2], &this->L[3], &this->Res })
    {
      if (v->size() < m)
      {
        v->resize(m);
      }
    }
    if (this->Inside.size() < m)
    {
      this->Inside.resize(m);
    }
  }
};

/// The n voxels at pos[j * step], val[j * step] (step 1: the voxel set's arrays, 2: Samples)
/// decoded into @a out and, with a map R (else only decoded), their coordinates in that cell,
/// as Lambdas() computes them, and residuals l . uu - f, as the evaluation does.
void CellPassGeneric(const VoxelSet& vox, const std::uint32_t* pos, const float* val,
  std::size_t step, std::size_t n, const double* R, const double* uu, CellPassOut& out)
{
  for (std::size_t j = 0; j < n; ++j)
  {
    int ix, iy, iz;
    vox.Decode(pos[j * step], ix, iy, iz);
    const double x = ix, y = iy, z = iz, f = val[j * step];
    out.X[j] = x;
    out.Y[j] = y;
    out.Z[j] = z;
    out.F[j] = f;
    if (!R)
    {
      continue;
    }
    double l[4];
    out.Inside[j] = Lambdas(R, x, y, z, l) >= -1e-9 ? 1 : 0;
    for (int i = 0; i < 4; ++i)
    {
      out.L[i][j] = l[i];
    }
    out.Res[j] = l[0] * uu[0] + l[1] * uu[1] + l[2] * uu[2] + l[3] * uu[3] - f;
  }
}

#if defined(TETRACAST_HAVE_AVX2_KERNEL)
/// CellPassGeneric four voxels at a time (the same operations in the same order: the same
/// values).
__attribute__((target("avx2"))) void CellPassAVX2(const VoxelSet& vox, const std::uint32_t* pos,
  const float* val, std::size_t step, std::size_t n, const double* R, const double* uu,
  CellPassOut& out)
{
  const __m128i mx = _mm_set1_epi32(static_cast<int>(vox.MaskX));
  const __m128i my = _mm_set1_epi32(static_cast<int>(vox.MaskY));
  const __m128i sy = _mm_cvtsi32_si128(static_cast<int>(vox.ShiftY));
  const __m128i sz = _mm_cvtsi32_si128(static_cast<int>(vox.ShiftZ));
  const double zero[12] = {};
  const double zu[4] = {};
  const CellMap4 map(R ? R : zero, R ? uu : zu);
  const __m256d floor = _mm256_set1_pd(-1e-9);
  for (std::size_t j = 0; j < n; j += 4)
  {
    // The last group's missing voxels repeat its last one (computed, not used).
    alignas(16) std::uint32_t p4[4];
    alignas(16) float f4[4];
    for (std::size_t b = 0; b < 4; ++b)
    {
      const std::size_t q = std::min(j + b, n - 1) * step;
      p4[b] = pos[q];
      f4[b] = val[q];
    }
    const __m128i p = _mm_load_si128(reinterpret_cast<const __m128i*>(p4));
    const __m256d x = _mm256_cvtepi32_pd(_mm_and_si128(p, mx));
    const __m256d y = _mm256_cvtepi32_pd(_mm_and_si128(_mm_srl_epi32(p, sy), my));
    const __m256d z = _mm256_cvtepi32_pd(_mm_srl_epi32(p, sz));
    const __m256d f = _mm256_cvtps_pd(_mm_load_ps(f4));
    _mm256_storeu_pd(out.X.data() + j, x);
    _mm256_storeu_pd(out.Y.data() + j, y);
    _mm256_storeu_pd(out.Z.data() + j, z);
    _mm256_storeu_pd(out.F.data() + j, f);
    if (!R)
    {
      continue;
    }
    __m256d l[4];
    map.Lambdas(x, y, z, l);
    // std::min(a, b) is (b < a ? b : a), i.e. _mm256_min_pd(b, a).
    const __m256d m = _mm256_min_pd(_mm256_min_pd(l[3], l[2]), _mm256_min_pd(l[1], l[0]));
    for (int i = 0; i < 4; ++i)
    {
      _mm256_storeu_pd(out.L[i].data() + j, l[i]);
    }
    _mm256_storeu_pd(out.Res.data() + j, _mm256_sub_pd(map.Value(l), f));
    const int in = _mm256_movemask_pd(_mm256_cmp_pd(m, floor, _CMP_GE_OQ));
    for (int b = 0; b < 4; ++b)
    {
      out.Inside[j + b] = static_cast<unsigned char>((in >> b) & 1);
    }
  }
}

/// Lambdas() of point (x, y, z) in n cells at once: their maps transposed (entry i of cell c at
/// RT[i * stride + c], n rounded up to 4 lanes), the smallest coordinate of each into m. Same
/// operations in the same order as Lambdas() (no FMA: -ffp-contract=off), so the same values.
/// Returns the first cell, in order, that holds the point (smallest coordinate >= -1e-9) among
/// those whose bit is set in live (4 bits per group of lanes), n if none; from that cell on, m
/// is not written.
__attribute__((target("avx2"))) std::size_t SmallestLambdasAVX2(const double* RT,
  std::size_t stride, std::size_t n, double x, double y, double z, const unsigned char* live,
  double* m)
{
  const __m256d px = _mm256_set1_pd(x), py = _mm256_set1_pd(y), pz = _mm256_set1_pd(z);
  const __m256d one = _mm256_set1_pd(1.0);
  const __m256d floor = _mm256_set1_pd(-1e-9);
  for (std::size_t c = 0; c < n; c += 4)
  {
    const double* r = RT + c;
    const __m256d qx = _mm256_sub_pd(px, _mm256_loadu_pd(r + 9 * stride));
    const __m256d qy = _mm256_sub_pd(py, _mm256_loadu_pd(r + 10 * stride));
    const __m256d qz = _mm256_sub_pd(pz, _mm256_loadu_pd(r + 11 * stride));
    __m256d l[4];
    for (int i = 1; i < 4; ++i)
    {
      const double* ri = r + 3 * (i - 1) * stride;
      l[i] = _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(_mm256_loadu_pd(ri), qx),
                             _mm256_mul_pd(_mm256_loadu_pd(ri + stride), qy)),
        _mm256_mul_pd(_mm256_loadu_pd(ri + 2 * stride), qz));
    }
    l[0] = _mm256_sub_pd(_mm256_sub_pd(_mm256_sub_pd(one, l[1]), l[2]), l[3]);
    const __m256d mc = _mm256_min_pd(_mm256_min_pd(l[3], l[2]), _mm256_min_pd(l[1], l[0]));
    const int in = _mm256_movemask_pd(_mm256_cmp_pd(mc, floor, _CMP_GE_OQ)) & live[c / 4];
    if (in != 0)
    {
      return c + static_cast<std::size_t>(__builtin_ctz(static_cast<unsigned>(in)));
    }
    _mm256_storeu_pd(m + c, mc);
  }
  return n;
}
#endif

/// One sampled voxel of a cell (see Context::Samples).
struct Sample
{
  std::uint32_t Pos; ///< as VoxelSet::Pos
  float Val;         ///< as VoxelSet::Val
};

static_assert(sizeof(Sample) == 2 * sizeof(std::uint32_t), "CellPass reads Samples with step 2");

/// Per-thread work space of one evaluation.
struct Scratch
{
  std::vector<char> Alive;
  std::vector<double> R, UU;
  std::vector<double> RT, M; ///< R transposed (SmallestLambdasAVX2), its smallest coordinates
  std::vector<unsigned char> Live; ///< SmallestLambdasAVX2's cells to search, 4 bits per group
  CellPassOut Pass;
  std::vector<std::pair<double, std::int32_t>> Link;
};

struct Context
{
  const LeafMesh& Mesh;
  const VoxelSet& Vox;
  const std::vector<double>& U;
  const CollapseControl& Ctl;
  const std::vector<double>& FloorQ;
  const std::vector<double>& FloorS;
  std::vector<std::int64_t> VtStart;
  std::vector<std::int32_t> VtList; ///< cells of each vertex, in cell order
  std::vector<double> Sign;         ///< orientation of each cell
  std::vector<double> SampledSSE;   ///< SSE of each cell's sampled voxels (weighted)
  /// The sampled voxels of every cell (every Stride(t)-th of its range) gathered in cell order:
  /// cell t's are Samples[SampleBegin[t] .. SampleBegin[t + 1]), of weight SampleWeight[t]. The
  /// evaluations read them 10-20 times per round (each cell lies in the stars of its four
  /// vertices, each star is tried with up to EdgesPerVertex edges); gathered, a cell's samples
  /// take one or two cache lines instead of two per sample spread over the voxel set.
  std::vector<Sample, NoInitAllocator<Sample>>* Samples = nullptr;
  std::vector<std::uint32_t> SampleBegin;
  std::vector<float> SampleWeight;
  const SystemArray* Em = nullptr;  ///< element systems: the cells' exact SSE
  const SystemArray* Eb = nullptr;
  const SystemArray* Ec = nullptr;

  Context(const LeafMesh& m,
    const VoxelSet& v,
    const std::vector<double>& u,
    const CollapseControl& c,
    const std::vector<double>& fq,
    const std::vector<double>& fs)
    : Mesh(m)
    , Vox(v)
    , U(u)
    , Ctl(c)
    , FloorQ(fq)
    , FloorS(fs)
  {
  }

  const double* X(std::int32_t v) const { return &this->Mesh.X[3 * static_cast<std::size_t>(v)]; }

  /// Requests what the evaluations of vertex v read per cell of its star (hints only: the
  /// evaluation of the vertex before it overlaps their loads).
  TETRACAST_KEEP_HINTS void PrefetchStar(std::int32_t v) const
  {
    for (std::int64_t q = this->VtStart[v]; q < this->VtStart[v + 1]; ++q)
    {
      const std::int32_t t = this->VtList[q];
      __builtin_prefetch(&this->Mesh.Tets[4 * static_cast<std::size_t>(t)]);
      __builtin_prefetch(&this->Sign[t]);
      __builtin_prefetch(&this->SampleBegin[t]);
      __builtin_prefetch(&this->SampledSSE[t]);
      __builtin_prefetch(&this->FloorQ[t]);
      __builtin_prefetch(&this->FloorS[t]);
      __builtin_prefetch(this->Samples->data() + this->SampleBegin[t]);
    }
  }

  /// The costs are sums over every Stride(t)-th voxel of cell t (weighted by the stride): about
  /// SamplesPerCell voxels per cell whatever its size.
  std::uint32_t Stride(std::int32_t t) const
  {
    const std::uint32_t cnt = this->Mesh.End[t] - this->Mesh.Begin[t];
    return std::max<std::uint32_t>(1, cnt / static_cast<std::uint32_t>(std::max(1, this->Ctl.SamplesPerCell)));
  }

  /// Collapse of v into w: false if not allowed; else the SSE increase of v's star with the
  /// values fixed and the number of cells removed. With @a owner, the new cell of every voxel
  /// of the star is written there, in the star's order (its cells in order, each cell's voxels
  /// ascending).
  bool Evaluate(std::int32_t v,
    std::int32_t w,
    Scratch& s,
    double& cost,
    int& removed,
    std::int32_t* owner,
    double bound = std::numeric_limits<double>::infinity()) const
  {
    const std::int64_t b = this->VtStart[v], e = this->VtStart[v + 1];
    const std::size_t n = static_cast<std::size_t>(e - b);
    s.Alive.assign(n, 0);
    s.R.resize(12 * n);
    s.UU.resize(4 * n);
    removed = 0;
    std::size_t alive = 0;
    // Orientation of every new cell first (cheap, and what most candidates fail), then their
    // quality, then their maps.
    for (std::size_t k = 0; k < n; ++k)
    {
      const std::int32_t t = this->VtList[b + k];
      const std::int32_t* tv = &this->Mesh.Tets[4 * static_cast<std::size_t>(t)];
      if (tv[0] == w || tv[1] == w || tv[2] == w || tv[3] == w)
      {
        ++removed;
        continue;
      }
      const double* P[4];
      for (int i = 0; i < 4; ++i)
      {
        P[i] = this->X(tv[i] == v ? w : tv[i]);
      }
      if (!(SignedVolume6(P) * this->Sign[t] > 0.0))
      {
        return false;
      }
      s.Alive[k] = 1;
      ++alive;
    }
    if (removed == 0 || alive == 0)
    {
      return false;
    }
    for (std::size_t k = 0; k < n; ++k)
    {
      if (!s.Alive[k])
      {
        continue;
      }
      const std::int32_t t = this->VtList[b + k];
      const std::int32_t* tv = &this->Mesh.Tets[4 * static_cast<std::size_t>(t)];
      double W[4][3];
      for (int i = 0; i < 4; ++i)
      {
        const double* x = this->X(tv[i] == v ? w : tv[i]);
        for (int a = 0; a < 3; ++a)
        {
          W[i][a] = x[a] * this->Ctl.Spacing[a];
        }
      }
      if (!QualityAtLeast(W, this->FloorQ[t], this->FloorS[t]))
      {
        return false;
      }
    }
    for (std::size_t k = 0; k < n; ++k)
    {
      if (!s.Alive[k])
      {
        continue;
      }
      const std::int32_t* tv =
        &this->Mesh.Tets[4 * static_cast<std::size_t>(this->VtList[b + k])];
      const double* P[4];
      for (int i = 0; i < 4; ++i)
      {
        const std::int32_t id = tv[i] == v ? w : tv[i];
        P[i] = this->X(id);
        s.UU[4 * k + i] = this->U[static_cast<std::size_t>(id)];
      }
      if (!BarycentricMap(P, &s.R[12 * k]))
      {
        return false;
      }
    }
    // For the voxels that leave their cell, the new cells' maps transposed for a vectorized
    // search (dead and padding lanes zero, skipped by the search anyway).
    const std::size_t lanes = (n + 3) & ~static_cast<std::size_t>(3);
#if defined(TETRACAST_HAVE_AVX2_KERNEL)
    const bool vectorSearch = UsesAVX2(ActiveSimdKernel());
#else
    const bool vectorSearch = false;
#endif
    if (vectorSearch)
    {
      s.RT.assign(12 * lanes, 0.0);
      s.M.resize(lanes);
      s.Live.assign(lanes / 4, 0);
      for (std::size_t k = 0; k < n; ++k)
      {
        if (s.Alive[k])
        {
          s.Live[k / 4] |= static_cast<unsigned char>(1 << (k % 4));
          for (int i = 0; i < 12; ++i)
          {
            s.RT[i * lanes + k] = s.R[12 * k + i];
          }
        }
      }
    }
    // The SSE before, over the same voxels as after: the sampled ones, or with @a owner every
    // voxel (from the element systems).
    double sse = 0.0, old = 0.0;
    for (std::size_t k = 0; k < n; ++k)
    {
      const std::int32_t t = this->VtList[b + k];
      if (owner)
      {
        const std::size_t st = static_cast<std::size_t>(t);
        double ut[4];
        for (int i = 0; i < 4; ++i)
        {
          ut[i] = this->U[static_cast<std::size_t>(this->Mesh.Tets[4 * st + i])];
        }
        old += CellSSE(&(*this->Em)[10 * st], &(*this->Eb)[4 * st], (*this->Ec)[st], ut);
      }
      else
      {
        old += this->SampledSSE[t];
      }
    }
    // The new SSE only grows voxel by voxel: past old + bound * removed the cost per removed
    // cell exceeds the bound.
    const double limit = old + bound * removed;
    std::size_t last = n; // the new cell of the last voxel that left its cell
    // The new cell that holds a voxel that left its cell (the star's union is unchanged), or
    // the one it lies deepest in (round-off on a face); n if none (not finite). Consecutive
    // voxels of a cell mostly land in the same new cell: the last one's is tried first. With
    // the vectorized search the other cells are then tested in one call, which stops at the
    // first that holds the voxel (the same values as Lambdas(), so the same choice), and only
    // when none does are their smallest coordinates compared; the chosen cell's coordinates
    // are recomputed after it.
    auto search = [&](double x, double y, double z, double l[4]) -> std::size_t
    {
      double best = -std::numeric_limits<double>::infinity();
      double lbest[4] = { 0.0, 0.0, 0.0, 0.0 };
      std::size_t cbest = n;
      // Whether new cell c holds the voxel (its coordinates then in l); else c is kept if the
      // voxel lies deeper in it than in the cells tried before.
      auto holds = [&](std::size_t c)
      {
        double lc[4];
        const double m = Lambdas(&s.R[12 * c], x, y, z, lc);
        if (m >= -1e-9)
        {
          std::copy(lc, lc + 4, l);
          return true;
        }
        if (m > best)
        {
          best = m;
          cbest = c;
          std::copy(lc, lc + 4, lbest);
        }
        return false;
      };
      if (last < n && s.Alive[last] && holds(last))
      {
        return last;
      }
#if defined(TETRACAST_HAVE_AVX2_KERNEL)
      if (vectorSearch)
      {
        if (last < n)
        {
          s.Live[last / 4] &= static_cast<unsigned char>(~(1 << (last % 4)));
        }
        const std::size_t c =
          SmallestLambdasAVX2(s.RT.data(), lanes, lanes, x, y, z, s.Live.data(), s.M.data());
        if (last < n && s.Alive[last])
        {
          s.Live[last / 4] |= static_cast<unsigned char>(1 << (last % 4));
        }
        if (c < n)
        {
          last = c;
          Lambdas(&s.R[12 * c], x, y, z, l);
          return c;
        }
        for (std::size_t k = 0; k < n; ++k)
        {
          if (s.Alive[k] && k != last && s.M[k] > best)
          {
            best = s.M[k];
            cbest = k;
          }
        }
        if (cbest < n)
        {
          Lambdas(&s.R[12 * cbest], x, y, z, l);
        }
        return cbest;
      }
#endif
      for (std::size_t c = 0; c < n; ++c)
      {
        if (s.Alive[c] && c != last && holds(c))
        {
          last = c;
          return c;
        }
      }
      std::copy(lbest, lbest + 4, l);
      return cbest;
    };
    const Sample* samples = this->Samples->data();
    std::size_t o = 0; // next entry of owner
    CellPassOut& pass = s.Pass;
    for (std::size_t k = 0; k < n; ++k)
    {
      const std::int32_t t = this->VtList[b + k];
      // With @a owner every voxel of the cell, else its gathered samples: decoded, and tested
      // against the cell's new shape (if it has one) in one pass.
      const std::uint32_t qb = owner ? this->Mesh.Begin[t] : this->SampleBegin[t];
      const std::uint32_t qe = owner ? this->Mesh.End[t] : this->SampleBegin[t + 1];
      const double weight = owner ? 1.0 : this->SampleWeight[t];
      const std::size_t cnt = qe - qb;
      const std::uint32_t* pos = owner ? &this->Vox.Pos[qb] : &samples[qb].Pos;
      const float* val = owner ? &this->Vox.Val[qb] : &samples[qb].Val;
      const std::size_t step = owner ? 1 : sizeof(Sample) / sizeof(std::uint32_t);
      const double* R = s.Alive[k] ? &s.R[12 * k] : nullptr;
      pass.Resize(cnt);
#if defined(TETRACAST_HAVE_AVX2_KERNEL)
      if (vectorSearch)
      {
        CellPassAVX2(this->Vox, pos, val, step, cnt, R, &s.UU[4 * k], pass);
      }
      else
#endif
      {
        CellPassGeneric(this->Vox, pos, val, step, cnt, R, &s.UU[4 * k], pass);
      }
      for (std::size_t j = 0; j < cnt; ++j)
      {
        std::size_t kb = k;
        double r;
        if (R && pass.Inside[j])
        {
          r = pass.Res[j];
        }
        else
        {
          double l[4];
          kb = search(pass.X[j], pass.Y[j], pass.Z[j], l);
          if (kb >= n)
          {
            return false; // no coordinates to compare (not finite): not allowed
          }
          const double* uu = &s.UU[4 * kb];
          r = l[0] * uu[0] + l[1] * uu[1] + l[2] * uu[2] + l[3] * uu[3] - pass.F[j];
        }
        sse += weight * r * r;
        if (owner)
        {
          owner[o++] = this->VtList[b + kb];
        }
      }
      if (!(sse <= limit))
      {
        return false; // past the bound (or not finite)
      }
    }
    cost = sse - old;
    return true;
  }
};
} // namespace

CollapseStats CollapseEdges(LeafMesh& mesh,
  VoxelSet& vox,
  std::vector<double>& u,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec,
  const CollapseControl& ctl,
  const ParallelFor& pf)
{
  CollapseStats st;
  std::int64_t nt = mesh.NumberOfTets();
  std::vector<double>& floorQ = st.MeanRatioFloor;
  std::vector<double>& floorS = st.SineFloor;
  floorQ.resize(nt);
  floorS.resize(nt);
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
        double q, s;
        WorldQuality(P, ctl.Spacing, q, s);
        floorQ[t] = ctl.QualityFraction * q;
        floorS[t] = ctl.QualityFraction * s;
      }
    });
  // Every voxel must belong to exactly one cell's range (as the bisection, the flips and the
  // relocation leave them); otherwise the regrouping below would lose voxels.
  std::size_t covered = 0;
  for (std::int64_t t = 0; t < nt; ++t)
  {
    covered += mesh.End[t] - mesh.Begin[t];
  }
  const bool systems = SystemsMatch(mesh, nt, em, eb, ec) && mesh.Mom.empty();
  if (!ctl.Refit || covered != vox.Pos.size() || !systems ||
    u.size() != mesh.X.size() / 3)
  {
    return st;
  }

  double threshold = 0.0; // the highest cost per removed cell accepted in the last round
  bool final = false;      // take all the cells still to remove, without the bound
  std::vector<std::int32_t, NoInitAllocator<std::int32_t>> owner;
  std::vector<std::uint32_t, NoInitAllocator<std::uint32_t>> cursor;
  decltype(vox.Pos) starPos; // the accepted stars' voxels while they are regrouped
  decltype(vox.Val) starVal;
  std::vector<Sample, NoInitAllocator<Sample>> samples; // Context::Samples, reused by the rounds
  // MaxRounds rounds, the last one final; more final rounds while one still removes cells
  // (the disjoint stars of one round cover about a fifth of the cells: removing half of them,
  // CoarseningFraction 1, takes 7-8 rounds), at most 2 MaxRounds more.
  const int maxRounds = std::max(1, ctl.MaxRounds);
  for (int round = 0; round < 3 * maxRounds; ++round)
  {
    nt = mesh.NumberOfTets();
    const std::int64_t counted =
      CountedCells(mesh, u, ctl.OmitEmpty, ctl.KeepLo, ctl.KeepHi).Cells;
    if (counted <= ctl.TargetCells)
    {
      break;
    }
    if (ctl.Mon)
    {
      if (ctl.Mon->Aborted())
      {
        st.Aborted = true;
        return st;
      }
      ctl.Mon->Progress(ctl.Progress0 +
        (ctl.Progress1 - ctl.Progress0) * std::min(1.0, round / static_cast<double>(maxRounds)));
    }
    const std::int64_t nv = static_cast<std::int64_t>(mesh.X.size() / 3);
    Context cx(mesh, vox, u, ctl, floorQ, floorS);
    cx.Em = &em;
    cx.Eb = &eb;
    cx.Ec = &ec;

    // Vertex -> cells, in cell order; orientations; the cells' SSE.
    VertexCorners(mesh.Tets, nv, cx.VtStart, cx.VtList);
    for (std::int32_t& c : cx.VtList)
    {
      c /= 4;
    }
    cx.Sign.resize(nt);
    cx.SampledSSE.resize(nt);
    cx.SampleBegin.resize(nt + 1);
    cx.SampleWeight.resize(nt);
    cx.SampleBegin[0] = 0;
    for (std::int64_t t = 0; t < nt; ++t)
    {
      const std::uint32_t stride = cx.Stride(static_cast<std::int32_t>(t));
      cx.SampleWeight[t] = static_cast<float>(stride);
      cx.SampleBegin[t + 1] =
        cx.SampleBegin[t] + (mesh.End[t] - mesh.Begin[t] + stride - 1) / stride;
    }
    samples.resize(cx.SampleBegin[nt]);
    cx.Samples = &samples;
    RunFor(pf,
      nt,
      64,
      [&](std::int64_t b, std::int64_t e)
      {
        for (std::int64_t t = b; t < e; ++t)
        {
          const double* P[4];
          double ut[4];
          for (int i = 0; i < 4; ++i)
          {
            const std::int32_t id = mesh.Tets[4 * t + i];
            P[i] = cx.X(id);
            ut[i] = u[static_cast<std::size_t>(id)];
          }
          cx.Sign[t] = SignedVolume6(P) > 0.0 ? 1.0 : -1.0;
          double R[12];
          BarycentricMap(P, R);
          double sse = 0.0;
          const std::uint32_t stride = cx.Stride(static_cast<std::int32_t>(t));
          Sample* out = samples.data() + cx.SampleBegin[t];
          for (std::uint32_t q = mesh.Begin[t]; q < mesh.End[t]; q += stride)
          {
            int ix, iy, iz;
            vox.Decode(vox.Pos[q], ix, iy, iz);
            double l[4];
            Lambdas(R, ix, iy, iz, l);
            const double r =
              l[0] * ut[0] + l[1] * ut[1] + l[2] * ut[2] + l[3] * ut[3] - vox.Val[q];
            sse += r * r;
            *out++ = Sample{ vox.Pos[q], vox.Val[q] };
          }
          cx.SampledSSE[t] = stride * sse;
        }
      });

    // Best collapse of every vertex that may move: its shortest allowed edges. After the first
    // round, a candidate is dropped as soon as its cost passes 1.5 times the last round's highest
    // accepted cost (when that was positive): the rounds take ever fewer collapses.
    final = final || round + 1 >= maxRounds;
    const double bound = round > 0 && !final && threshold > 0.0
      ? 1.5 * threshold
      : std::numeric_limits<double>::infinity();
    std::vector<std::int32_t> bestW(nv, -1);
    std::vector<double> bestKey(nv, 0.0);
    std::vector<int> bestRemoved(nv, 0);
    std::vector<std::int64_t> evals(nv, 0);
    // The vertices in id order: the reduction numbers them spatially (the order in which the
    // cells, sorted by voxel range, first use them; the compaction below keeps it), so the cells
    // of a star are still in cache when the star of the next vertex reads them (each cell lies
    // in four stars). Each vertex's result is its own: the order only changes the time.
    RunFor(pf,
      nv,
      16,
      [&](std::int64_t b, std::int64_t e)
      {
        Scratch& s = ThreadLocal<Scratch>();
        for (std::int64_t v = b; v < e; ++v)
        {
          if (v + 1 < e)
          {
            cx.PrefetchStar(static_cast<std::int32_t>(v + 1));
          }
          const double* xv = cx.X(static_cast<std::int32_t>(v));
          int fixed = 0; // axes along which v lies on the box boundary
          for (int a = 0; a < 3; ++a)
          {
            if (!(xv[a] > 0.0 && xv[a] < static_cast<double>(vox.Dims[a] - 1)))
            {
              fixed |= 1 << a;
            }
          }
          if (fixed == 7 || cx.VtStart[v + 1] == cx.VtStart[v])
          {
            continue;
          }
          s.Link.clear();
          const std::size_t keep = static_cast<std::size_t>(std::max(1, ctl.EdgesPerVertex));
          for (std::int64_t q = cx.VtStart[v]; q < cx.VtStart[v + 1]; ++q)
          {
            const std::int32_t* tv = &mesh.Tets[4 * static_cast<std::size_t>(cx.VtList[q])];
            for (int i = 0; i < 4; ++i)
            {
              const std::int32_t w = tv[i];
              if (w == v)
              {
                continue;
              }
              const double* xw = cx.X(w);
              bool ok = true;
              double d2 = 0.0;
              for (int a = 0; a < 3; ++a)
              {
                ok = ok && (!(fixed & (1 << a)) || xw[a] == xv[a]);
                const double d = (xw[a] - xv[a]) * ctl.Spacing[a];
                d2 += d * d;
              }
              // The `keep` smallest (d2, w) pairs, distinct, in order (the first ones of the
              // sorted distinct list): a repeated w has the same pair and is skipped.
              const std::pair<double, std::int32_t> key(d2, w);
              if (!ok || std::find(s.Link.begin(), s.Link.end(), key) != s.Link.end() ||
                (s.Link.size() == keep && !(key < s.Link.back())))
              {
                continue;
              }
              if (s.Link.size() == keep)
              {
                s.Link.pop_back();
              }
              s.Link.insert(std::upper_bound(s.Link.begin(), s.Link.end(), key), key);
            }
          }
          const std::size_t m = s.Link.size();
          for (std::size_t c = 0; c < m; ++c)
          {
            double cost;
            int removed;
            ++evals[v];
            if (!cx.Evaluate(static_cast<std::int32_t>(v), s.Link[c].second, s, cost, removed,
                  nullptr, bestW[v] < 0 ? bound : std::min(bound, bestKey[v])))
            {
              continue;
            }
            const double key = cost / removed;
            if (std::isfinite(key) && (bestW[v] < 0 || key < bestKey[v]))
            {
              bestW[v] = s.Link[c].second;
              bestKey[v] = key;
              bestRemoved[v] = removed;
            }
          }
        }
      });
    for (std::int64_t v = 0; v < nv; ++v)
    {
      st.Evaluations += evals[v];
    }

    // Cheapest first, stars disjoint, up to this round's share of the cells to remove.
    std::vector<std::int32_t> order;
    for (std::int64_t v = 0; v < nv; ++v)
    {
      if (bestW[v] >= 0)
      {
        order.push_back(static_cast<std::int32_t>(v));
      }
    }
    std::sort(order.begin(),
      order.end(),
      [&](std::int32_t a, std::int32_t b)
      { return bestKey[a] < bestKey[b] || (bestKey[a] == bestKey[b] && a < b); });
    const std::int64_t excess = counted - ctl.TargetCells;
    const std::int64_t budget = final ? excess : std::max<std::int64_t>(1, (excess + 1) / 2);
    std::vector<char> used(nt, 0);
    std::vector<std::int32_t> accepted;
    std::int64_t removedCells = 0;
    threshold = -std::numeric_limits<double>::infinity();
    for (const std::int32_t v : order)
    {
      if (removedCells >= budget)
      {
        break;
      }
      bool disjoint = true;
      for (std::int64_t q = cx.VtStart[v]; q < cx.VtStart[v + 1] && disjoint; ++q)
      {
        disjoint = !used[cx.VtList[q]];
      }
      if (!disjoint)
      {
        continue;
      }
      for (std::int64_t q = cx.VtStart[v]; q < cx.VtStart[v + 1]; ++q)
      {
        used[cx.VtList[q]] = 1;
      }
      accepted.push_back(v);
      threshold = bestKey[v];
      if (ctl.OmitEmpty)
      {
        // The budget is in counted cells: the removed cells (those around the edge v-w) that
        // the output keeps. Collapses in empty space stay allowed but do not use it up.
        const std::int32_t w = bestW[v];
        for (std::int64_t q = cx.VtStart[v]; q < cx.VtStart[v + 1]; ++q)
        {
          const std::int32_t t = cx.VtList[q];
          const std::int32_t* tv = &mesh.Tets[4 * static_cast<std::size_t>(t)];
          if (tv[0] == w || tv[1] == w || tv[2] == w || tv[3] == w)
          {
            double ut[4];
            CellValues(mesh, u, t, ut);
            removedCells +=
              DroppedCell(mesh.FLo[t], mesh.FHi[t], ut, ctl.KeepLo, ctl.KeepHi) ? 0 : 1;
          }
        }
      }
      else
      {
        removedCells += bestRemoved[v];
      }
    }
    if (accepted.empty())
    {
      if (final)
      {
        break; // no collapse is allowed
      }
      final = true; // every candidate was pruned: try again without the bound
      continue;
    }

    // New owners of the voxels of the accepted stars, star after star in star order (the
    // accepted stars only: in the first round about a fifth of the voxels, the rest of a
    // per-voxel array would be first touched for nothing).
    std::vector<std::size_t> ownerAt(accepted.size() + 1, 0);
    for (std::size_t i = 0; i < accepted.size(); ++i)
    {
      std::size_t cnt = 0;
      for (std::int64_t q = cx.VtStart[accepted[i]]; q < cx.VtStart[accepted[i] + 1]; ++q)
      {
        const std::int32_t t = cx.VtList[q];
        cnt += mesh.End[t] - mesh.Begin[t];
      }
      ownerAt[i + 1] = ownerAt[i] + cnt;
    }
    owner.resize(ownerAt.back());
    std::vector<char> ok(accepted.size(), 1);
    std::vector<double> exactCost(accepted.size(), 0.0);
    RunFor(pf,
      static_cast<std::int64_t>(accepted.size()),
      4,
      [&](std::int64_t b, std::int64_t e)
      {
        Scratch& s = ThreadLocal<Scratch>();
        for (std::int64_t i = b; i < e; ++i)
        {
          const std::int32_t v = accepted[i];
          int removed;
          ok[i] =
            cx.Evaluate(v, bestW[v], s, exactCost[i], removed, owner.data() + ownerAt[i]) ? 1 : 0;
        }
      });
    std::vector<char> deadCell(nt, 0), changed(nt, 0), deadVert(nv, 0);
    for (std::size_t i = 0; i < accepted.size(); ++i)
    {
      const std::int32_t v = accepted[i], w = bestW[v];
      for (std::int64_t q = cx.VtStart[v]; q < cx.VtStart[v + 1]; ++q)
      {
        changed[cx.VtList[q]] = 1;
      }
      if (!ok[i])
      {
        // Cannot happen (the same evaluation as above); the star keeps its cells and voxels.
        std::size_t o = ownerAt[i];
        for (std::int64_t q = cx.VtStart[v]; q < cx.VtStart[v + 1]; ++q)
        {
          const std::int32_t t = cx.VtList[q];
          std::fill(owner.begin() + o, owner.begin() + o + (mesh.End[t] - mesh.Begin[t]), t);
          o += mesh.End[t] - mesh.Begin[t];
        }
        continue;
      }
      deadVert[v] = 1;
      ++st.Collapses;
      st.SSEIncrease += exactCost[i];
      for (std::int64_t q = cx.VtStart[v]; q < cx.VtStart[v + 1]; ++q)
      {
        std::int32_t* tv = &mesh.Tets[4 * static_cast<std::size_t>(cx.VtList[q])];
        if (tv[0] == w || tv[1] == w || tv[2] == w || tv[3] == w)
        {
          deadCell[cx.VtList[q]] = 1;
          ++st.RemovedCells;
        }
        else
        {
          for (int k = 0; k < 4; ++k)
          {
            tv[k] = tv[k] == v ? w : tv[k];
          }
        }
      }
    }

    // Compact cells and vertices (their order kept).
    std::vector<std::int32_t> newCell(nt, -1), newVert(nv, -1);
    std::int64_t nt2 = 0, nv2 = 0;
    for (std::int64_t t = 0; t < nt; ++t)
    {
      if (!deadCell[t])
      {
        newCell[t] = static_cast<std::int32_t>(nt2++);
      }
    }
    for (std::int64_t v = 0; v < nv; ++v)
    {
      if (!deadVert[v])
      {
        newVert[v] = static_cast<std::int32_t>(nv2);
        for (int a = 0; a < 3; ++a)
        {
          mesh.X[3 * nv2 + a] = mesh.X[3 * v + a];
        }
        u[nv2] = u[v];
        ++nv2;
      }
    }
    mesh.X.resize(3 * nv2);
    u.resize(nv2);

    // Regroup the voxels by the new cells: an unchanged cell's run is copied as it is, a changed
    // star's voxels go to their new cells in star order (cells in order, voxels ascending).
    std::vector<std::uint32_t> newBegin(nt2 + 1, 0);
    for (std::int64_t t = 0; t < nt; ++t)
    {
      if (!changed[t])
      {
        newBegin[newCell[t] + 1] = mesh.End[t] - mesh.Begin[t];
      }
    }
    // The voxels of accepted star i in its order, with their owner entries.
    auto forStarVoxels = [&](std::size_t i, auto&& body)
    {
      const std::int32_t v = accepted[i];
      const std::int32_t* own = owner.data() + ownerAt[i];
      for (std::int64_t q = cx.VtStart[v]; q < cx.VtStart[v + 1]; ++q)
      {
        const std::int32_t t = cx.VtList[q];
        for (std::uint32_t j = mesh.Begin[t]; j < mesh.End[t]; ++j)
        {
          body(j, *own++);
        }
      }
    };
    // The stars are disjoint and so are their new cells (each voxel's owner is a cell of its
    // own star): the stars count in parallel.
    RunFor(pf,
      static_cast<std::int64_t>(accepted.size()),
      4,
      [&](std::int64_t b, std::int64_t e)
      {
        for (std::int64_t i = b; i < e; ++i)
        {
          forStarVoxels(static_cast<std::size_t>(i),
            [&](std::uint32_t, std::int32_t t) { ++newBegin[newCell[t] + 1]; });
        }
      });
    for (std::int64_t t = 0; t < nt2; ++t)
    {
      newBegin[t + 1] += newBegin[t];
    }
    // In place, with a buffer for the accepted stars' voxels only (a full second copy of the
    // voxel arrays was first touched in the first round, 134 MB at 256^3): (1) the stars'
    // voxels are gathered into the buffer, grouped by new cell (star after star, each star's new
    // cells in its order); (2) the unchanged runs move to their new offsets, those moving down
    // in ascending order, then those moving up in descending order: runs keep their order, so
    // a run never lands on one that has not moved yet; (3) the buffer's groups fill the gaps
    // left, which are exactly the new cells of the stars.
    starPos.resize(ownerAt.back());
    starVal.resize(ownerAt.back());
    cursor.resize(nt2);
    // The buffer offset of each of the star's new cells (the same both times it is needed).
    auto forStarNewCells = [&](std::size_t i, auto&& body)
    {
      const std::int32_t v = accepted[i];
      std::size_t at = ownerAt[i];
      for (std::int64_t q = cx.VtStart[v]; q < cx.VtStart[v + 1]; ++q)
      {
        const std::int32_t o = newCell[cx.VtList[q]];
        if (o >= 0)
        {
          body(o, at);
          at += newBegin[o + 1] - newBegin[o];
        }
      }
    };
    RunFor(pf,
      static_cast<std::int64_t>(accepted.size()),
      4,
      [&](std::int64_t b, std::int64_t e)
      {
        for (std::int64_t i = b; i < e; ++i)
        {
          forStarNewCells(static_cast<std::size_t>(i),
            [&](std::int32_t o, std::size_t at) { cursor[o] = static_cast<std::uint32_t>(at); });
          forStarVoxels(static_cast<std::size_t>(i),
            [&](std::uint32_t j, std::int32_t t)
            {
              const std::uint32_t to = cursor[newCell[t]]++;
              starPos[to] = vox.Pos[j];
              starVal[to] = vox.Val[j];
            });
        }
      });
    auto moveRun = [&](std::int64_t t)
    {
      const std::uint32_t from = mesh.Begin[t], to = newBegin[newCell[t]];
      const std::uint32_t len = mesh.End[t] - mesh.Begin[t];
      std::memmove(vox.Pos.data() + to, vox.Pos.data() + from, len * sizeof(std::uint32_t));
      std::memmove(vox.Val.data() + to, vox.Val.data() + from, len * sizeof(float));
    };
    for (std::int64_t t = 0; t < nt; ++t)
    {
      if (!changed[t] && newBegin[newCell[t]] < mesh.Begin[t])
      {
        moveRun(t);
      }
    }
    for (std::int64_t t = nt - 1; t >= 0; --t)
    {
      if (!changed[t] && newBegin[newCell[t]] > mesh.Begin[t])
      {
        moveRun(t);
      }
    }
    RunFor(pf,
      static_cast<std::int64_t>(accepted.size()),
      4,
      [&](std::int64_t b, std::int64_t e)
      {
        for (std::int64_t i = b; i < e; ++i)
        {
          forStarNewCells(static_cast<std::size_t>(i),
            [&](std::int32_t o, std::size_t at)
            {
              const std::size_t len = newBegin[o + 1] - newBegin[o];
              std::copy(starPos.begin() + at, starPos.begin() + at + len,
                vox.Pos.begin() + newBegin[o]);
              std::copy(starVal.begin() + at, starVal.begin() + at + len,
                vox.Val.begin() + newBegin[o]);
            });
        }
      });

    // Cell arrays in place (a cell only moves down); the element systems and value ranges of
    // unchanged cells move with them, those of changed cells are computed from their voxels.
    for (std::int64_t t = 0; t < nt; ++t)
    {
      const std::int64_t o = newCell[t];
      if (o < 0)
      {
        continue;
      }
      for (int i = 0; i < 4; ++i)
      {
        mesh.Tets[4 * o + i] = newVert[mesh.Tets[4 * t + i]];
      }
      mesh.Level[o] = mesh.Level[t];
      floorQ[o] = floorQ[t];
      floorS[o] = floorS[t];
      if (!changed[t])
      {
        std::copy(&em[10 * t], &em[10 * t] + 10, &em[10 * o]);
        std::copy(&eb[4 * t], &eb[4 * t] + 4, &eb[4 * o]);
        ec[o] = ec[t];
        mesh.FLo[o] = mesh.FLo[t];
        mesh.FHi[o] = mesh.FHi[t];
      }
      changed[o] = changed[t];
    }
    mesh.Tets.resize(4 * nt2);
    mesh.Level.resize(nt2);
    floorQ.resize(nt2);
    floorS.resize(nt2);
    mesh.Begin.resize(nt2);
    mesh.End.resize(nt2);
    mesh.FLo.resize(nt2);
    mesh.FHi.resize(nt2);
    em.resize(10 * nt2);
    eb.resize(4 * nt2);
    ec.resize(nt2);
    for (std::int64_t t = 0; t < nt2; ++t)
    {
      mesh.Begin[t] = newBegin[t];
      mesh.End[t] = newBegin[t + 1];
    }
    RunFor(pf,
      nt2,
      256,
      [&](std::int64_t b, std::int64_t e)
      {
        for (std::int64_t t = b; t < e; ++t)
        {
          if (!changed[t])
          {
            continue;
          }
          const double* P[4];
          for (int i = 0; i < 4; ++i)
          {
            P[i] = &mesh.X[3 * static_cast<std::size_t>(mesh.Tets[4 * t + i])];
          }
          RangeSystem(vox, mesh.Begin[t], mesh.End[t], P, &em[10 * t], &eb[4 * t], ec[t],
            mesh.FLo[t], mesh.FHi[t]);
        }
      });
    ++st.Rounds;
    if (!ctl.Refit(mesh, u))
    {
      st.Aborted = true;
      return st;
    }
  }
  return st;
}

} // namespace detail
} // namespace tetracast
