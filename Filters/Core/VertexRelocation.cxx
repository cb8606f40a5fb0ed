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
/// (Start) as the visit found them, so that a pass over them runs cell by cell with the cell's
/// map at hand; candidates are evaluated against that partition (see LaneSums).
struct Star
{
  std::vector<std::int32_t> Cells;       ///< star cells
  std::vector<int> Loc;                  ///< local index of the vertex in each
  std::vector<double> Sign;              ///< orientation sign of each at the start of the visit
  std::vector<double> R;                 ///< barycentric maps at the candidate, 12 per cell
  std::vector<double> R0;                ///< and at the start of the visit
  std::vector<double> UU;                ///< the cells' vertex values, the moving vertex's set to 0
  std::vector<std::size_t> Start;        ///< voxels of cell k: [Start[k], Start[k+1])
  /// The star's voxels: index coordinates (exact as int32; converted to double in the loops)
  /// and values (the voxel set's floats).
  /// Sized without a zero fill (Load writes every entry).
  template <typename T>
  using Array = std::vector<T, NoInitAllocator<T>>;
  Array<std::int32_t> Px, Py, Pz;
  Array<float> F;
  /// Per voxel: its barycentric coordinates in its cell at the start of the visit (in the
  /// cell's vertex order) and its residual there with the moving vertex's value 0 (LaneSums).
  Array<double> L0[4];
  Array<double> Res;
  std::vector<double> M; ///< per cell: the moments M0, M1, M2 of the start (LaneSums)
  std::vector<double> W; ///< per cell: those of the voxels that stay at the candidate
  std::vector<double> Coef; ///< per cell: c_0..c_3 of the candidate (LaneSums)
  double P0[3] = { 0.0, 0.0, 0.0 }; ///< the vertex's position at the start of the visit
  std::vector<std::size_t> EscJ;  ///< voxels that left their cell at the candidate (ascending)
  std::vector<std::int8_t> EscFace; ///< the local face of its cell each crosses first
  std::vector<std::int32_t> EscOwn; ///< the cell each was in
  std::vector<std::int32_t> EscK; ///< and the cell they moved to
  /// EscJ, EscOwn and EscK of the last accepted candidate (the partition the visit leaves).
  std::vector<std::size_t> AccJ;
  std::vector<std::int32_t> AccOwn, AccK;
  std::vector<std::int32_t> Nbr;  ///< 4 per cell: star cell across the face opposite i
  std::vector<std::int64_t> Grow; ///< change of each cell's voxel count at the candidate
  std::vector<std::pair<std::uint64_t, std::int32_t>> Keys; ///< adjacency work space
  /// Per cell, in world space: the three other vertices a, b, c (9), then |ab|^2, |bc|^2, |ca|^2,
  /// the squared normal of the fixed face abc and the sum of the three (13 per cell).
  std::vector<double> Fixed;
  std::vector<double> Ak, Bk; ///< per cell: sum a lambda_v, sum lambda_v^2
  std::vector<std::uint32_t> InIds; ///< ids of the voxels that change cell (end of a visit)
  std::vector<std::uint32_t> NewCnt; ///< per cell: its voxel count at the end of a visit
  std::vector<char> Changed;         ///< per cell: its voxels change
};

