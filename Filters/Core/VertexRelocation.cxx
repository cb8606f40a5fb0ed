// SPDX-License-Identifier: BSD-3-Clause
#include "VertexRelocation.h"

#include "L2Fit.h"
#include "SimdKernels.h"
#include "TetraBisection.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <type_traits>
#include <utility>

namespace tetracast
{
namespace detail
{

double MeanRatio(const double* const P[4])
{
  double e[3][3];
  for (int c = 0; c < 3; ++c)
  {
    for (int r = 0; r < 3; ++r)
    {
      e[c][r] = P[c + 1][r] - P[0][r];
    }
  }
  const double det = e[0][0] * (e[1][1] * e[2][2] - e[1][2] * e[2][1]) -
    e[0][1] * (e[1][0] * e[2][2] - e[1][2] * e[2][0]) +
    e[0][2] * (e[1][0] * e[2][1] - e[1][1] * e[2][0]);
  double l2 = 0.0;
  for (int i = 0; i < 4; ++i)
  {
    for (int j = i + 1; j < 4; ++j)
    {
      for (int a = 0; a < 3; ++a)
      {
        const double d = P[i][a] - P[j][a];
        l2 += d * d;
      }
    }
  }
  if (!(l2 > 0.0))
  {
    return 0.0;
  }
  const double v3 = 0.5 * std::fabs(det); // 3 V
  return 12.0 * std::cbrt(v3 * v3) / l2;
}

double MinDihedralSine(const double* const P[4])
{
  double n[4];
  FaceCross2(P, n);
  for (double& v : n)
  {
    v = std::sqrt(v);
  }
  const double a[3] = { P[1][0] - P[0][0], P[1][1] - P[0][1], P[1][2] - P[0][2] };
  const double b[3] = { P[2][0] - P[0][0], P[2][1] - P[0][1], P[2][2] - P[0][2] };
  const double c[3] = { P[3][0] - P[0][0], P[3][1] - P[0][1], P[3][2] - P[0][2] };
  const double det = std::fabs(a[0] * (b[1] * c[2] - b[2] * c[1]) -
    a[1] * (b[0] * c[2] - b[2] * c[0]) + a[2] * (b[0] * c[1] - b[1] * c[0]));
  double lo = 1.0;
  for (int i = 0; i < 4; ++i)
  {
    for (int j = i + 1; j < 4; ++j)
    {
      int k, l;
      OtherTwo(i, j, k, l);
      const double e = std::sqrt((P[i][0] - P[j][0]) * (P[i][0] - P[j][0]) +
        (P[i][1] - P[j][1]) * (P[i][1] - P[j][1]) + (P[i][2] - P[j][2]) * (P[i][2] - P[j][2]));
      const double den = n[k] * n[l];
      lo = std::min(lo, den > 0.0 ? det * e / den : 0.0);
    }
  }
  return lo;
}

void WorldQuality(const double* const P[4], const double spacing[3], double& meanRatio,
  double& sine)
{
  double W[4][3];
  const double* Pw[4] = { W[0], W[1], W[2], W[3] };
  for (int i = 0; i < 4; ++i)
  {
    for (int a = 0; a < 3; ++a)
    {
      W[i][a] = P[i][a] * spacing[a];
    }
  }
  meanRatio = MeanRatio(Pw);
  sine = MinDihedralSine(Pw);
}

namespace
{
/// Descent steps per vertex and sweep. 2 against 3 (with the step model of Visit): relative RMS
/// errors within -0.6 ... +0.6 % (CT head 12.5k ... 200k +0.4 / +0.2 / +0.1 / -0.1 / +0.5 %,
/// MRI -0.3 / -0.6 / -0.2 / -0.4 / -0.3 %, iron protein 100k -0.2 %, Colin27 at 256^3 -0.5 %,
/// the 256^3 wavelet +0.6 %), 256^3 to 200k 4-9 % faster; 1 step: 2-7 % larger errors.
constexpr int RelocationIterations = 2;



/// Per-thread work space of one vertex star. The star's voxels are kept grouped by cell
/// (Start), so that a candidate position is evaluated cell by cell with the cell's map at hand.
struct Star
{
  std::vector<std::int32_t> Cells;       ///< star cells
  std::vector<int> Loc;                  ///< local index of the vertex in each
  std::vector<double> Sign;              ///< orientation sign of each at the start of the visit
  std::vector<double> R;                 ///< barycentric maps, 12 per cell
  std::vector<double> UU;                ///< the cells' vertex values, the moving vertex's set to 0
  std::vector<std::size_t> Start;        ///< voxels of cell k: [Start[k], Start[k+1])
  /// The star's voxels: index coordinates (exact as int32; converted to double in the loops)
  /// and values (the voxel set's floats), a quarter of the bytes of doubles to gather, regroup
  /// and stream through each evaluation.
  std::vector<std::int32_t> Px, Py, Pz;
  std::vector<float> F;
  std::vector<std::uint32_t> Ids;
  std::vector<std::int32_t> Own;  ///< local cell of each voxel
  std::vector<std::size_t> EscJ;  ///< voxels that left their cell at the candidate
  std::vector<std::int8_t> EscFace; ///< the local face of its cell each crosses first
  std::vector<std::int32_t> EscK; ///< and the cell they moved to
  std::vector<std::int32_t> Nbr;  ///< 4 per cell: star cell across the face opposite i
  std::vector<std::int64_t> Grow; ///< change of each cell's voxel count at the candidate
  std::vector<std::pair<std::uint64_t, std::int32_t>> Keys; ///< adjacency work space
  /// Per cell, in world space: the three other vertices a, b, c (9), then |ab|^2, |bc|^2, |ca|^2,
  /// the squared normal of the fixed face abc and the sum of the three (13 per cell).
  std::vector<double> Fixed;
  std::vector<double> Ak, Bk; ///< per cell: sum a lambda_v, sum lambda_v^2
  // Regrouping buffers.
  std::vector<std::int32_t> Bx, By, Bz;
  std::vector<float> BF;
  std::vector<std::uint32_t> BIds;
  std::vector<std::size_t> Fill;
};

/// The voxel sums of one star cell at a candidate position (Context::Evaluate): with lambda the
/// cell's barycentric coordinates of a voxel, "in" whether it stays inside (min lambda >= -1e-9;
/// those that leave are appended to EscJ in voxel order), a = (sum lambda_i u_i - f) in and
/// lv = lambda_L in for the moving vertex's local index L: ak = sum lv a, bk = sum lv^2,
/// aa = sum a^2. The sums run in four interleaved lanes (voxel r of the cell in lane r mod 4),
/// combined as (lane 0 + lane 2) + (lane 1 + lane 3): a single running sum was a chain of
/// dependent additions that bounded the loop, the most frequent in the reduction. Every variant
/// below (plain C++, SSE2, AVX2) computes each lane with the same operations in the same order
/// and no fused multiply-add, so the mesh is the same on every x86-64 processor.
struct LaneSums
{
  double Ak[4] = { 0.0, 0.0, 0.0, 0.0 };
  double Bk[4] = { 0.0, 0.0, 0.0, 0.0 };
  double Aa[4] = { 0.0, 0.0, 0.0, 0.0 };
};

/// The first index of the smallest of four barycentric coordinates, without branches (the
/// comparisons are unpredictable): the smaller of each pair (ties to the lower index), then of
/// the two pairs (ties to the first pair).
inline int ArgMin4(double l0, double l1, double l2, double l3)
{
  const int i01 = l1 < l0;
  const int i23 = 2 + (l3 < l2);
  const double m01 = std::min(l1, l0), m23 = std::min(l3, l2);
  return i01 + ((i23 - i01) & -static_cast<int>(m23 < m01));
}

/// Voxels that leave their cell at a candidate position, in voxel order, with the face each
/// crosses first (that of its smallest barycentric coordinate, where the walk to its new cell
/// starts).
struct EscapeList
{
  std::vector<std::size_t>& J;
  std::vector<std::int8_t>& Face;
  void Add(std::size_t j, double l0, double l1, double l2, double l3)
  {
    this->J.push_back(j);
    this->Face.push_back(static_cast<std::int8_t>(ArgMin4(l0, l1, l2, l3)));
  }
  /// The lanes set in mask (of n, voxels j, j + 1, ...) with their coordinates l0..l3[lane].
  void AddLanes(int mask, int n, std::size_t j, const double* l0, const double* l1,
    const double* l2, const double* l3)
  {
    for (int b = 0; b < n; ++b)
    {
      if (mask & (1 << b))
      {
        this->Add(j + b, l0[b], l1[b], l2[b], l3[b]);
      }
    }
  }
};

/// Voxels [j, end) one by one, voxel j in lane 0, j + 1 in lane 1, ... (j is the cell's first
/// voxel or, after the vector loops, a multiple of 4 past it).
template <int L>
inline void CellSumsScalar(const Star& s, std::size_t j, std::size_t end, const double* R,
  const double* uu, LaneSums& acc, EscapeList& esc)
{
  for (int lane = 0; j < end; ++j, lane = (lane + 1) & 3)
  {
    const double qx = s.Px[j] - R[9], qy = s.Py[j] - R[10], qz = s.Pz[j] - R[11];
    double l[4];
    l[1] = R[0] * qx + R[1] * qy + R[2] * qz;
    l[2] = R[3] * qx + R[4] * qy + R[5] * qz;
    l[3] = R[6] * qx + R[7] * qy + R[8] * qz;
    l[0] = 1.0 - l[1] - l[2] - l[3];
    const double m = std::min(std::min(l[3], l[2]), std::min(l[1], l[0]));
    const double in = m >= -1e-9 ? 1.0 : 0.0;
    if (m < -1e-9)
    {
      esc.Add(j, l[0], l[1], l[2], l[3]);
    }
    const double a =
      (l[0] * uu[0] + l[1] * uu[1] + l[2] * uu[2] + l[3] * uu[3] - static_cast<double>(s.F[j])) *
      in;
    const double lv = l[L] * in;
    acc.Ak[lane] += lv * a;
    acc.Bk[lane] += lv * lv;
    acc.Aa[lane] += a * a;
  }
}

template <int L>
void CellSumsGeneric(const Star& s, std::size_t k, const double* R, const double* uu,
  LaneSums& acc, EscapeList& esc)
{
  CellSumsScalar<L>(s, s.Start[k], s.Start[k + 1], R, uu, acc, esc);
}

#if defined(__SSE2__)
template <int L>
void CellSumsSSE2(const Star& s, std::size_t k, const double* R, const double* uu,
  LaneSums& acc, EscapeList& esc)
{
  const std::int32_t* __restrict px = s.Px.data();
  const std::int32_t* __restrict py = s.Py.data();
  const std::int32_t* __restrict pz = s.Pz.data();
  const float* __restrict fv = s.F.data();
  std::size_t j = s.Start[k];
  const std::size_t end = s.Start[k + 1];
  const CellMap2 map(R, uu);
  const __m128d one = _mm_set1_pd(1.0), tol = _mm_set1_pd(-1e-9);
  // Lanes 0-1 in the first registers, 2-3 in the second.
  __m128d vak[2] = { _mm_setzero_pd(), _mm_setzero_pd() };
  __m128d vbk[2] = { _mm_setzero_pd(), _mm_setzero_pd() };
  __m128d vaa[2] = { _mm_setzero_pd(), _mm_setzero_pd() };
  for (; j + 4 <= end; j += 4)
  {
    for (int h = 0; h < 2; ++h)
    {
      const std::size_t i = j + 2 * h;
      __m128d l[4];
      map.Lambdas(Load2(px + i), Load2(py + i), Load2(pz + i), l);
      // std::min(a, b) is (b < a ? b : a), which is min_pd(b, a).
      const __m128d m = _mm_min_pd(_mm_min_pd(l[0], l[1]), _mm_min_pd(l[2], l[3]));
      const int out = _mm_movemask_pd(_mm_cmplt_pd(m, tol));
      if (out != 0)
      {
        double v[4][2];
        for (int c = 0; c < 4; ++c)
        {
          _mm_storeu_pd(v[c], l[c]);
        }
        esc.AddLanes(out, 2, i, v[0], v[1], v[2], v[3]);
      }
      const __m128d in = _mm_and_pd(_mm_cmpge_pd(m, tol), one);
      const __m128d a = _mm_mul_pd(_mm_sub_pd(map.Value(l), Load2(fv + i)), in);
      const __m128d lv = _mm_mul_pd(l[L], in);
      vak[h] = _mm_add_pd(vak[h], _mm_mul_pd(lv, a));
      vbk[h] = _mm_add_pd(vbk[h], _mm_mul_pd(lv, lv));
      vaa[h] = _mm_add_pd(vaa[h], _mm_mul_pd(a, a));
    }
  }
  for (int h = 0; h < 2; ++h)
  {
    _mm_storeu_pd(acc.Ak + 2 * h, vak[h]);
    _mm_storeu_pd(acc.Bk + 2 * h, vbk[h]);
    _mm_storeu_pd(acc.Aa + 2 * h, vaa[h]);
  }
  CellSumsScalar<L>(s, j, end, R, uu, acc, esc);
}
#endif

#if defined(TETRACAST_HAVE_AVX2_KERNEL)
/// AVX2 (no FMA: the same roundings as the other variants), chosen at run time.
template <int L>
__attribute__((target("avx2"))) void CellSumsAVX2(const Star& s, std::size_t k,
  const double* R, const double* uu, LaneSums& acc, EscapeList& esc)
{
  const std::int32_t* __restrict px = s.Px.data();
  const std::int32_t* __restrict py = s.Py.data();
  const std::int32_t* __restrict pz = s.Pz.data();
  const float* __restrict fv = s.F.data();
  std::size_t j = s.Start[k];
  const std::size_t end = s.Start[k + 1];
  const CellMap4 map(R, uu);
  const __m256d one = _mm256_set1_pd(1.0), tol = _mm256_set1_pd(-1e-9);
  __m256d vak = _mm256_setzero_pd(), vbk = _mm256_setzero_pd(), vaa = _mm256_setzero_pd();
  for (; j + 4 <= end; j += 4)
  {
    __m256d l[4];
    map.Lambdas(_mm256_cvtepi32_pd(_mm_loadu_si128(reinterpret_cast<const __m128i*>(px + j))),
      _mm256_cvtepi32_pd(_mm_loadu_si128(reinterpret_cast<const __m128i*>(py + j))),
      _mm256_cvtepi32_pd(_mm_loadu_si128(reinterpret_cast<const __m128i*>(pz + j))), l);
    const __m256d m = _mm256_min_pd(_mm256_min_pd(l[0], l[1]), _mm256_min_pd(l[2], l[3]));
    const int out = _mm256_movemask_pd(_mm256_cmp_pd(m, tol, _CMP_LT_OQ));
    if (out != 0)
    {
      double v[4][4];
      for (int c = 0; c < 4; ++c)
      {
        _mm256_storeu_pd(v[c], l[c]);
      }
      esc.AddLanes(out, 4, j, v[0], v[1], v[2], v[3]);
    }
    const __m256d in = _mm256_and_pd(_mm256_cmp_pd(m, tol, _CMP_GE_OQ), one);
    const __m256d f = _mm256_cvtps_pd(_mm_loadu_ps(fv + j));
    const __m256d a = _mm256_mul_pd(_mm256_sub_pd(map.Value(l), f), in);
    const __m256d lv = _mm256_mul_pd(l[L], in);
    vak = _mm256_add_pd(vak, _mm256_mul_pd(lv, a));
    vbk = _mm256_add_pd(vbk, _mm256_mul_pd(lv, lv));
    vaa = _mm256_add_pd(vaa, _mm256_mul_pd(a, a));
  }
  _mm256_storeu_pd(acc.Ak, vak);
  _mm256_storeu_pd(acc.Bk, vbk);
  _mm256_storeu_pd(acc.Aa, vaa);
  CellSumsScalar<L>(s, j, end, R, uu, acc, esc);
}
#endif

using CellSumsFn = void (*)(
  const Star&, std::size_t, const double*, const double*, LaneSums&, EscapeList&);

#if defined(TETRACAST_HAVE_AVX2_KERNEL)
const CellSumsFn KernelsAVX2[4] = { CellSumsAVX2<0>, CellSumsAVX2<1>, CellSumsAVX2<2>,
  CellSumsAVX2<3> };
#endif
#if defined(__SSE2__)
const CellSumsFn KernelsSSE2[4] = { CellSumsSSE2<0>, CellSumsSSE2<1>, CellSumsSSE2<2>,
  CellSumsSSE2<3> };
#endif
const CellSumsFn KernelsGeneric[4] = { CellSumsGeneric<0>, CellSumsGeneric<1>,
  CellSumsGeneric<2>, CellSumsGeneric<3> };

/// The variant in use, per local index of the moving vertex.
const CellSumsFn* CellSumsKernels()
{
  switch (ActiveSimdKernel())
  {
#if defined(TETRACAST_HAVE_AVX2_KERNEL)
    case SimdKernel::AVX2:
      return KernelsAVX2;
#endif
#if defined(__SSE2__)
    case SimdKernel::SSE2:
      return KernelsSSE2;
#endif
    default:
      return KernelsGeneric;
  }
}

/// The sums of star cell k (see LaneSums), combined.
inline void CellSums(Star& s, std::size_t k, const double* R, const double* uu, double& ak,
  double& bk, double& aa)
{
  LaneSums acc;
  EscapeList esc{ s.EscJ, s.EscFace };
  CellSumsKernels()[s.Loc[k]](s, k, R, uu, acc, esc);
  ak = (acc.Ak[0] + acc.Ak[2]) + (acc.Ak[1] + acc.Ak[3]);
  bk = (acc.Bk[0] + acc.Bk[2]) + (acc.Bk[1] + acc.Bk[3]);
  aa = (acc.Aa[0] + acc.Aa[2]) + (acc.Aa[1] + acc.Aa[3]);
}

struct Context
{
  LeafMesh& Mesh;
  const VoxelSet& Vox;
  std::vector<double>& U;
  const RelocationControl& Ctl;
  /// Voxel ids of cell t: Slots[Off[t] .. Off[t] + Cnt[t]), at most Cap(t) of them (a move
  /// that would overfill a cell is not made: the capacity bounds how much a cell may grow).
  /// Not zeroed when sized: only the first Cnt[t] slots of a cell are ever read, and Repartition
  /// writes its staging area before reading it.
  std::vector<std::uint32_t, NoInitAllocator<std::uint32_t>> Slots;
  LargeVector<std::uint64_t> Off;
  std::vector<std::uint32_t> Cnt;
  std::uint32_t Cap(std::int32_t t) const
  {
    return static_cast<std::uint32_t>(this->Off[t + 1] - this->Off[t]);
  }
  std::vector<std::int64_t> VtStart;
  LargeVector<std::int32_t> VtList; ///< 4*t + local index
  LargeVector<double> Floor3;       ///< cube of the quality floor per cell
  LargeVector<double> SineFloor2;   ///< square of the dihedral-sine floor per cell
  /// Cells whose vertices or voxels changed since their element systems were computed (the
  /// stars of the moved vertices); the others keep theirs.
  std::vector<char> Dirty;
  double Mu = 0.0;