/// A visit evaluates its candidate positions against the star's partition at the start of the
/// visit. Moving the vertex from p0 to p changes a star cell's barycentric coordinates of a
/// point x by a multiple of the moving vertex's own one: lambda_i(x; p) = lambda_i(x; p0) +
/// c_i lambda_L(x; p0), with c_i = lambda_i(p0; p) - [i == L] (lambda_i(.; p) - lambda_i(.; p0)
/// is affine and vanishes on the face opposite the vertex, where lambda_L(.; p0) does). With
/// the moving vertex's value left out (u_L = 0), a voxel's residual in its cell is then
/// r + tau lambda_L0 (r = sum_i lambda_i(x; p0) u_i - f, tau = sum_i c_i u_i) and its
/// coordinate of the moving vertex s lambda_L0 (s = 1 + c_L): the voxel sums every candidate
/// needs are those of three moments of the start, M0 = sum r^2, M1 = sum lambda_L0 r, M2 =
/// sum lambda_L0^2, per cell: sum lv a = s (M1 + tau M2), sum lv^2 = s^2 M2, sum a^2 = M0 +
/// 2 tau M1 + tau^2 M2. The start pass (StartSums) computes the moments and keeps every voxel's
/// start coordinates; a candidate's pass (EscapeScan) only finds the voxels that leave their
/// cell (min lambda < -1e-9), whose terms are taken out of the moments and added in the cell
/// they move to (Context::Evaluate). Against evaluating every voxel at every candidate and
/// regrouping the star's voxels after every accepted step, the same sums up to rounding (the
/// same moves on the 256^3 wavelet to 200k) and, with callgrind on one thread, 35.3 -> 27.2
/// billion instructions in its relocation (81.7 -> 73.6 in the whole reduction); the leaving
/// voxels are now those of the start partition, so after an accepted step there are more per
/// candidate (172 against 123 per evaluation in the first sweep), each placed by a short walk.
///
/// The sums run in four interleaved lanes (voxel r of the cell in lane r mod 4), combined as
/// (lane 0 + lane 2) + (lane 1 + lane 3): a single running sum was a chain of dependent
/// additions that bounded the loop. Every variant below (plain C++, SSE2, AVX2) computes each
/// lane with the same operations in the same order and no fused multiply-add, so the mesh is
/// the same on every x86-64 processor.
struct LaneSums
{
  double M0[4] = { 0.0, 0.0, 0.0, 0.0 };
  double M1[4] = { 0.0, 0.0, 0.0, 0.0 };
  double M2[4] = { 0.0, 0.0, 0.0, 0.0 };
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
  std::vector<std::int32_t>& Cell; ///< the star cell each leaves (K at the time)
  std::int32_t K = 0;              ///< the star cell whose voxels are being scanned
  void Add(std::size_t j, double l0, double l1, double l2, double l3)
  {
    this->J.push_back(j);
    this->Face.push_back(static_cast<std::int8_t>(ArgMin4(l0, l1, l2, l3)));
    this->Cell.push_back(this->K);
  }
  /// The lanes set in mask (of n, voxels j, j + 1, ...) with their coordinates l0..l3[lane].
  void AddLanes(int mask, int n, std::size_t j, const double* l0, const double* l1,
    const double* l2, const double* l3)
  {
    // The set bits in order, lowest first (a loop over all n lanes mispredicts its tests).
    for (unsigned m = static_cast<unsigned>(mask) & ((1u << n) - 1u); m != 0; m &= m - 1)
    {
      const int b = __builtin_ctz(m);
      this->Add(j + b, l0[b], l1[b], l2[b], l3[b]);
    }
  }
};

/// The start coordinates of a star's voxels (per voxel, in its cell's vertex order) and the
/// residuals r (see LaneSums), in the star's voxel order.
struct StartCoords
{
  double* L[4];
  double* Res;
};

/// StartSums, voxels [j, end) one by one, voxel j in lane 0, j + 1 in lane 1, ... (j is the
/// cell's first voxel or, after the vector loop, a multiple of 4 past it).
template <int L>
inline void StartSumsScalar(const Star& s, std::size_t j, std::size_t end, const double* R,
  const double* uu, const StartCoords& sc, LaneSums& acc, EscapeList& esc)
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
    if (m < -1e-9)
    {
      esc.Add(j, l[0], l[1], l[2], l[3]);
    }
    const double r =
      l[0] * uu[0] + l[1] * uu[1] + l[2] * uu[2] + l[3] * uu[3] - static_cast<double>(s.F[j]);
    for (int i = 0; i < 4; ++i)
    {
      sc.L[i][j] = l[i];
    }
    sc.Res[j] = r;
    acc.M0[lane] += r * r;
    acc.M1[lane] += l[L] * r;
    acc.M2[lane] += l[L] * l[L];
  }
}

/// EscapeScan, voxels [j, end) one by one (see StartSumsScalar): lambda_i = lambda_i0 + c_i
/// lambda_L0, with lambda_L0 the moving vertex's start coordinates @a lv (one of sc.L).
inline void EscapeScanScalar(std::size_t j, std::size_t end, const double* c,
  const double* lv, const StartCoords& sc, EscapeList& esc)
{
  for (; j < end; ++j)
  {
    double l[4];
    for (int i = 0; i < 4; ++i)
    {
      l[i] = sc.L[i][j] + c[i] * lv[j];
    }
    const double m = std::min(std::min(l[3], l[2]), std::min(l[1], l[0]));
    if (m < -1e-9)
    {
      esc.Add(j, l[0], l[1], l[2], l[3]);
    }
  }
}