  Context(LeafMesh& m, const VoxelSet& v, std::vector<double>& u, const RelocationControl& c)
    : Mesh(m)
    , Vox(v)
    , U(u)
    , Ctl(c)
  {
  }

  const double* Vertex(std::int32_t t, int i) const
  {
    return &this->Mesh.X[3 * static_cast<std::size_t>(this->Mesh.Tets[4 * t + i])];
  }

  /// Cache hints for the voxel id lists, vertex lists and quality floors of v's star's cells.
  TETRACAST_KEEP_HINTS void PrefetchIds(std::int64_t v) const
  {
    for (std::int64_t q = this->VtStart[v]; q < this->VtStart[v + 1]; ++q)
    {
      const std::int32_t t = this->VtList[q] / 4;
      const std::uint32_t* ids = &this->Slots[this->Off[t]];
      for (std::uint32_t c = 0; c < this->Cnt[t]; c += 16)
      {
        __builtin_prefetch(ids + c);
      }
      __builtin_prefetch(&this->Mesh.Tets[4 * static_cast<std::size_t>(t)]);
      __builtin_prefetch(&this->Floor3[t]);
      __builtin_prefetch(&this->SineFloor2[t]);
    }
  }

  /// Cache hints for the vertices and vertex values of v's star's cells and for the positions
  /// and values of its voxels (as Load reads them).
  TETRACAST_KEEP_HINTS void PrefetchVoxels(std::int64_t v) const
  {
    for (std::int64_t q = this->VtStart[v]; q < this->VtStart[v + 1]; ++q)
    {
      const std::int32_t t = this->VtList[q] / 4;
      for (int i = 0; i < 4; ++i)
      {
        const std::size_t w = static_cast<std::size_t>(this->Mesh.Tets[4 * t + i]);
        __builtin_prefetch(&this->Mesh.X[3 * w]);
        __builtin_prefetch(&this->U[w]);
      }
      const std::uint32_t cnt = this->Cnt[t];
      if (cnt == 0)
      {
        continue;
      }
      const std::uint32_t* ids = &this->Slots[this->Off[t]];
      const std::uint32_t lo = ids[0], hi = ids[cnt - 1];
      if (hi >= lo && hi - lo < 2 * cnt + 32)
      {
        // Mostly one run (cells are contiguous after each repartition).
        for (std::uint32_t id = lo; id <= hi; id += 16)
        {
          __builtin_prefetch(&this->Vox.Pos[id]);
          __builtin_prefetch(&this->Vox.Val[id]);
        }
        __builtin_prefetch(&this->Vox.Pos[hi]);
        __builtin_prefetch(&this->Vox.Val[hi]);
      }
      else
      {
        for (std::uint32_t c = 0; c < cnt; ++c)
        {
          __builtin_prefetch(&this->Vox.Pos[ids[c]]);
          __builtin_prefetch(&this->Vox.Val[ids[c]]);
        }
      }
    }
  }