template <int L>
void StartSumsGeneric(const Star& s, std::size_t k, const double* R, const double* uu,
  const StartCoords& sc, LaneSums& acc, EscapeList& esc)
{
  StartSumsScalar<L>(s, s.Start[k], s.Start[k + 1], R, uu, sc, acc, esc);
}

void EscapeScanGeneric(const Star& s, std::size_t k, const double* c, const double* lv,
  const StartCoords& sc, EscapeList& esc)
{
  EscapeScanScalar(s.Start[k], s.Start[k + 1], c, lv, sc, esc);
}

#if defined(__SSE2__)
/// SSE2: two voxels per register, lanes 0-1 in the first, 2-3 in the second.
template <int L>
void StartSumsSSE2(const Star& s, std::size_t k, const double* R, const double* uu,
  const StartCoords& sc, LaneSums& acc, EscapeList& esc)
{
  const std::int32_t* __restrict px = s.Px.data();
  const std::int32_t* __restrict py = s.Py.data();
  const std::int32_t* __restrict pz = s.Pz.data();
  const float* __restrict fv = s.F.data();
  std::size_t j = s.Start[k];
  const std::size_t end = s.Start[k + 1];
  const CellMap2 map(R, uu);
  const __m128d tol = _mm_set1_pd(-1e-9);
  __m128d m0[2] = { _mm_setzero_pd(), _mm_setzero_pd() };
  __m128d m1[2] = { _mm_setzero_pd(), _mm_setzero_pd() };
  __m128d m2[2] = { _mm_setzero_pd(), _mm_setzero_pd() };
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
      for (int c = 0; c < 4; ++c)
      {
        _mm_storeu_pd(sc.L[c] + i, l[c]);
      }
      if (out != 0)
      {
        esc.AddLanes(out, 2, i, sc.L[0] + i, sc.L[1] + i, sc.L[2] + i, sc.L[3] + i);
      }
      const __m128d r = _mm_sub_pd(map.Value(l), Load2(fv + i));
      _mm_storeu_pd(sc.Res + i, r);
      m0[h] = _mm_add_pd(m0[h], _mm_mul_pd(r, r));
      m1[h] = _mm_add_pd(m1[h], _mm_mul_pd(l[L], r));
      m2[h] = _mm_add_pd(m2[h], _mm_mul_pd(l[L], l[L]));
    }
  }
  for (int h = 0; h < 2; ++h)
  {
    _mm_storeu_pd(acc.M0 + 2 * h, m0[h]);
    _mm_storeu_pd(acc.M1 + 2 * h, m1[h]);
    _mm_storeu_pd(acc.M2 + 2 * h, m2[h]);
  }
  StartSumsScalar<L>(s, j, end, R, uu, sc, acc, esc);
}

void EscapeScanSSE2(const Star& s, std::size_t k, const double* c, const double* lv,
  const StartCoords& sc, EscapeList& esc)
{
  std::size_t j = s.Start[k];
  const std::size_t end = s.Start[k + 1];
  const __m128d tol = _mm_set1_pd(-1e-9);
  __m128d vc[4];
  for (int i = 0; i < 4; ++i)
  {
    vc[i] = _mm_set1_pd(c[i]);
  }
  for (; j + 2 <= end; j += 2)
  {
    const __m128d v = _mm_loadu_pd(lv + j);
    __m128d l[4];
    for (int i = 0; i < 4; ++i)
    {
      l[i] = _mm_add_pd(_mm_loadu_pd(sc.L[i] + j), _mm_mul_pd(vc[i], v));
    }
    const __m128d m = _mm_min_pd(_mm_min_pd(l[0], l[1]), _mm_min_pd(l[2], l[3]));
    const int out = _mm_movemask_pd(_mm_cmplt_pd(m, tol));
    if (out != 0)
    {
      double w[4][2];
      for (int i = 0; i < 4; ++i)
      {
        _mm_storeu_pd(w[i], l[i]);
      }
      esc.AddLanes(out, 2, j, w[0], w[1], w[2], w[3]);
    }
  }
  EscapeScanScalar(j, end, c, lv, sc, esc);
}
#endif

#if defined(TETRACAST_HAVE_AVX2_KERNEL)
/// LaneSums' terms of four voxels, r^2, l r and l^2, added to the sums' lanes.
__attribute__((target("avx2"))) inline void AddLaneSums(__m256d r, __m256d l, __m256d m[3])
{
  m[0] = _mm256_add_pd(m[0], _mm256_mul_pd(r, r));
  m[1] = _mm256_add_pd(m[1], _mm256_mul_pd(l, r));
  m[2] = _mm256_add_pd(m[2], _mm256_mul_pd(l, l));
}

/// StartSums of the voxels [j, end) of a cell, four at a time, continuing the lane sums @a sums
/// (the last 1-3 voxels by StartSumsScalar, which continues from them in acc).
template <int L>
__attribute__((target("avx2"))) void StartSumsAVX2From(const Star& s, std::size_t j,
  std::size_t end, const double* R, const double* uu, const StartCoords& sc, __m256d sums[3],
  LaneSums& acc, EscapeList& esc)
{
  const std::int32_t* __restrict px = s.Px.data();
  const std::int32_t* __restrict py = s.Py.data();
  const std::int32_t* __restrict pz = s.Pz.data();
  const float* __restrict fv = s.F.data();
  const CellMap4 map(R, uu);
  const __m256d tol = _mm256_set1_pd(-1e-9);
  for (; j + 4 <= end; j += 4)
  {
    __m256d l[4];
    map.Lambdas(_mm256_cvtepi32_pd(_mm_loadu_si128(reinterpret_cast<const __m128i*>(px + j))),
      _mm256_cvtepi32_pd(_mm_loadu_si128(reinterpret_cast<const __m128i*>(py + j))),
      _mm256_cvtepi32_pd(_mm_loadu_si128(reinterpret_cast<const __m128i*>(pz + j))), l);
    const __m256d m = _mm256_min_pd(_mm256_min_pd(l[0], l[1]), _mm256_min_pd(l[2], l[3]));
    const int out = _mm256_movemask_pd(_mm256_cmp_pd(m, tol, _CMP_LT_OQ));
    for (int i = 0; i < 4; ++i)
    {
      _mm256_storeu_pd(sc.L[i] + j, l[i]);
    }
    if (out != 0)
    {
      esc.AddLanes(out, 4, j, sc.L[0] + j, sc.L[1] + j, sc.L[2] + j, sc.L[3] + j);
    }
    const __m256d f = _mm256_cvtps_pd(_mm_loadu_ps(fv + j));
    const __m256d r = _mm256_sub_pd(map.Value(l), f);
    _mm256_storeu_pd(sc.Res + j, r);
    AddLaneSums(r, l[L], sums);
  }
  _mm256_storeu_pd(acc.M0, sums[0]);
  _mm256_storeu_pd(acc.M1, sums[1]);
  _mm256_storeu_pd(acc.M2, sums[2]);
  StartSumsScalar<L>(s, j, end, R, uu, sc, acc, esc);
}

/// AVX2 (no FMA: the same roundings as the plain variant), chosen at run time.
template <int L>
__attribute__((target("avx2"))) void StartSumsAVX2(const Star& s, std::size_t k,
  const double* R, const double* uu, const StartCoords& sc, LaneSums& acc, EscapeList& esc)
{
  __m256d sums[3] = { _mm256_setzero_pd(), _mm256_setzero_pd(), _mm256_setzero_pd() };
  StartSumsAVX2From<L>(s, s.Start[k], s.Start[k + 1], R, uu, sc, sums, acc, esc);
}