  void Load(std::int64_t v, Star& s) const
  {
    s.Cells.clear();
    s.Loc.clear();
    s.Sign.clear();
    for (std::int64_t q = this->VtStart[v]; q < this->VtStart[v + 1]; ++q)
    {
      const std::int32_t t = this->VtList[q] / 4;
      s.Cells.push_back(t);
      s.Loc.push_back(this->VtList[q] % 4);
      const double* P[4];
      for (int i = 0; i < 4; ++i)
      {
        P[i] = this->Vertex(t, i);
      }
      s.Sign.push_back(SignedVolume6(P) > 0.0 ? 1.0 : -1.0);
    }
    const std::size_t n = s.Cells.size();
    // Star-local adjacency across the faces through the vertex (the link faces have none): the
    // face of cell k opposite its vertex i holds v and the other two, keyed by that pair; sorted,
    // the two cells sharing a face are neighbours.
    s.Nbr.assign(4 * n, -1);
    s.Keys.clear();
    for (std::size_t k = 0; k < n; ++k)
    {
      const std::int32_t* tk = &this->Mesh.Tets[4 * s.Cells[k]];
      for (int i = 0; i < 4; ++i)
      {
        if (i == s.Loc[k])
        {
          continue;
        }
        std::int32_t f[2];
        int nf = 0;
        for (int j = 0; j < 4; ++j)
        {
          if (j != i && j != s.Loc[k])
          {
            f[nf++] = tk[j];
          }
        }
        const std::uint64_t key = (static_cast<std::uint64_t>(std::min(f[0], f[1])) << 32) |
          static_cast<std::uint32_t>(std::max(f[0], f[1]));
        s.Keys.push_back({ key, static_cast<std::int32_t>(4 * k + i) });
      }
    }
    std::sort(s.Keys.begin(), s.Keys.end());
    for (std::size_t q = 0; q + 1 < s.Keys.size(); ++q)
    {
      if (s.Keys[q].first == s.Keys[q + 1].first)
      {
        s.Nbr[s.Keys[q].second] = s.Keys[q + 1].second / 4;
        s.Nbr[s.Keys[q + 1].second] = s.Keys[q].second / 4;
        ++q;
      }
    }
    s.R.resize(12 * n);
    s.UU.resize(4 * n);
    s.Start.resize(n + 1);
    s.Ak.resize(n);
    s.Bk.resize(n);
    std::size_t nv = 0;
    for (std::size_t k = 0; k < n; ++k)
    {
      const std::int32_t t = s.Cells[k];
      for (int i = 0; i < 4; ++i)
      {
        s.UU[4 * k + i] =
          i == s.Loc[k] ? 0.0 : this->U[static_cast<std::size_t>(this->Mesh.Tets[4 * t + i])];
      }
      s.Start[k] = nv;
      nv += this->Cnt[t];
    }
    s.Start[n] = nv;
    s.Fixed.resize(13 * n);
    for (std::size_t k = 0; k < n; ++k)
    {
      double* fx = &s.Fixed[13 * k];
      int q = 0;
      for (int i = 0; i < 4; ++i)
      {
        if (i != s.Loc[k])
        {
          const double* x = this->Vertex(s.Cells[k], i);
          for (int a = 0; a < 3; ++a)
          {
            fx[3 * q + a] = x[a] * this->Ctl.Spacing[a];
          }
          ++q;
        }
      }
      auto d2 = [](const double* x, const double* y)
      {
        return (x[0] - y[0]) * (x[0] - y[0]) + (x[1] - y[1]) * (x[1] - y[1]) +
          (x[2] - y[2]) * (x[2] - y[2]);
      };
      fx[9] = d2(fx, fx + 3);
      fx[10] = d2(fx + 3, fx + 6);
      fx[11] = d2(fx + 6, fx);
      const double u[3] = { fx[3] - fx[0], fx[4] - fx[1], fx[5] - fx[2] };
      const double w[3] = { fx[6] - fx[0], fx[7] - fx[1], fx[8] - fx[2] };
      const double nx = u[1] * w[2] - u[2] * w[1], ny = u[2] * w[0] - u[0] * w[2],
                   nz = u[0] * w[1] - u[1] * w[0];
      fx[12] = nx * nx + ny * ny + nz * nz;
    }
    s.Ids.resize(nv);
    s.Own.resize(nv);
    s.Px.resize(nv);
    s.Py.resize(nv);
    s.Pz.resize(nv);
    s.F.resize(nv);
    for (std::size_t k = 0; k < n; ++k)
    {
      std::size_t j = s.Start[k];
      const std::int32_t t = s.Cells[k];
      const std::uint32_t* ids = &this->Slots[this->Off[t]];
      for (std::uint32_t c = 0; c < this->Cnt[t]; ++c)
      {
        const std::uint32_t id = ids[c];
        int x, y, z;
        this->Vox.Decode(this->Vox.Pos[id], x, y, z);
        s.Ids[j] = id;
        s.Own[j] = static_cast<std::int32_t>(k);
        s.Px[j] = x;
        s.Py[j] = y;
        s.Pz[j] = z;
        s.F[j] = this->Vox.Val[id];
        ++j;
      }
    }
  }