__attribute__((target("avx2"))) void EscapeScanAVX2(const Star& s, std::size_t k,
  const double* c, const double* lv, const StartCoords& sc, EscapeList& esc)
{
  std::size_t j = s.Start[k];
  const std::size_t end = s.Start[k + 1];
  const __m256d tol = _mm256_set1_pd(-1e-9);
  __m256d vc[4];
  for (int i = 0; i < 4; ++i)
  {
    vc[i] = _mm256_set1_pd(c[i]);
  }
  const double* __restrict l0 = sc.L[0];
  const double* __restrict l1 = sc.L[1];
  const double* __restrict l2 = sc.L[2];
  const double* __restrict l3 = sc.L[3];
  for (; j + 4 <= end; j += 4)
  {
    const __m256d v = _mm256_loadu_pd(lv + j);
    __m256d l[4];
    l[0] = _mm256_add_pd(_mm256_loadu_pd(l0 + j), _mm256_mul_pd(vc[0], v));
    l[1] = _mm256_add_pd(_mm256_loadu_pd(l1 + j), _mm256_mul_pd(vc[1], v));
    l[2] = _mm256_add_pd(_mm256_loadu_pd(l2 + j), _mm256_mul_pd(vc[2], v));
    l[3] = _mm256_add_pd(_mm256_loadu_pd(l3 + j), _mm256_mul_pd(vc[3], v));
    const __m256d m = _mm256_min_pd(_mm256_min_pd(l[0], l[1]), _mm256_min_pd(l[2], l[3]));
    const int out = _mm256_movemask_pd(_mm256_cmp_pd(m, tol, _CMP_LT_OQ));
    if (out != 0)
    {
      double w[4][4];
      for (int i = 0; i < 4; ++i)
      {
        _mm256_storeu_pd(w[i], l[i]);
      }
      esc.AddLanes(out, 4, j, w[0], w[1], w[2], w[3]);
    }
  }
  EscapeScanScalar(j, end, c, lv, sc, esc);
}
#endif

#if defined(TETRACAST_HAVE_AVX512_KERNEL)
/// StartSumsAVX2 eight voxels at a time (AVX-512F), the last 1-7 by StartSumsAVX2From. The sums
/// stay four lanes wide and take the first four voxels, then the next four, as StartSumsAVX2
/// does: the same roundings.
template <int L>
__attribute__((target("avx2,avx512f"))) void StartSumsAVX512(const Star& s, std::size_t k,
  const double* R, const double* uu, const StartCoords& sc, LaneSums& acc, EscapeList& esc)
{
  const std::int32_t* __restrict px = s.Px.data();
  const std::int32_t* __restrict py = s.Py.data();
  const std::int32_t* __restrict pz = s.Pz.data();
  const float* __restrict fv = s.F.data();
  std::size_t j = s.Start[k];
  const std::size_t end = s.Start[k + 1];
  const CellMap8 map8(R, uu);
  const __m512d tol8 = _mm512_set1_pd(-1e-9);
  __m256d sums[3] = { _mm256_setzero_pd(), _mm256_setzero_pd(), _mm256_setzero_pd() };
  for (; j + 8 <= end; j += 8)
  {
    __m512d l[4];
    map8.Lambdas(_mm512_cvtepi32_pd(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(px + j))),
      _mm512_cvtepi32_pd(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(py + j))),
      _mm512_cvtepi32_pd(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(pz + j))), l);
    const __m512d m = _mm512_min_pd(_mm512_min_pd(l[0], l[1]), _mm512_min_pd(l[2], l[3]));
    const int out = static_cast<int>(_mm512_cmp_pd_mask(m, tol8, _CMP_LT_OQ));
    for (int i = 0; i < 4; ++i)
    {
      _mm512_storeu_pd(sc.L[i] + j, l[i]);
    }
    if (out != 0)
    {
      esc.AddLanes(out, 8, j, sc.L[0] + j, sc.L[1] + j, sc.L[2] + j, sc.L[3] + j);
    }
    const __m512d f = _mm512_cvtps_pd(_mm256_loadu_ps(fv + j));
    const __m512d r = _mm512_sub_pd(map8.Value(l), f);
    _mm512_storeu_pd(sc.Res + j, r);
    AddLaneSums(_mm512_castpd512_pd256(r), _mm512_castpd512_pd256(l[L]), sums);
    AddLaneSums(_mm512_extractf64x4_pd(r, 1), _mm512_extractf64x4_pd(l[L], 1), sums);
  }
  StartSumsAVX2From<L>(s, j, end, R, uu, sc, sums, acc, esc);
}

/// EscapeScanAVX2's step for the voxels at..at + n - 1 (lanes: their mask).
__attribute__((target("avx512f"))) inline void EscapeScan8(std::size_t at, __mmask8 lanes, int n,
  const __m512d vc[4], const double* lv, const StartCoords& sc, EscapeList& esc)
{
  const __m512d tol = _mm512_set1_pd(-1e-9);
  const __m512d v = _mm512_maskz_loadu_pd(lanes, lv + at);
  __m512d l[4];
  for (int i = 0; i < 4; ++i)
  {
    l[i] = _mm512_add_pd(_mm512_maskz_loadu_pd(lanes, sc.L[i] + at), _mm512_mul_pd(vc[i], v));
  }
  const __m512d m = _mm512_min_pd(_mm512_min_pd(l[0], l[1]), _mm512_min_pd(l[2], l[3]));
  const int out = static_cast<int>(_mm512_mask_cmp_pd_mask(lanes, m, tol, _CMP_LT_OQ));
  if (out != 0)
  {
    double w[4][8];
    for (int i = 0; i < 4; ++i)
    {
      _mm512_storeu_pd(w[i], l[i]);
    }
    esc.AddLanes(out, n, at, w[0], w[1], w[2], w[3]);
  }
}

/// EscapeScanAVX2 eight voxels at a time (AVX-512F; escapes listed in voxel order as there).
__attribute__((target("avx512f"))) void EscapeScanAVX512(const Star& s, std::size_t k,
  const double* c, const double* lv, const StartCoords& sc, EscapeList& esc)
{
  std::size_t j = s.Start[k];
  const std::size_t end = s.Start[k + 1];
  __m512d vc[4];
  for (int i = 0; i < 4; ++i)
  {
    vc[i] = _mm512_set1_pd(c[i]);
  }
  for (; j + 8 <= end; j += 8)
  {
    EscapeScan8(j, 0xFF, 8, vc, lv, sc, esc);
  }
  if (j < end)
  {
    // The last 1-7 voxels with masked loads (the lanes past the cell are never read).
    const int n = static_cast<int>(end - j);
    EscapeScan8(j, static_cast<__mmask8>((1u << n) - 1u), n, vc, lv, sc, esc);
  }
}

#endif

using StartSumsFn = void (*)(const Star&, std::size_t, const double*, const double*,
  const StartCoords&, LaneSums&, EscapeList&);
using EscapeScanFn = void (*)(
  const Star&, std::size_t, const double*, const double*, const StartCoords&, EscapeList&);

/// StartSums per local index of the moving vertex (it picks the moments' coordinate), one
/// EscapeScan (it gets that coordinate's array).
struct RelocationKernels
{
  StartSumsFn Start[4];
  EscapeScanFn Scan;
};

#if defined(TETRACAST_HAVE_AVX2_KERNEL)
const RelocationKernels KernelsAVX2 = { { StartSumsAVX2<0>, StartSumsAVX2<1>, StartSumsAVX2<2>,
                                          StartSumsAVX2<3> },
  EscapeScanAVX2 };
#endif
#if defined(TETRACAST_HAVE_AVX512_KERNEL)
const RelocationKernels KernelsAVX512 = { { StartSumsAVX512<0>, StartSumsAVX512<1>,
                                            StartSumsAVX512<2>, StartSumsAVX512<3> },
  EscapeScanAVX512 };
#endif
#if defined(__SSE2__)
const RelocationKernels KernelsSSE2 = { { StartSumsSSE2<0>, StartSumsSSE2<1>, StartSumsSSE2<2>,
                                          StartSumsSSE2<3> },
  EscapeScanSSE2 };
#endif
const RelocationKernels KernelsGeneric = { { StartSumsGeneric<0>, StartSumsGeneric<1>,
                                             StartSumsGeneric<2>, StartSumsGeneric<3> },
  EscapeScanGeneric };