  /// Star error with the vertex at p and its value re-fitted (and, with @a grad, its gradient
  /// with respect to p); false if a cell would be invalid. Voxels that change cell are listed
  /// in EscJ/EscK.
  bool Evaluate(std::int64_t v,
    const double p[3],
    Star& s,
    double& err,
    double& uStar,
    double* grad) const
  {
    const std::size_t n = s.Cells.size();
    for (std::size_t k = 0; k < n; ++k)
    {
      const std::int32_t t = s.Cells[k];
      const double* P[4];
      for (int i = 0; i < 4; ++i)
      {
        P[i] = i == s.Loc[k] ? p : this->Vertex(t, i);
      }
      // Orientation, then in world space (the spacing may differ per axis) the mean ratio
      // 12 (3V)^(2/3) / L against its floor, cubed (no cbrt), and the dihedral angles.
      if (!(SignedVolume6(P) * s.Sign[k] > 0.0))
      {
        return false;
      }
      // With e_a, e_b, e_c the edges from p to the fixed vertices: det = e_a . (e_b x e_c), the
      // faces through p have the normals e_a x e_b, e_b x e_c, e_c x e_a; the rest is fixed.
      const double* fx = &s.Fixed[13 * k];
      double ea[3], eb[3], ec[3];
      for (int a = 0; a < 3; ++a)
      {
        const double pw = p[a] * this->Ctl.Spacing[a];
        ea[a] = fx[a] - pw;
        eb[a] = fx[3 + a] - pw;
        ec[a] = fx[6 + a] - pw;
      }
      auto cross2 = [](const double* x, const double* y, double* c)
      {
        c[0] = x[1] * y[2] - x[2] * y[1];
        c[1] = x[2] * y[0] - x[0] * y[2];
        c[2] = x[0] * y[1] - x[1] * y[0];
        return c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
      };
      double nab[3], nbc[3], nca[3];
      const double qab = cross2(ea, eb, nab), qbc = cross2(eb, ec, nbc), qca = cross2(ec, ea, nca);
      const double det = std::fabs(ea[0] * nbc[0] + ea[1] * nbc[1] + ea[2] * nbc[2]);
      const double la = ea[0] * ea[0] + ea[1] * ea[1] + ea[2] * ea[2];
      const double lb = eb[0] * eb[0] + eb[1] * eb[1] + eb[2] * eb[2];
      const double lc = ec[0] * ec[0] + ec[1] * ec[1] + ec[2] * ec[2];
      const double l2 = la + lb + lc + fx[9] + fx[10] + fx[11];
      const double v3 = 0.5 * det;
      const double d2 = det * det, f2 = this->SineFloor2[t];
      // Dihedral sine at an edge: |det| l / (|n1| |n2|) for the two faces through it.
      if (1728.0 * v3 * v3 < this->Floor3[t] * l2 * l2 * l2 || d2 * la < f2 * qab * qca ||
        d2 * lb < f2 * qab * qbc || d2 * lc < f2 * qbc * qca || d2 * fx[9] < f2 * qab * fx[12] ||
        d2 * fx[10] < f2 * qbc * fx[12] || d2 * fx[11] < f2 * qca * fx[12])
      {
        return false;
      }
      BarycentricMap(P, &s.R[12 * k]);
    }
    double saa = 0.0;
    // Voxels that leave their cell (min lambda < -1e-9) are listed while the loop passes them,
    // in voxel order.
    s.EscJ.clear();
    s.EscFace.clear();
    s.EscK.clear();
    for (std::size_t k = 0; k < n; ++k)
    {
      const double* R = &s.R[12 * k];
      const double* uu = &s.UU[4 * k];
      double ak, bk, aa;
      CellSums(s, k, R, uu, ak, bk, aa);
      s.Ak[k] = ak;
      s.Bk[k] = bk;
      saa += aa;
    }
    // Voxels that left their cell: the star cell they lie deepest in (ties to the first).
    auto lambdas = [&s](std::size_t c, std::size_t j, double l[4])
    {
      const double* R = &s.R[12 * c];
      const double qx = s.Px[j] - R[9], qy = s.Py[j] - R[10], qz = s.Pz[j] - R[11];
      l[1] = R[0] * qx + R[1] * qy + R[2] * qz;
      l[2] = R[3] * qx + R[4] * qy + R[5] * qz;
      l[3] = R[6] * qx + R[7] * qy + R[8] * qz;
      l[0] = 1.0 - l[1] - l[2] - l[3];
      return ArgMin4(l[0], l[1], l[2], l[3]);
    };
    // The cells' voxel counts at the candidate, as the escapes are placed: a cell over its
    // capacity ends the evaluation as soon as it is (the counts only grow from here on).
    if (!s.EscJ.empty())
    {
      s.Grow.assign(n, 0);
      for (std::size_t j : s.EscJ)
      {
        --s.Grow[s.Own[j]];
      }
    }
    for (std::size_t e = 0; e < s.EscJ.size(); ++e)
    {
      // Walk across the most violated face (a few steps: the vertex moved by a fraction of its
      // shortest edge); if the walk fails, the cell the voxel lies deepest in. The first step
      // leaves the voxel's cell across the face the voxel loop found (it is outside that cell).
      const std::size_t j = s.EscJ[e];
      std::size_t kb = static_cast<std::size_t>(s.Own[j]);
      double lb[4] = { 0.0, 0.0, 0.0, 0.0 };
      bool found = false;
      for (int step = 0; step < 8; ++step)
      {
        const int im = step == 0 ? s.EscFace[e] : lambdas(kb, j, lb);
        if (step > 0 && lb[im] >= -1e-9)
        {
          found = true;
          break;
        }
        const std::int32_t nb = s.Nbr[4 * kb + im];
        if (nb < 0)
        {
          break;
        }
        kb = static_cast<std::size_t>(nb);
      }
      if (!found)
      {
        double best = -std::numeric_limits<double>::infinity();
        for (std::size_t c = 0; c < n; ++c)
        {
          double l[4];
          const double m = l[lambdas(c, j, l)];
          if (m > best)
          {
            best = m;
            kb = c;
            std::copy(l, l + 4, lb);
          }
        }
      }
      s.EscK.push_back(static_cast<std::int32_t>(kb));
      if (static_cast<std::int64_t>(s.Start[kb + 1] - s.Start[kb]) + ++s.Grow[kb] >
        static_cast<std::int64_t>(this->Cap(s.Cells[kb])))
      {
        return false;
      }
      const double* uu = &s.UU[4 * kb];
      const double a = lb[0] * uu[0] + lb[1] * uu[1] + lb[2] * uu[2] + lb[3] * uu[3] - s.F[j];
      const double lv = lb[s.Loc[kb]];
      s.Ak[kb] += lv * a;
      s.Bk[kb] += lv * lv;
      saa += a * a;
    }
    double sll = 0.0, sla = 0.0;
    for (std::size_t k = 0; k < n; ++k)
    {
      sla += s.Ak[k];
      sll += s.Bk[k];
    }
    const double pv = this->Mu > 0.0 && this->Ctl.Prior ? this->Ctl.Prior(p)
                                                        : std::numeric_limits<double>::quiet_NaN();
    if (std::isfinite(pv))
    {
      const double den = sll + this->Mu;
      const double num = this->Mu * pv - sla;
      uStar = num / den;
      err = saa + this->Mu * pv * pv - num * num / den;
    }
    else if (sll > 0.0)
    {
      uStar = -sla / sll;
      err = saa - sla * sla / sll;
    }
    else
    {
      uStar = this->U[v];
      err = saa;
    }
    if (grad)
    {
      // Moving the vertex by d changes the interpolant at x by -lambda_v(x) grad f_h . d (values
      // fixed); with the value at its optimum that is the whole first-order change of the error:
      // dE/dp = -2 sum_k (sum_j r_j lambda_v) grad f_h|k, r_j = a_j + lambda_v u*.
      grad[0] = grad[1] = grad[2] = 0.0;
      for (std::size_t k = 0; k < n; ++k)
      {
        const double w = s.Ak[k] + uStar * s.Bk[k];
        if (w == 0.0)
        {
          continue;
        }
        const double* R = &s.R[12 * k];
        double uu[4];
        for (int i = 0; i < 4; ++i)
        {
          uu[i] = i == s.Loc[k] ? uStar : s.UU[4 * k + i];
        }
        for (int a = 0; a < 3; ++a)
        {
          // grad lambda_i = column a of row i-1 of R (i = 1..3), grad lambda_0 = -their sum
          const double g =
            (uu[1] - uu[0]) * R[a] + (uu[2] - uu[0]) * R[3 + a] + (uu[3] - uu[0]) * R[6 + a];
          grad[a] -= 2.0 * w * g;
        }
      }
    }
    return true;
  }