/// The variant in use.
const RelocationKernels& ActiveRelocationKernels()
{
  switch (ActiveSimdKernel())
  {
#if defined(TETRACAST_HAVE_AVX512_KERNEL)
    case SimdKernel::AVX512:
      return KernelsAVX512;
#endif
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
    s.Px.resize(nv);
    s.Py.resize(nv);
    s.Pz.resize(nv);
    s.F.resize(nv);
    for (auto& l : s.L0)
    {
      l.resize(nv);
    }
    s.Res.resize(nv);
    s.R0.resize(12 * n);
    s.M.resize(3 * n);
    s.W.resize(3 * n);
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
        s.Px[j] = x;
        s.Py[j] = y;
        s.Pz[j] = z;
        s.F[j] = this->Vox.Val[id];
        ++j;
      }
    }
  }

  /// Star error with the vertex at p and its value re-fitted (and, with @a grad, its gradient
  /// with respect to p); false if a cell would be invalid. Voxels that change cell (against the
  /// partition at the start of the visit) are listed in EscJ/EscK. @a start: p is the vertex's
  /// position at the start of the visit, whose coordinates and moments this call computes (the
  /// first call of a visit); otherwise those are used (see LaneSums).
  bool Evaluate(std::int64_t v,
    const double p[3],
    Star& s,
    double& err,
    double& uStar,
    double* grad,
    bool start) const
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
    // Voxels that leave their cell (min lambda < -1e-9) are listed while the loop passes them,
    // in voxel order.
    s.EscJ.clear();
    s.EscFace.clear();
    s.EscK.clear();
    s.EscOwn.clear();
    EscapeList esc{ s.EscJ, s.EscFace, s.EscOwn };
    const StartCoords sc{ { s.L0[0].data(), s.L0[1].data(), s.L0[2].data(), s.L0[3].data() },
      s.Res.data() };
    const RelocationKernels& kernels = ActiveRelocationKernels();
    if (start)
    {
      std::copy(s.R.begin(), s.R.end(), s.R0.begin());
      for (std::size_t k = 0; k < n; ++k)
      {
        LaneSums acc;
        esc.K = static_cast<std::int32_t>(k);
        kernels.Start[s.Loc[k]](s, k, &s.R0[12 * k], &s.UU[4 * k], sc, acc, esc);
        s.M[3 * k] = (acc.M0[0] + acc.M0[2]) + (acc.M0[1] + acc.M0[3]);
        s.M[3 * k + 1] = (acc.M1[0] + acc.M1[2]) + (acc.M1[1] + acc.M1[3]);
        s.M[3 * k + 2] = (acc.M2[0] + acc.M2[2]) + (acc.M2[1] + acc.M2[3]);
      }
    }
    // Per cell: lambda_i(.; p) = lambda_i0 + c_i lambda_L0 (see LaneSums), c_i from the
    // candidate's map at the start position.
    s.Coef.resize(4 * n);
    for (std::size_t k = 0; k < n; ++k)
    {
      double* c = &s.Coef[4 * k];
      if (start)
      {
        c[0] = c[1] = c[2] = c[3] = 0.0;
        continue;
      }
      const double* R = &s.R[12 * k];
      const double qx = s.P0[0] - R[9], qy = s.P0[1] - R[10], qz = s.P0[2] - R[11];
      c[1] = R[0] * qx + R[1] * qy + R[2] * qz;
      c[2] = R[3] * qx + R[4] * qy + R[5] * qz;
      c[3] = R[6] * qx + R[7] * qy + R[8] * qz;
      c[0] = 1.0 - c[1] - c[2] - c[3];
      c[s.Loc[k]] -= 1.0;
      esc.K = static_cast<std::int32_t>(k);
      kernels.Scan(s, k, c, sc.L[s.Loc[k]], sc, esc);
    }
    // The moments of the voxels that stay in their cell, then the sums at the candidate.
    std::copy(s.M.begin(), s.M.end(), s.W.begin());
    for (std::size_t e = 0; e < s.EscJ.size(); ++e)
    {
      const std::size_t j = s.EscJ[e];
      const std::int32_t own = s.EscOwn[e];
      double* w = &s.W[3 * static_cast<std::size_t>(own)];
      const double r = s.Res[j], l = s.L0[s.Loc[own]][j];
      w[0] -= r * r;
      w[1] -= l * r;
      w[2] -= l * l;
    }
    double saa = 0.0;
    for (std::size_t k = 0; k < n; ++k)
    {
      const double* c = &s.Coef[4 * k];
      const double* uu = &s.UU[4 * k];
      const double* w = &s.W[3 * k];
      const double tau = ((c[0] * uu[0] + c[1] * uu[1]) + c[2] * uu[2]) + c[3] * uu[3];
      const double sk = 1.0 + c[s.Loc[k]];
      s.Ak[k] = sk * (w[1] + tau * w[2]);
      s.Bk[k] = sk * sk * w[2];
      saa += (w[0] + 2.0 * tau * w[1]) + tau * tau * w[2];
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
      for (const std::int32_t own : s.EscOwn)
      {
        --s.Grow[own];
      }
    }
    for (std::size_t e = 0; e < s.EscJ.size(); ++e)
    {
      // Walk across the most violated face (a few steps: the vertex moved by a fraction of its
      // shortest edge); if the walk fails, the cell the voxel lies deepest in. The first step
      // leaves the voxel's cell across the face the voxel loop found (it is outside that cell).
      const std::size_t j = s.EscJ[e];
      std::size_t kb = static_cast<std::size_t>(s.EscOwn[e]);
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

  /// Moves the voxels that left their cell at the last accepted candidate (AccJ, AccOwn, AccK)
  /// to their new cells in the cells' voxel lists (Slots, Cnt), which still hold the partition
  /// the visit started from: a changed cell keeps its other voxels in their order and gets its
  /// new ones appended in voxel order; the other cells' lists are left as they are.
  void Commit(Star& s)
  {
    const std::size_t n = s.Cells.size();
    const std::size_t m = s.AccJ.size();
    s.Changed.assign(n, 0);
    s.InIds.resize(m);
    for (std::size_t e = 0; e < m; ++e)
    {
      const std::int32_t own = s.AccOwn[e];
      // Read before any list changes.
      s.InIds[e] = this->Slots[this->Off[s.Cells[own]] + (s.AccJ[e] - s.Start[own])];
      if (s.AccK[e] != own)
      {
        s.Changed[own] = 1;
        s.Changed[s.AccK[e]] = 1;
      }
    }
    s.NewCnt.resize(n);
    // The leaving voxels, ascending, come cell by cell (cells hold consecutive ranges).
    std::size_t e = 0;
    for (std::size_t k = 0; k < n; ++k)
    {
      const std::size_t e0 = e;
      while (e < m && s.AccOwn[e] == static_cast<std::int32_t>(k))
      {
        ++e;
      }
      if (!s.Changed[k])
      {
        continue;
      }
      // The runs between the leaving voxels move up (a few percent of the voxels leave).
      std::uint32_t* slot = &this->Slots[this->Off[s.Cells[k]]];
      const std::size_t cnt = s.Start[k + 1] - s.Start[k];
      std::size_t w = 0, r = 0;
      for (std::size_t q = e0; q < e; ++q)
      {
        if (s.AccK[q] == static_cast<std::int32_t>(k))
        {
          continue; // back in its own cell: part of the run
        }
        const std::size_t c = s.AccJ[q] - s.Start[k];
        if (w != r)
        {
          std::memmove(slot + w, slot + r, (c - r) * sizeof(std::uint32_t));
        }
        w += c - r;
        r = c + 1;
      }
      if (w != r)
      {
        std::memmove(slot + w, slot + r, (cnt - r) * sizeof(std::uint32_t));
      }
      w += cnt - r;
      s.NewCnt[k] = static_cast<std::uint32_t>(w);
    }
    for (std::size_t f = 0; f < m; ++f)
    {
      const std::int32_t k = s.AccK[f];
      if (k != s.AccOwn[f])
      {
        this->Slots[this->Off[s.Cells[k]] + s.NewCnt[k]++] = s.InIds[f];
      }
    }
    for (std::size_t k = 0; k < n; ++k)
    {
      if (s.Changed[k])
      {
        this->Cnt[s.Cells[k]] = s.NewCnt[k];
      }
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
    if (s.Start.back() == 0)
    {
      return 0.0;
    }
    double p[3] = { this->Mesh.X[3 * v], this->Mesh.X[3 * v + 1], this->Mesh.X[3 * v + 2] };
    std::copy(p, p + 3, s.P0);
    double e0 = 0.0, u0 = 0.0, g[3];
    ++evals;
    if (!this->Evaluate(v, p, s, e0, u0, g, true))
    {
      return 0.0;
    }
    s.AccJ.clear();
    s.AccOwn.clear();
    s.AccK.clear();
    if (!(e0 > 1e-12 * static_cast<double>(s.Start.back())))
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
        const bool valid = this->Evaluate(v, cand, s, e, uc, gc, false);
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
          s.AccJ.swap(s.EscJ);
          s.AccOwn.swap(s.EscOwn);
          s.AccK.swap(s.EscK);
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
    Commit(s);
    std::copy(p, p + 3, &this->Mesh.X[3 * v]);
    this->U[v] = bestU;
    for (const std::int32_t t : s.Cells)
    {
      this->Dirty[t] = 1; // the stars of one colour are disjoint: no other thread writes t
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
        RangeSystem(vox, mesh.Begin[t], mesh.End[t], P, &em[10 * t], &eb[4 * t], ec[t],
          mesh.FLo[t], mesh.FHi[t]);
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