  /// Moves the escaped voxels of the last evaluation to their new cells and regroups.
  static void Accept(Star& s)
  {
    if (s.EscJ.empty())
    {
      return;
    }
    // A counting sort by the new owner, stable (every cell's voxels stay in ascending order of
    // their previous index); the counts follow from the escapes alone, and while a cell's old
    // run is scanned its own cursor stays in a register (a counter in memory incremented voxel
    // after voxel was a chain of stores and reloads that bounded the loop).
    const std::size_t n = s.Cells.size();
    const std::size_t nv = s.Ids.size();
    s.Fill.assign(n + 1, 0);
    for (std::size_t k = 0; k < n; ++k)
    {
      s.Fill[k + 1] = s.Start[k + 1] - s.Start[k];
    }
    for (std::size_t e = 0; e < s.EscJ.size(); ++e)
    {
      --s.Fill[s.Own[s.EscJ[e]] + 1];
      ++s.Fill[s.EscK[e] + 1];
      s.Own[s.EscJ[e]] = s.EscK[e];
    }
    for (std::size_t k = 0; k < n; ++k)
    {
      s.Fill[k + 1] += s.Fill[k];
    }
    s.Bx.resize(nv);
    s.By.resize(nv);
    s.Bz.resize(nv);
    s.BF.resize(nv);
    s.BIds.resize(nv);
    for (std::size_t k = 0; k < n; ++k)
    {
      std::size_t cur = s.Fill[k];
      const std::int32_t own = static_cast<std::int32_t>(k);
      for (std::size_t j = s.Start[k]; j < s.Start[k + 1]; ++j)
      {
        const std::int32_t w = s.Own[j];
        const std::size_t q = w == own ? cur++ : s.Fill[w]++;
        s.Bx[q] = s.Px[j];
        s.By[q] = s.Py[j];
        s.Bz[q] = s.Pz[j];
        s.BF[q] = s.F[j];
        s.BIds[q] = s.Ids[j];
      }
      s.Fill[k] = cur;
    }
    // Fill[k] is now the end of cell k's new run, Fill[k - 1] its start.
    for (std::size_t k = n; k > 0; --k)
    {
      s.Start[k] = s.Fill[k - 1];
    }
    s.Start[0] = 0;
    s.Px.swap(s.Bx);
    s.Py.swap(s.By);
    s.Pz.swap(s.Bz);
    s.F.swap(s.BF);
    s.Ids.swap(s.BIds);
    for (std::size_t k = 0; k < n; ++k)
    {
      std::fill(
        s.Own.begin() + s.Start[k], s.Own.begin() + s.Start[k + 1], static_cast<std::int32_t>(k));
    }
  }

  /// Steepest descent of the star error for vertex v (steps along -grad of at most a quarter of
  /// the shortest incident edge, shortened up to 3 times until the error drops); returns the
  /// drop. Step lengths follow a quadratic model of the error along the step, e(t) = best -
  /// |grad| t + c t^2, with c from the last trial: after a trial that did not lower the error
  /// the next is at the model's minimum within [h/10, h/2] (h/2 after an invalid one), and after
  /// an accepted step the next iteration starts at the minimum of the model that step gave,
  /// within [h/4, min(h0, 2h)] (at min(h0, 2h) when that model has no minimum, c <= 0). Against
  /// plain halving from min(h0, 2h): a quarter fewer evaluations on the 256^3 wavelet (274k ->
  /// 205k in the first sweep), the same errors within +-0.5 % (CT head, MRI, Colin27, wavelet).
  double Visit(std::int64_t v, int freeAxes, Star& s, std::int64_t& evals, std::int64_t& moves)
  {
    this->Load(v, s);
    if (s.Ids.empty())
    {
      return 0.0;
    }
    double p[3] = { this->Mesh.X[3 * v], this->Mesh.X[3 * v + 1], this->Mesh.X[3 * v + 2] };
    double e0 = 0.0, u0 = 0.0, g[3];
    ++evals;
    if (!this->Evaluate(v, p, s, e0, u0, g))
    {
      return 0.0;
    }
    Accept(s);
    if (!(e0 > 1e-12 * static_cast<double>(s.Ids.size())))
    {
      return 0.0;
    }
    double hmin = std::numeric_limits<double>::max();
    for (std::size_t k = 0; k < s.Cells.size(); ++k)
    {
      for (int i = 0; i < 4; ++i)
      {
        if (i != s.Loc[k])
        {
          const double* w = this->Vertex(s.Cells[k], i);
          const double d2 = (w[0] - p[0]) * (w[0] - p[0]) + (w[1] - p[1]) * (w[1] - p[1]) +
            (w[2] - p[2]) * (w[2] - p[2]);
          hmin = std::min(hmin, d2);
        }
      }
    }
    const double h0 = 0.25 * std::sqrt(hmin);
    double h = h0;
    double curv = 0.0; // the model's c from the last accepted step (0: none yet)
    double best = e0, bestU = u0;
    bool moved = false;
    for (int it = 0; it < RelocationIterations; ++it)
    {
      double gn = 0.0;
      for (int a = 0; a < 3; ++a)
      {
        if (!(freeAxes & (1 << a)))
        {
          g[a] = 0.0;
        }
        gn += g[a] * g[a];
      }
      if (!(gn > 0.0))
      {
        break;
      }
      gn = std::sqrt(gn);
      if (curv > 0.0)
      {
        h = std::max(0.25 * h, std::min(std::min(h0, 2.0 * h), gn / (2.0 * curv)));
      }
      bool accepted = false;
      for (int bt = 0; bt < 4 && !accepted; ++bt)
      {
        double cand[3], gc[3], e, uc;
        for (int a = 0; a < 3; ++a)
        {
          cand[a] = p[a] - h * g[a] / gn;
        }
        ++evals;
        const bool valid = this->Evaluate(v, cand, s, e, uc, gc);
        // The model through this trial (e is set only for a valid one).
        const double c = valid ? (e - best + gn * h) / (h * h) : 0.0;
        if (valid && e < best * (1.0 - 1e-6))
        {
          curv = c;
          accepted = true;
          best = e;
          bestU = uc;
          std::copy(cand, cand + 3, p);
          std::copy(gc, gc + 3, g);
          Accept(s);
          moved = true;
        }
        else if (valid)
        {
          h = c > 0.0 ? std::max(0.1 * h, std::min(0.5 * h, gn / (2.0 * c))) : 0.5 * h;
        }
        else
        {
          h *= 0.5;
        }
      }
      if (!accepted)
      {
        break;
      }
      if (!(curv > 0.0))
      {
        h = std::min(h0, 2.0 * h);
      }
    }
    if (!moved)
    {
      return 0.0;
    }
    ++moves;
    std::copy(p, p + 3, &this->Mesh.X[3 * v]);
    this->U[v] = bestU;
    for (std::size_t k = 0; k < s.Cells.size(); ++k)
    {
      const std::int32_t t = s.Cells[k];
      this->Dirty[t] = 1; // the stars of one colour are disjoint: no other thread writes t
      this->Cnt[t] = static_cast<std::uint32_t>(s.Start[k + 1] - s.Start[k]);
      std::copy(s.Ids.begin() + s.Start[k],
        s.Ids.begin() + s.Start[k + 1],
        this->Slots.begin() + this->Off[t]);
    }
    return e0 - best;
  }
};
} // namespace

namespace
{
/// Re-partitions the voxels by the cells' current lists (contiguous again, cell order) and
/// resets the lists to the new positions. With @a systems, the element systems and value ranges
/// of the changed cells (Dirty) are recomputed from their voxels in place (the others keep theirs:
/// same vertices, same voxels in the same order) and Mom is left empty; otherwise every cell's
/// moments (relative to its vertex 0) go to Mom.
void Repartition(Context& cx,
  VoxelSet& vox,
  const ParallelFor& pf,
  bool systems,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec)
{
  LeafMesh& mesh = cx.Mesh;
  const std::int64_t nt = mesh.NumberOfTets();
  std::uint32_t at = 0;
  for (std::int64_t t = 0; t < nt; ++t)
  {
    mesh.Begin[t] = at;
    at += cx.Cnt[t];
    mesh.End[t] = at;
  }
  // In place, without new voxel arrays: compact the cells' id lists to the front of Slots (in
  // cell order every list moves down or stays: Begin[t] <= Off[t]), which leaves at least nvox
  // free slots behind them to stage the gathered positions and value bits.
  const std::size_t nvox = vox.Pos.size();
  for (std::int64_t t = 0; t < nt; ++t)
  {
    std::copy(cx.Slots.begin() + cx.Off[t],
      cx.Slots.begin() + cx.Off[t] + cx.Cnt[t],
      cx.Slots.begin() + mesh.Begin[t]);
  }
  std::uint32_t* perm = cx.Slots.data();
  std::uint32_t* stage = cx.Slots.data() + nvox;
  const std::int64_t blocks = static_cast<std::int64_t>((nvox + 65535) / 65536);
  auto gather = [&](auto read, auto write)
  {
    RunFor(pf,
      blocks,
      1,
      [&](std::int64_t b, std::int64_t e)
      {
        const std::size_t q1 = std::min(nvox, static_cast<std::size_t>(e) * 65536);
        for (std::size_t q = static_cast<std::size_t>(b) * 65536; q < q1; ++q)
        {
          stage[q] = read(perm[q]);
        }
      });
    RunFor(pf,
      blocks,
      1,
      [&](std::int64_t b, std::int64_t e)
      {
        const std::size_t q1 = std::min(nvox, static_cast<std::size_t>(e) * 65536);
        for (std::size_t q = static_cast<std::size_t>(b) * 65536; q < q1; ++q)
        {
          write(q, stage[q]);
        }
      });
  };
  gather([&](std::uint32_t id) { return vox.Pos[id]; },
    [&](std::size_t q, std::uint32_t x) { vox.Pos[q] = x; });
  gather(
    [&](std::uint32_t id)
    {
      std::uint32_t bits;
      std::memcpy(&bits, &vox.Val[id], sizeof(bits));
      return bits;
    },
    [&](std::size_t q, std::uint32_t x) { std::memcpy(&vox.Val[q], &x, sizeof(x)); });
  if (systems)
  {
    std::vector<Moments>().swap(mesh.Mom);
  }
  else
  {
    mesh.Mom.resize(static_cast<std::size_t>(nt));
  }
  RunFor(pf,
    nt,
    256,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        for (std::uint32_t c = 0; c < cx.Cnt[t]; ++c)
        {
          cx.Slots[cx.Off[t] + c] = mesh.Begin[t] + c;
        }
        const double* P[4];
        for (int i = 0; i < 4; ++i)
        {
          P[i] = &mesh.X[3 * static_cast<std::size_t>(mesh.Tets[4 * t + i])];
        }
        if (!systems)
        {
          RangeMoments(vox, mesh.Begin[t], mesh.End[t], P[0], mesh.Mom[t]);
          continue;
        }
        if (!cx.Dirty[t])
        {
          continue;
        }
        cx.Dirty[t] = 0;
        // As ComputeElementSystems() and CompactMoments() do for a cell.
        Moments m;
        RangeMoments(vox, mesh.Begin[t], mesh.End[t], P[0], m);
        if (!ElementSystem(m, P, &em[10 * t], &eb[4 * t], ec[t]))
        {
          std::fill(&em[10 * t], &em[10 * t] + 10, 0.0);
          std::fill(&eb[4 * t], &eb[4 * t] + 4, 0.0);
        }
        mesh.FLo[t] = m.FMin;
        mesh.FHi[t] = m.FMax;
      }
    });
}
} // namespace

RelocationStats RelocateVertices(LeafMesh& mesh,
  VoxelSet& vox,
  std::vector<double>& u,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec,
  const RelocationControl& ctl,
  const ParallelFor& pf)
{
  RelocationStats stats;
  const std::int64_t nt = mesh.NumberOfTets();
  const std::int64_t nv = static_cast<std::int64_t>(mesh.X.size() / 3);
  Context cx(mesh, vox, u, ctl);
  // Element systems and value ranges of the input mesh at hand (as the fit leaves them): only
  // the cells the moves change need new ones.
  const std::size_t snt = static_cast<std::size_t>(nt);
  const bool systems = SystemsMatch(mesh, nt, em, eb, ec) && mesh.Mom.empty();
  cx.Dirty.assign(snt, 0);

  // Vertex -> cells, in cell order.
  VertexCorners(mesh.Tets, nv, cx.VtStart, cx.VtList);
  // Slots: every cell may grow to twice its voxels (plus a few, for cells with none).
  cx.Off.resize(nt + 1);
  cx.Cnt.resize(nt);
  cx.Off[0] = 0;
  for (std::int64_t t = 0; t < nt; ++t)
  {
    cx.Cnt[t] = mesh.End[t] - mesh.Begin[t];
    cx.Off[t + 1] = cx.Off[t] + 2 * static_cast<std::uint64_t>(cx.Cnt[t]) + 8;
  }
  cx.Slots.resize(cx.Off[nt]);
  const bool floors = ctl.MeanRatioFloor && ctl.SineFloor &&
    ctl.MeanRatioFloor->size() == static_cast<std::size_t>(nt) &&
    ctl.SineFloor->size() == static_cast<std::size_t>(nt);
  cx.Floor3.resize(nt);
  cx.SineFloor2.resize(nt);
  RunFor(pf,
    nt,
    256,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t t = b; t < e; ++t)
      {
        for (std::uint32_t q = mesh.Begin[t]; q < mesh.End[t]; ++q)
        {
          cx.Slots[cx.Off[t] + (q - mesh.Begin[t])] = q;
        }
        double sf, f;
        if (floors)
        {
          sf = (*ctl.SineFloor)[t];
          f = (*ctl.MeanRatioFloor)[t];
        }
        else
        {
          const double* P[4];
          for (int i = 0; i < 4; ++i)
          {
            P[i] = &mesh.X[3 * static_cast<std::size_t>(mesh.Tets[4 * t + i])];
          }
          WorldQuality(P, ctl.Spacing, f, sf);
          sf *= ctl.QualityFraction;
          f *= ctl.QualityFraction;
        }
        cx.SineFloor2[t] = sf * sf;
        cx.Floor3[t] = f * f * f;
      }
    });

  // Free axes (box faces fix a coordinate) and a greedy colouring of the edge graph.
  std::vector<int> freeAxes(nv, 0);
  std::vector<int> color(nv, -1);
  int ncolors = 0;
  {
    std::vector<char> used;
    // Largest stars first (Welsh-Powell), ties by id: fewer colours than in id order (10
    // instead of 11-12 at 200k cells) and, the first colours moving first, a slightly lower
    // error (relative RMS of the reduction in spatial vertex order, id order -> this: CT head
    // 50k 0.01471 -> 0.01462, MRI 46k 0.02087 -> 0.02079, Colin27 12.5k 0.05184 -> 0.05122).
    std::vector<std::int32_t> byDegree(nv);
    for (std::int64_t v = 0; v < nv; ++v)
    {
      byDegree[v] = static_cast<std::int32_t>(v);
    }
    std::stable_sort(byDegree.begin(),
      byDegree.end(),
      [&](std::int32_t a, std::int32_t b)
      { return cx.VtStart[a + 1] - cx.VtStart[a] > cx.VtStart[b + 1] - cx.VtStart[b]; });
    for (const std::int64_t v : byDegree)
    {
      int fa = 0;
      for (int a = 0; a < 3; ++a)
      {
        const double x = mesh.X[3 * v + a];
        if (x > 0.0 && x < static_cast<double>(vox.Dims[a] - 1))
        {
          fa |= 1 << a;
        }
      }
      freeAxes[v] = fa;
      used.assign(static_cast<std::size_t>(ncolors) + 1, 0);
      for (std::int64_t q = cx.VtStart[v]; q < cx.VtStart[v + 1]; ++q)
      {
        const std::int32_t t = cx.VtList[q] / 4;
        for (int i = 0; i < 4; ++i)
        {
          const int c = color[mesh.Tets[4 * t + i]];
          if (c >= 0)
          {
            used[c] = 1;
          }
        }
      }
      int c = 0;
      while (used[c])
      {
        ++c;
      }
      color[v] = c;
      ncolors = std::max(ncolors, c + 1);
    }
  }

  std::vector<double> drop(nv, 0.0);
  std::vector<std::int64_t> evals(nv, 0), moves(nv, 0);
  std::vector<double> cellSSE(nt);
  std::vector<std::vector<std::int32_t>> byColor(ncolors);
  for (int sweep = 0; sweep < ctl.Sweeps && !stats.Aborted; ++sweep)
  {
    if (sweep > 0)
    {
      // Refit the moved mesh, so that the next sweep starts from consistent values.
      Repartition(cx, vox, pf, systems, em, eb, ec);
      if (!ctl.Refit || !ctl.Refit(mesh, u))
      {
        stats.Aborted = static_cast<bool>(ctl.Refit);
        break;
      }
    }
    // The fit's regularisation weight (SolveL2: priorWeight * mean diagonal).
    cx.Mu = 0.0;
    if (ctl.Regularization > 0.0 && nv > 0)
    {
      const double diag = DeterministicSum(pf,
        nt,
        [&](std::int64_t t)
        { return em[10 * t] + em[10 * t + 4] + em[10 * t + 7] + em[10 * t + 9]; });
      const double meanDiag = diag / static_cast<double>(nv);
      cx.Mu = ctl.Regularization * (meanDiag > 0.0 ? meanDiag : 1.0);
    }
    // Visit the vertices whose star has an error density (SSE per voxel) of at least
    // VisitDensity times the mean: relocation pays where the data has features the cells do not
    // follow; stars in smooth data, large and with many voxels, cost most and gain least.
    CellErrors(mesh, em, eb, ec, u, pf, cellSSE);
    double totalSSE = 0.0, totalVox = 0.0;
    for (std::int64_t t = 0; t < nt; ++t)
    {
      totalSSE += cellSSE[t];
      totalVox += static_cast<double>(cx.Cnt[t]);
    }
    const double meanDensity = totalVox > 0.0 ? totalSSE / totalVox : 0.0;
    if (sweep == 0)
    {
      stats.StartSSE = totalSSE;
    }
    for (auto& list : byColor)
    {
      list.clear();
    }
    for (std::int64_t v = 0; v < nv; ++v)
    {
      if (!freeAxes[v])
      {
        continue;
      }
      double sse = 0.0, n = 0.0;
      for (std::int64_t q = cx.VtStart[v]; q < cx.VtStart[v + 1]; ++q)
      {
        const std::int32_t t = cx.VtList[q] / 4;
        sse += cellSSE[t];
        n += static_cast<double>(cx.Cnt[t]);
      }
      if (n > 0.0 && sse >= ctl.VisitDensity * meanDensity * n)
      {
        byColor[color[v]].push_back(static_cast<std::int32_t>(v));
      }
    }
    // Any order within a colour gives the same result; a scrambled one balances static splits
    // (neighbouring ids have similar star sizes).
    for (auto& list : byColor)
    {
      std::sort(list.begin(),
        list.end(),
        [](std::int32_t a, std::int32_t b)
        {
          const std::uint32_t ha = static_cast<std::uint32_t>(a) * 2654435761u;
          const std::uint32_t hb = static_cast<std::uint32_t>(b) * 2654435761u;
          return ha < hb || (ha == hb && a < b);
        });
    }
    for (int c = 0; c < ncolors; ++c)
    {
      if (ctl.Mon)
      {
        if (ctl.Mon->Aborted())
        {
          stats.Aborted = true;
          break;
        }
        ctl.Mon->Progress(ctl.Progress0 +
          (ctl.Progress1 - ctl.Progress0) * (sweep * ncolors + c) /
            (static_cast<double>(ctl.Sweeps) * ncolors));
      }
      const std::vector<std::int32_t>& list = byColor[c];
      RunFor(pf,
        static_cast<std::int64_t>(list.size()),
        8,
        [&](std::int64_t b, std::int64_t e)
        {
          Star& s = ThreadLocal<Star>();
          // The stars of a colour lie anywhere in the voxel arrays (scrambled order, above):
          // gathering a star's voxels waited on memory for most of its time. The next star's
          // voxels and the one after's id lists are requested ahead (hints only; same result).
          for (std::int64_t i = b; i < std::min(e, b + 2); ++i)
          {
            cx.PrefetchIds(list[i]);
          }
          if (b < e)
          {
            cx.PrefetchVoxels(list[b]);
          }
          for (std::int64_t i = b; i < e; ++i)
          {
            if (i + 2 < e)
            {
              cx.PrefetchIds(list[i + 2]);
            }
            if (i + 1 < e)
            {
              cx.PrefetchVoxels(list[i + 1]);
            }
            const std::int32_t v = list[i];
            drop[v] += cx.Visit(v, freeAxes[v], s, evals[v], moves[v]);
          }
        });
    }
  }
  for (std::int64_t v = 0; v < nv; ++v)
  {
    stats.StarSSEDrop += drop[v];
    stats.Evaluations += evals[v];
    stats.Moves += moves[v];
  }
  if (stats.Aborted)
  {
    return stats;
  }

  // Contiguous voxels per cell again, and the element systems (or moments) for the fit.
  Repartition(cx, vox, pf, systems, em, eb, ec);
  return stats;
}

} // namespace detail
} // namespace tetracast
