// SPDX-License-Identifier: BSD-3-Clause
#include "TetraBisection.h"

#include "L2Fit.h"
#include "SimdKernels.h"

#include <algorithm>
#include <cmath>
#include <utility>

namespace tetracast
{
namespace detail
{

namespace
{
/// Lattice units per coarse block edge: every 3 bisection levels halve the Kuhn cube, so
/// 2^LatticeBits keeps all midpoints exact for 3 * LatticeBits levels.
constexpr int LatticeBits = 12;

/// Fit-driven priority: the fitted SSE times 2^(-FitLevelWeight * level) (see Priority()).
constexpr double FitLevelWeight = 0.2;

inline void Sort3(std::uint32_t& a, std::uint32_t& b, std::uint32_t& c)
{
  if (a > b)
  {
    std::swap(a, b);
  }
  if (b > c)
  {
    std::swap(b, c);
  }
  if (a > b)
  {
    std::swap(a, b);
  }
}

/// The 4 faces of a cell as vertex triples (face i is opposite vertex i).
inline void FaceOf(const std::int32_t* v, int i, std::uint32_t k[3])
{
  int n = 0;
  for (int j = 0; j < 4; ++j)
  {
    if (j != i)
    {
      k[n++] = static_cast<std::uint32_t>(v[j]);
    }
  }
  Sort3(k[0], k[1], k[2]);
}

/// Voxel count of a star above which its bisections run through the threading seam (partitions
/// one task per cell, then moments one task per child); below it, dispatch costs more than it
/// saves. Either way the arithmetic is the same, so the result does not depend on it.
constexpr std::uint64_t ParallelStarVoxels = 1u << 14;

/// Ranges at least this many times longer than the grid's axes sum use per-axis tables for the
/// voxel coordinates' doubles (a load instead of convert and subtract/multiply); both give the
/// same values, the tables are just cheaper once built.
constexpr std::uint32_t TableFactor = 4;

/// Per-thread scratch for the coordinate tables.
std::vector<double>& AxisTable()
{
  thread_local std::vector<double> t;
  return t;
}

/// Voxel coordinate decoding: direct (convert, then combine with the per-axis constants) or by
/// table lookups of exactly those values.
struct DirectCoords
{
  std::uint32_t MX, MY;
  int SY, SZ;
  double C[3];
  void Sub(std::uint32_t p, double& x, double& y, double& z) const
  {
    x = static_cast<int>(p & this->MX) - this->C[0];
    y = static_cast<int>((p >> this->SY) & this->MY) - this->C[1];
    z = static_cast<int>(p >> this->SZ) - this->C[2];
  }
  double Dot(std::uint32_t p) const
  {
    return this->C[0] * static_cast<int>(p & this->MX) +
      this->C[1] * static_cast<int>((p >> this->SY) & this->MY) +
      this->C[2] * static_cast<int>(p >> this->SZ);
  }
};
struct TableCoords
{
  std::uint32_t MX, MY;
  int SY, SZ;
  const double *TX, *TY, *TZ;
  void Sub(std::uint32_t p, double& x, double& y, double& z) const
  {
    x = this->TX[p & this->MX];
    y = this->TY[(p >> this->SY) & this->MY];
    z = this->TZ[p >> this->SZ];
  }
  double Dot(std::uint32_t p) const
  {
    return this->TX[p & this->MX] + this->TY[(p >> this->SY) & this->MY] +
      this->TZ[p >> this->SZ];
  }
};

/// Tables of sub ? i - c[a] : c[a] * i for every index i of every axis.
TableCoords MakeTables(const VoxelSet& vox, const double c[3], bool sub)
{
  std::vector<double>& t = AxisTable();
  const std::size_t n = static_cast<std::size_t>(vox.Dims[0]) + vox.Dims[1] + vox.Dims[2];
  if (t.size() < n)
  {
    t.resize(n);
  }
  double* out = t.data();
  TableCoords tc;
  tc.MX = vox.MaskX;
  tc.MY = vox.MaskY;
  tc.SY = vox.ShiftY;
  tc.SZ = vox.ShiftZ;
  const double* axes[3];
  for (int a = 0; a < 3; ++a)
  {
    axes[a] = out;
    for (int i = 0; i < vox.Dims[a]; ++i)
    {
      out[i] = sub ? i - c[a] : c[a] * i;
    }
    out += vox.Dims[a];
  }
  tc.TX = axes[0];
  tc.TY = axes[1];
  tc.TZ = axes[2];
  return tc;
}

DirectCoords MakeDirect(const VoxelSet& vox, const double c[3])
{
  DirectCoords dc;
  dc.MX = vox.MaskX;
  dc.MY = vox.MaskY;
  dc.SY = vox.ShiftY;
  dc.SZ = vox.ShiftZ;
  for (int a = 0; a < 3; ++a)
  {
    dc.C[a] = c[a];
  }
  return dc;
}

bool UseTables(const VoxelSet& vox, std::uint32_t b, std::uint32_t e)
{
  return e - b >=
    TableFactor * (static_cast<std::uint64_t>(vox.Dims[0]) + vox.Dims[1] + vox.Dims[2]);
}

/// Moments of the voxels [b, e) relative to org, summed in index order. Every sum is accumulated
/// voxel by voxel in that order with exactly the operations of Moments::Add, so the result is
/// bit-identical to adding the voxels one at a time;
/// the accumulators just live in registers (pairs of lanes where the compiler supports vectors:
/// lane-wise IEEE adds and multiplies round exactly like the scalar ones).
template <bool Range, typename Coords>
void AccumulateKernel(const VoxelSet& vox,
  std::uint32_t b,
  std::uint32_t e,
  const Coords& cc,
  Moments& out)
{
  Moments m;
  m.N = static_cast<double>(e - b); // N += 1.0 per voxel is exact up to 2^53
  const std::uint32_t* pos = vox.Pos.data();
  const float* val = vox.Val.data();
  float fmin = m.FMin, fmax = m.FMax;
#if (defined(__GNUC__) || defined(__clang__)) && !defined(TC_SCALAR)
  typedef double V2 __attribute__((vector_size(16)));
  // A = (x, y), B = (z, f) and the products A*A = (xx, yy), B*B = (zz, ff), A*B = (xz, yf),
  // A*(f, z) = (xf, yz), (x, z)*(y, f) = (xy, zf): every product of Moments::Add once.
  V2 aA = { 0.0, 0.0 }, aB = { 0.0, 0.0 }, aAA = { 0.0, 0.0 }, aBB = { 0.0, 0.0 },
     aAB = { 0.0, 0.0 }, aABs = { 0.0, 0.0 }, aCD = { 0.0, 0.0 };
  auto step = [&](std::uint32_t q)
  {
    double x, y, z;
    cc.Sub(pos[q], x, y, z);
    const float v = val[q];
    const double f = v;
    const V2 A = { x, y };
    const V2 B = { z, f };
    aA += A;
    aB += B;
    aAA += A * A;
    aBB += B * B;
    aAB += A * B;
    aABs += A * V2{ f, z };
    aCD += V2{ x, z } * V2{ y, f };
    if (Range)
    {
      fmin = std::min(fmin, v);
      fmax = std::max(fmax, v);
    }
  };
  for (std::uint32_t q = b; q < e; ++q)
  {
    step(q);
  }
  m.S[0] = aA[0];
  m.S[1] = aA[1];
  m.S[2] = aB[0];
  m.F = aB[1];
  m.Sxx[0] = aAA[0];
  m.Sxx[1] = aCD[0];
  m.Sxx[2] = aAB[0];
  m.Sxx[3] = aAA[1];
  m.Sxx[4] = aABs[1];
  m.Sxx[5] = aBB[0];
  m.FX[0] = aABs[0];
  m.FX[1] = aAB[1];
  m.FX[2] = aCD[1];
  m.FF = aBB[1];
#else
  double s0 = 0, s1 = 0, s2 = 0, xx = 0, xy = 0, xz = 0, yy = 0, yz = 0, zz = 0, F = 0, fx = 0,
         fy = 0, fz = 0, ff = 0;
  auto step = [&](std::uint32_t q)
  {
    double x, y, z;
    cc.Sub(pos[q], x, y, z);
    const float v = val[q];
    const double f = v;
    s0 += x;
    s1 += y;
    s2 += z;
    xx += x * x;
    xy += x * y;
    xz += x * z;
    yy += y * y;
    yz += y * z;
    zz += z * z;
    F += f;
    fx += f * x;
    fy += f * y;
    fz += f * z;
    ff += f * f;
    if (Range)
    {
      fmin = std::min(fmin, v);
      fmax = std::max(fmax, v);
    }
  };
  for (std::uint32_t q = b; q < e; ++q)
  {
    step(q);
  }
  m.S[0] = s0;
  m.S[1] = s1;
  m.S[2] = s2;
  m.Sxx[0] = xx;
  m.Sxx[1] = xy;
  m.Sxx[2] = xz;
  m.Sxx[3] = yy;
  m.Sxx[4] = yz;
  m.Sxx[5] = zz;
  m.F = F;
  m.FX[0] = fx;
  m.FX[1] = fy;
  m.FX[2] = fz;
  m.FF = ff;
#endif
  // Without the range (only the omission of empty cells uses it) the bound of all values.
  m.FMin = Range ? fmin : 0.0f;
  m.FMax = Range ? fmax : 1.0f;
  out = m;
}

#if defined(TETRACAST_HAVE_AVX2_KERNEL)
/// AccumulateKernel with four lanes (AVX2, chosen at run time; SimdKernels.h): with V = (x, y, z,
/// f) the sums of V, V*V, V*(y, z, x, f) and V*f hold every product of Moments::Add once, each
/// summed voxel by voxel in the same order, so the moments are bit-identical to the two-lane
/// kernel's (which needed one accumulator more than the registers hold: a spill to the stack in
/// the loop, the reduction's most frequent one after the relocation's).
template <bool Range, typename Coords>
__attribute__((target("avx2"))) void AccumulateKernelAVX2(const VoxelSet& vox,
  std::uint32_t b,
  std::uint32_t e,
  const Coords& cc,
  Moments& out)
{
  typedef double V4 __attribute__((vector_size(32)));
  Moments m;
  m.N = static_cast<double>(e - b);
  const std::uint32_t* pos = vox.Pos.data();
  const float* val = vox.Val.data();
  float fmin = m.FMin, fmax = m.FMax;
  V4 s1 = { 0.0, 0.0, 0.0, 0.0 }, s2 = s1, s3 = s1, s4 = s1;
  auto step = [&](std::uint32_t q)
  {
    double x, y, z;
    cc.Sub(pos[q], x, y, z);
    const float v = val[q];
    const double f = v;
    const V4 w = { x, y, z, f };
    s1 += w;
    s2 += w * w;
#if defined(__clang__)
    s3 += w * __builtin_shufflevector(w, w, 1, 2, 0, 3);
#else
    typedef long long I4 __attribute__((vector_size(32)));
    s3 += w * __builtin_shuffle(w, I4{ 1, 2, 0, 3 });
#endif
    s4 += w * V4{ f, f, f, f };
    if (Range)
    {
      fmin = std::min(fmin, v);
      fmax = std::max(fmax, v);
    }
  };
  for (std::uint32_t q = b; q < e; ++q)
  {
    step(q);
  }
  m.S[0] = s1[0];
  m.S[1] = s1[1];
  m.S[2] = s1[2];
  m.F = s1[3];
  m.Sxx[0] = s2[0];
  m.Sxx[1] = s3[0];
  m.Sxx[2] = s3[2];
  m.Sxx[3] = s2[1];
  m.Sxx[4] = s3[1];
  m.Sxx[5] = s2[2];
  m.FX[0] = s4[0];
  m.FX[1] = s4[1];
  m.FX[2] = s4[2];
  m.FF = s2[3];
  m.FMin = Range ? fmin : 0.0f;
  m.FMax = Range ? fmax : 1.0f;
  out = m;
}
#endif

/// AccumulateKernel, or its AVX2 variant where the processor has it.
template <bool Range, typename Coords>
inline void AccumulateDispatch(const VoxelSet& vox,
  std::uint32_t b,
  std::uint32_t e,
  const Coords& cc,
  Moments& out)
{
#if defined(TETRACAST_HAVE_AVX2_KERNEL)
  if (UsesAVX2(ActiveSimdKernel()))
  {
    AccumulateKernelAVX2<Range>(vox, b, e, cc, out);
    return;
  }
#endif
  AccumulateKernel<Range>(vox, b, e, cc, out);
}

/// With @a range, also the voxels' value range (FMin, FMax); without, [0, 1].
void AccumulateMoments(const VoxelSet& vox,
  std::uint32_t b,
  std::uint32_t e,
  const double org[3],
  bool range,
  Moments& out)
{
  if (UseTables(vox, b, e))
  {
    const TableCoords tc = MakeTables(vox, org, true);
    range ? AccumulateDispatch<true>(vox, b, e, tc, out)
          : AccumulateDispatch<false>(vox, b, e, tc, out);
  }
  else
  {
    const DirectCoords dc = MakeDirect(vox, org);
    range ? AccumulateDispatch<true>(vox, b, e, dc, out)
          : AccumulateDispatch<false>(vox, b, e, dc, out);
  }
}

/// Voxel ranges up to this size are partitioned stably through a scratch buffer of that many
/// voxels per thread (PartitionKernel); longer ones (the first few levels only) with the cursor
/// scan.
constexpr std::uint32_t StablePartitionVoxels = 1u << 16;

/// The other side's buffer of the stable partition, per thread (4 slots to spare for the whole
/// stores of PartitionStableAVX2).
struct PartitionScratch
{
  // Slack for the vector variants' full-width stores past the last voxel (16 lanes).
  std::vector<std::uint32_t> Pos = std::vector<std::uint32_t>(StablePartitionVoxels + 16);
  std::vector<float> Val = std::vector<float>(StablePartitionVoxels + 16);
};

/// The stable branch-free partition (PartitionKernel) of the voxels [q, e), continuing the
/// kept part at @a kept and the other side's buffer at @a other; then the other side is copied
/// behind the kept part. Returns the first index of the other side.
template <typename Coords>
std::uint32_t StablePartitionFrom(std::uint32_t* pos,
  float* val,
  std::uint32_t q,
  std::uint32_t e,
  const Coords& cc,
  double off,
  std::uint32_t kept,
  std::size_t other,
  std::uint32_t* op,
  float* ov)
{
  for (; q < e; ++q)
  {
    const std::uint32_t p = pos[q];
    const float v = val[q];
    const std::uint32_t keep = cc.Dot(p) >= off ? 1u : 0u;
    pos[kept] = p;
    val[kept] = v;
    op[other] = p;
    ov[other] = v;
    kept += keep;
    other += 1u - keep;
  }
  std::copy(op, op + other, pos + kept);
  std::copy(ov, ov + other, val + kept);
  return kept;
}

/// Partitions the voxels [b, e) in place by the plane n.x >= off, those first; returns the
/// first index of the other side. Up to StablePartitionVoxels stably (both sides keep their
/// order) and without branches on the side (half the voxels go either way: a branch
/// mispredicted half the time made the cursor scan the refinement's most expensive loop): every
/// voxel is written to the next kept slot (in place: that slot was read already) and to the
/// next slot of a scratch buffer for the other side, and only the counters advance by the side;
/// the other side is then copied behind the kept one. Longer ranges with the cursor scan (left
/// cursor keeps, right cursor receives). Either way the result depends on the range only.
template <typename Coords>
std::uint32_t PartitionKernel(
  VoxelSet& vox, std::uint32_t b, std::uint32_t e, const Coords& cc, double off)
{
  std::uint32_t* pos = vox.Pos.data();
  float* val = vox.Val.data();
  if (e - b > StablePartitionVoxels)
  {
    std::uint32_t i = b;
    std::uint32_t j = e;
    while (i < j)
    {
      if (cc.Dot(pos[i]) >= off)
      {
        ++i;
      }
      else
      {
        --j;
        std::swap(pos[i], pos[j]);
        std::swap(val[i], val[j]);
      }
    }
    return i;
  }
  PartitionScratch& s = ThreadLocal<PartitionScratch>();
  std::uint32_t* op = s.Pos.data();
  float* ov = s.Val.data();
  return StablePartitionFrom(pos, val, b, e, cc, off, b, 0, op, ov);
}

#if defined(TETRACAST_HAVE_AVX2_KERNEL)
/// For PartitionStableAVX2, per mask of the four lanes that stay: the byte shuffles that pack
/// those lanes (Keep) and the others (Other) to the front in lane order, and their number.
struct LanePacks
{
  alignas(16) std::uint8_t Keep[16][16];
  alignas(16) std::uint8_t Other[16][16];
  std::uint32_t Kept[16];
  LanePacks()
  {
    for (int m = 0; m < 16; ++m)
    {
      int k = 0, o = 0;
      for (int l = 0; l < 4; ++l)
      {
        std::uint8_t* to = (m >> l) & 1 ? &this->Keep[m][4 * k++] : &this->Other[m][4 * o++];
        for (int c = 0; c < 4; ++c)
        {
          to[c] = static_cast<std::uint8_t>(4 * l + c);
        }
      }
      this->Kept[m] = static_cast<std::uint32_t>(k);
      std::fill(&this->Keep[m][4 * k], &this->Keep[m][16], std::uint8_t(0x80)); // zero lanes
      std::fill(&this->Other[m][4 * o], &this->Other[m][16], std::uint8_t(0x80));
    }
  }
};
const LanePacks PackTables;

/// PartitionKernel's stable branch-free partition (ranges up to StablePartitionVoxels) four
/// voxels at a time: the sides from n0 x + n1 y + n2 z in four lanes, with the same products
/// summed in the same order as DirectCoords::Dot and TableCoords::Dot (no FMA), so the same
/// sides and the same order of both parts; each side's lanes packed by a byte shuffle and stored
/// whole (the lanes past the packed ones land on slots that are rewritten later: the kept
/// part's on slots already read, the other part's in the buffer, which has 4 slots to spare).
__attribute__((target("avx2"))) std::uint32_t PartitionStableAVX2(VoxelSet& vox,
  std::uint32_t b,
  std::uint32_t e,
  const double n[3],
  double off,
  std::uint32_t* op,
  float* ov)
{
  std::uint32_t* pos = vox.Pos.data();
  float* val = vox.Val.data();
  const __m128i mx = _mm_set1_epi32(static_cast<int>(vox.MaskX));
  const __m128i my = _mm_set1_epi32(static_cast<int>(vox.MaskY));
  const __m128i sy = _mm_cvtsi32_si128(vox.ShiftY);
  const __m128i sz = _mm_cvtsi32_si128(vox.ShiftZ);
  const __m256d c0 = _mm256_set1_pd(n[0]), c1 = _mm256_set1_pd(n[1]), c2 = _mm256_set1_pd(n[2]);
  const __m256d vo = _mm256_set1_pd(off);
  std::uint32_t kept = b;
  std::size_t other = 0;
  std::uint32_t q = b;
  for (; q + 4 <= e; q += 4)
  {
    const __m128i p = _mm_loadu_si128(reinterpret_cast<const __m128i*>(pos + q));
    const __m128i v = _mm_castps_si128(_mm_loadu_ps(val + q));
    const __m256d x = _mm256_cvtepi32_pd(_mm_and_si128(p, mx));
    const __m256d y = _mm256_cvtepi32_pd(_mm_and_si128(_mm_srl_epi32(p, sy), my));
    const __m256d z = _mm256_cvtepi32_pd(_mm_srl_epi32(p, sz));
    const __m256d d = _mm256_add_pd(
      _mm256_add_pd(_mm256_mul_pd(c0, x), _mm256_mul_pd(c1, y)), _mm256_mul_pd(c2, z));
    const int m = _mm256_movemask_pd(_mm256_cmp_pd(d, vo, _CMP_GE_OQ));
    const __m128i sk = _mm_load_si128(reinterpret_cast<const __m128i*>(PackTables.Keep[m]));
    const __m128i so = _mm_load_si128(reinterpret_cast<const __m128i*>(PackTables.Other[m]));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(pos + kept), _mm_shuffle_epi8(p, sk));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(val + kept), _mm_shuffle_epi8(v, sk));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(op + other), _mm_shuffle_epi8(p, so));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(ov + other), _mm_shuffle_epi8(v, so));
    kept += PackTables.Kept[m];
    other += 4 - PackTables.Kept[m];
  }
  return StablePartitionFrom(pos, val, q, e, MakeDirect(vox, n), off, kept, other, op, ov);
}

#endif

#if defined(TETRACAST_HAVE_AVX512_KERNEL)
/// PartitionStableAVX2 sixteen voxels at a time (AVX-512F): the sides packed by compressing
/// the lanes of each (no tables), the rest as the scalar kernel.
__attribute__((target("avx512f"))) std::uint32_t PartitionStableAVX512(VoxelSet& vox,
  std::uint32_t b,
  std::uint32_t e,
  const double n[3],
  double off,
  std::uint32_t* op,
  float* ov)
{
  std::uint32_t* pos = vox.Pos.data();
  float* val = vox.Val.data();
  const __m512i mx = _mm512_set1_epi32(static_cast<int>(vox.MaskX));
  const __m512i my = _mm512_set1_epi32(static_cast<int>(vox.MaskY));
  const __m128i sy = _mm_cvtsi32_si128(vox.ShiftY);
  const __m128i sz = _mm_cvtsi32_si128(vox.ShiftZ);
  const __m512d c0 = _mm512_set1_pd(n[0]), c1 = _mm512_set1_pd(n[1]), c2 = _mm512_set1_pd(n[2]);
  const __m512d vo = _mm512_set1_pd(off);
  std::uint32_t kept = b;
  std::size_t other = 0;
  std::uint32_t q = b;
  for (; q + 16 <= e; q += 16)
  {
    const __m512i p = _mm512_loadu_si512(pos + q);
    const __m512i v = _mm512_loadu_si512(val + q);
    const __m512i xi = _mm512_and_si512(p, mx);
    const __m512i yi = _mm512_and_si512(_mm512_srl_epi32(p, sy), my);
    const __m512i zi = _mm512_srl_epi32(p, sz);
    // n0 x + n1 y + n2 z of the low eight voxels, then of the high eight.
    const __m512d dl = _mm512_add_pd(
      _mm512_add_pd(_mm512_mul_pd(c0, _mm512_cvtepi32_pd(_mm512_castsi512_si256(xi))),
        _mm512_mul_pd(c1, _mm512_cvtepi32_pd(_mm512_castsi512_si256(yi)))),
      _mm512_mul_pd(c2, _mm512_cvtepi32_pd(_mm512_castsi512_si256(zi))));
    const __m512d dh = _mm512_add_pd(
      _mm512_add_pd(_mm512_mul_pd(c0, _mm512_cvtepi32_pd(_mm512_extracti64x4_epi64(xi, 1))),
        _mm512_mul_pd(c1, _mm512_cvtepi32_pd(_mm512_extracti64x4_epi64(yi, 1)))),
      _mm512_mul_pd(c2, _mm512_cvtepi32_pd(_mm512_extracti64x4_epi64(zi, 1))));
    const int m = static_cast<int>(_mm512_cmp_pd_mask(dl, vo, _CMP_GE_OQ)) |
      (static_cast<int>(_mm512_cmp_pd_mask(dh, vo, _CMP_GE_OQ)) << 8);
    const __mmask16 keep = static_cast<__mmask16>(m);
    const __mmask16 rest = static_cast<__mmask16>(~m);
    _mm512_storeu_si512(pos + kept, _mm512_maskz_compress_epi32(keep, p));
    _mm512_storeu_si512(val + kept, _mm512_maskz_compress_epi32(keep, v));
    _mm512_storeu_si512(op + other, _mm512_maskz_compress_epi32(rest, p));
    _mm512_storeu_si512(ov + other, _mm512_maskz_compress_epi32(rest, v));
    const int k = __builtin_popcount(static_cast<unsigned>(m));
    kept += static_cast<std::uint32_t>(k);
    other += static_cast<std::size_t>(16 - k);
  }
  return StablePartitionFrom(pos, val, q, e, MakeDirect(vox, n), off, kept, other, op, ov);
}
#endif

std::uint32_t PartitionRange(
  VoxelSet& vox, std::uint32_t b, std::uint32_t e, const double n[3], double off)
{
#if defined(TETRACAST_HAVE_AVX512_KERNEL)
  if (e - b <= StablePartitionVoxels && ActiveSimdKernel() == SimdKernel::AVX512)
  {
    PartitionScratch& s = ThreadLocal<PartitionScratch>();
    return PartitionStableAVX512(vox, b, e, n, off, s.Pos.data(), s.Val.data());
  }
#endif
#if defined(TETRACAST_HAVE_AVX2_KERNEL)
  if (e - b <= StablePartitionVoxels && UsesAVX2(ActiveSimdKernel()))
  {
    PartitionScratch& s = ThreadLocal<PartitionScratch>();
    return PartitionStableAVX2(vox, b, e, n, off, s.Pos.data(), s.Val.data());
  }
#endif
  // n0 x + n1 y + n2 z, evaluated left to right from the same products either way.
  return UseTables(vox, b, e) ? PartitionKernel(vox, b, e, MakeTables(vox, n, false), off)
                              : PartitionKernel(vox, b, e, MakeDirect(vox, n), off);
}
} // namespace

void RangeMoments(const VoxelSet& vox,
  std::uint32_t b,
  std::uint32_t e,
  const double org[3],
  Moments& out)
{
  AccumulateMoments(vox, b, e, org, true, out);
}

void RangeSystem(const VoxelSet& vox,
  std::uint32_t b,
  std::uint32_t e,
  const double* const P[4],
  double M[10],
  double B[4],
  double& C,
  float& lo,
  float& hi)
{
  Moments m;
  RangeMoments(vox, b, e, P[0], m);
  if (!ElementSystem(m, P, M, B, C))
  {
    std::fill(M, M + 10, 0.0);
    std::fill(B, B + 4, 0.0);
  }
  lo = m.FMin;
  hi = m.FMax;
}

//------------------------------------------------------------------------------------------------
bool BisectionMesh::Build(const VolumeGrid& grid,
  const int nb[3],
  double fmin,
  double invRange,
  VoxelSet& vox,
  const ParallelFor& pf,
  bool valueRanges)
{
  this->Vox = &vox;
  this->Ranges = valueRanges;
  this->PF = pf ? &pf : nullptr;
  const int* d = grid.Dims;
  double h[3];
  for (int a = 0; a < 3; ++a)
  {
    h[a] = static_cast<double>(d[a] - 1) / nb[a];
    this->Scale[a] = h[a] / static_cast<double>(1 << LatticeBits);
  }

  // Vertices of the block grid.
  const int nv[3] = { nb[0] + 1, nb[1] + 1, nb[2] + 1 };
  const std::size_t nverts = static_cast<std::size_t>(nv[0]) * nv[1] * nv[2];
  this->L.resize(3 * nverts);
  this->X.resize(3 * nverts);
  this->Value.assign(nverts, 0.0);
  for (int k = 0; k < nv[2]; ++k)
  {
    for (int j = 0; j < nv[1]; ++j)
    {
      for (int i = 0; i < nv[0]; ++i)
      {
        const std::size_t id = i + static_cast<std::size_t>(nv[0]) * (j + nv[1] * k);
        const int ijk[3] = { i, j, k };
        for (int a = 0; a < 3; ++a)
        {
          this->L[3 * id + a] = ijk[a] << LatticeBits;
          // The last layer is placed exactly on the box face.
          this->X[3 * id + a] =
            ijk[a] == nb[a] ? static_cast<double>(d[a] - 1) : this->L[3 * id + a] * this->Scale[a];
        }
      }
    }
  }

  // 6 Kuhn cells per block: x0 = block corner 000, x_i = x_(i-1) + e_perm(i-1), x3 = corner 111.
  static const int Perm[6][3] = {
    { 0, 1, 2 }, { 0, 2, 1 }, { 1, 0, 2 }, { 1, 2, 0 }, { 2, 0, 1 }, { 2, 1, 0 }
  };
  const std::int64_t nblocks = static_cast<std::int64_t>(nb[0]) * nb[1] * nb[2];
  this->Cells.clear();
  this->Cells.resize(6 * nblocks);
  for (std::int64_t b = 0; b < nblocks; ++b)
  {
    const int bi = static_cast<int>(b % nb[0]);
    const int bj = static_cast<int>((b / nb[0]) % nb[1]);
    const int bk = static_cast<int>(b / (static_cast<std::int64_t>(nb[0]) * nb[1]));
    for (int p = 0; p < 6; ++p)
    {
      Cell& c = this->Cells[6 * b + p];
      int cur[3] = { bi, bj, bk };
      c.V[0] = static_cast<std::int32_t>(cur[0] + nv[0] * (cur[1] + nv[1] * cur[2]));
      for (int s = 0; s < 3; ++s)
      {
        ++cur[Perm[p][s]];
        c.V[s + 1] = static_cast<std::int32_t>(cur[0] + nv[0] * (cur[1] + nv[1] * cur[2]));
      }
      c.Tag = 3;
      c.Level = 0;
      c.Derived = 0;
      c.Version = 0;
      c.Begin = c.End = 0;
      c.Est = 0.0;
      c.Fit = 0.0;
    }
  }

  // Voxel ownership: the Kuhn cell containing u (local block coordinates in [0,1]^3) is the one
  // whose permutation sorts u in decreasing order; ties lie on shared faces, any choice is valid.
  // The per-axis block index and local coordinate only depend on the index along that axis:
  // tabulate them once (the same divisions, so the same values as computing them per voxel).
  std::vector<int> blkTab[3];
  std::vector<double> uTab[3];
  for (int a = 0; a < 3; ++a)
  {
    blkTab[a].resize(d[a]);
    uTab[a].resize(d[a]);
    for (int i = 0; i < d[a]; ++i)
    {
      const double t = i / h[a];
      blkTab[a][i] = std::min(nb[a] - 1, static_cast<int>(t));
      uTab[a][i] = t - blkTab[a][i];
    }
  }
  // With j and k fixed along a row only u[0] varies: the block base and the order of u[1], u[2]
  // are per row. The position of axis 0 in the order (u decreasing, lower axis first on ties)
  // then gives the permutation's index o[0] * 2 + (o[1] > o[2]) directly.
  struct Row
  {
    std::int64_t Base;
    double U1, U2;
    bool R12;
  };
  auto rowOf = [&](int j, int k) -> Row
  {
    Row r;
    r.Base = 6 * static_cast<std::int64_t>(nb[0]) * (blkTab[1][j] + nb[1] * blkTab[2][k]);
    r.U1 = uTab[1][j];
    r.U2 = uTab[2][k];
    r.R12 = r.U1 >= r.U2;
    return r;
  };
  auto cellOf = [&](const Row& r, int i) -> std::int64_t
  {
    const double u0 = uTab[0][i];
    const bool b01 = u0 >= r.U1, b02 = u0 >= r.U2;
    const int pidx = b01 && b02 ? (r.R12 ? 0 : 1) : (!b01 && !b02 ? (r.R12 ? 3 : 5) : (b01 ? 4 : 2));
    return r.Base + 6 * blkTab[0][i] + pidx;
  };

  // Counting sort of the finite voxels by cell, stable in grid order: count per slab chunk (in
  // parallel), prefix over (cell, chunk) in that order, fill every chunk from its own offsets (in
  // parallel). Integer counts and disjoint writes: the order is the serial one for any split.
  // Values are normalised once here so that all sums below work on [0,1] data regardless of the
  // input's range.
  const std::size_t ncells = this->Cells.size();
  const std::int64_t nchunks = std::min<std::int64_t>(d[2], 64);
  std::vector<std::uint32_t> count(static_cast<std::size_t>(nchunks) * ncells, 0);
  const float* f = grid.Values;
  // Both passes visit the finite voxels of one z-slab chunk in the same (serial) order.
  auto forFiniteVoxels = [&](std::int64_t c, auto&& visit)
  {
    const int k0 = static_cast<int>(d[2] * c / nchunks);
    const int k1 = static_cast<int>(d[2] * (c + 1) / nchunks);
    for (int k = k0; k < k1; ++k)
    {
      for (int j = 0; j < d[1]; ++j)
      {
        const float* row =
          f + static_cast<std::size_t>(d[0]) * (j + static_cast<std::size_t>(d[1]) * k);
        const Row r = rowOf(j, k);
        for (int i = 0; i < d[0]; ++i)
        {
          if (std::isfinite(row[i]))
          {
            visit(i, j, k, cellOf(r, i), row[i]);
          }
        }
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
        std::uint32_t* cnt = &count[c * ncells];
        forFiniteVoxels(c, [&](int, int, int, std::size_t cell, float) { ++cnt[cell]; });
      }
    });
  const std::uint32_t nfinite = ChunkOffsets(count,
    ncells,
    nchunks,
    [&](std::size_t cell, std::uint32_t begin, std::uint32_t end)
    {
      this->Cells[cell].Begin = begin;
      this->Cells[cell].End = end;
    });
  if (nfinite == 0)
  {
    return false;
  }
  vox.Pos.resize(nfinite);
  vox.Val.resize(nfinite);
  RunFor(pf,
    nchunks,
    1,
    [&](std::int64_t c0, std::int64_t c1)
    {
      for (std::int64_t c = c0; c < c1; ++c)
      {
        std::uint32_t* at = &count[c * ncells];
        forFiniteVoxels(c,
          [&](int i, int j, int k, std::size_t cell, float value)
          {
            const std::uint32_t q = at[cell]++;
            vox.Pos[q] = static_cast<std::uint32_t>(i) |
              (static_cast<std::uint32_t>(j) << vox.ShiftY) |
              (static_cast<std::uint32_t>(k) << vox.ShiftZ);
            vox.Val[q] = NormalisedVoxel(value, fmin, invRange);
          });
      }
    });

  // Moments of the coarse cells (independent per cell, so any split gives the same sums).
  RunFor(pf,
    static_cast<std::int64_t>(this->Cells.size()),
    1,
    [&](std::int64_t b, std::int64_t e)
    {
      for (std::int64_t c = b; c < e; ++c)
      {
        Cell& cell = this->Cells[c];
        AccumulateMoments(
          vox, cell.Begin, cell.End, &this->X[3 * cell.V[0]], this->Ranges, cell.M);
        cell.Est = LocalBestFitSSE(cell.M);
      }
    });

  // Neighbours of the coarse cells (at most 48): their faces sorted by vertex triple, equal
  // triples paired.
  this->Broken = false;
  struct FaceKey
  {
    std::uint32_t K[3];
    std::int32_t Slot; // 4 * cell + face
    bool operator<(const FaceKey& o) const
    {
      return std::lexicographical_compare(this->K, this->K + 3, o.K, o.K + 3) ||
        (std::equal(this->K, this->K + 3, o.K) && this->Slot < o.Slot);
    }
  };
  std::vector<FaceKey> faces(4 * ncells);
  for (std::size_t c = 0; c < ncells; ++c)
  {
    for (int i = 0; i < 4; ++i)
    {
      FaceKey& f = faces[4 * c + i];
      FaceOf(this->Cells[c].V, i, f.K);
      f.Slot = static_cast<std::int32_t>(4 * c + i);
    }
  }
  std::sort(faces.begin(), faces.end());
  this->Nbr.assign(4 * ncells, -1);
  for (std::size_t q = 0; q < faces.size();)
  {
    std::size_t r = q + 1;
    while (r < faces.size() && std::equal(faces[q].K, faces[q].K + 3, faces[r].K))
    {
      ++r;
    }
    if (r - q == 2)
    {
      this->Nbr[faces[q].Slot] = faces[q + 1].Slot / 4;
      this->Nbr[faces[q + 1].Slot] = faces[q].Slot / 4;
    }
    else if (r - q > 2)
    {
      this->Broken = true; // a face of three cells: not a conforming mesh
    }
    q = r;
  }
  this->Queue.Clear();
  return true;
}

//------------------------------------------------------------------------------------------------
bool BisectionMesh::Refinable(const Cell& c) const
{
  // The local best fit needs 4 voxels; the continuous fit also improves cells with fewer (their
  // neighbours determine the values), down to the level limit.
  const std::uint32_t minVoxels = this->Ctl->FitDriven ? 1 : 4;
  if (c.Level >= this->Ctl->MaxLevel || c.End - c.Begin < minVoxels)
  {
    return false;
  }
  // Below this the local fit is exact up to rounding (constant or linear data): refining is
  // pointless. The bound is relative to the voxel count because the centred sums carry
  // rounding of that order.
  const double e = this->Ctl->FitDriven ? c.Fit : c.Est;
  if (!(e > 1e-13 * (c.End - c.Begin)))
  {
    return false;
  }
  if (this->Empty(c))
  {
    return false; // empty region: no need to resolve it, it will be dropped
  }
  return true;
}

void BisectionMesh::Push(std::int32_t t)
{
  const Cell& c = this->Cells[t];
  if (this->Refinable(c))
  {
    this->Queue.push(QItem{ this->Priority(c), t, c.Version });
  }
}

bool BisectionMesh::Dropped(const Cell& c, const Control& ctl) const
{
  if (!ctl.OmitEmpty || !this->ValuesFitted)
  {
    return false;
  }
  double u[4];
  for (int i = 0; i < 4; ++i)
  {
    u[i] = this->Value[static_cast<std::size_t>(c.V[i])];
  }
  return DroppedCell(c.M.FMin, c.M.FMax, u, ctl.KeepLo, ctl.KeepHi);
}

bool BisectionMesh::Empty(const Cell& c) const
{
  return this->Ctl && this->Ctl->OmitEmpty &&
    OutsideKeep(c.M.FMin, c.M.FMax, this->Ctl->KeepLo, this->Ctl->KeepHi);
}

void BisectionMesh::Plane(const Cell& c, const double* z, double n[3], double& off) const
{
  // The bisecting plane contains the edge midpoint z and the two vertices off the refinement
  // edge; it separates x0 from xk.
  int u = -1, w = -1;
  for (int i = 1; i < 4; ++i)
  {
    if (i != c.Tag)
    {
      (u < 0 ? u : w) = i;
    }
  }
  const double* P0 = &this->X[3 * c.V[0]];
  const double* PU = &this->X[3 * c.V[u]];
  const double* PW = &this->X[3 * c.V[w]];
  const double e1[3] = { PU[0] - z[0], PU[1] - z[1], PU[2] - z[2] };
  const double e2[3] = { PW[0] - z[0], PW[1] - z[1], PW[2] - z[2] };
  n[0] = e1[1] * e2[2] - e1[2] * e2[1];
  n[1] = e1[2] * e2[0] - e1[0] * e2[2];
  n[2] = e1[0] * e2[1] - e1[1] * e2[0];
  if (n[0] * (P0[0] - z[0]) + n[1] * (P0[1] - z[1]) + n[2] * (P0[2] - z[2]) < 0.0)
  {
    n[0] = -n[0];
    n[1] = -n[1];
    n[2] = -n[2];
  }
  off = n[0] * z[0] + n[1] * z[1] + n[2] * z[2];
}

double BisectionMesh::Priority(const Cell& c) const
{
  if (this->Ctl && this->Ctl->FitDriven)
  {
    // The fitted SSE weighted by volume^0.2 (2^-0.2 per level): a cell's error under the fit
    // includes the noise of its voxels, which no refinement removes and which makes up more of
    // the error of small cells; the weight favours the larger cells, whose error is more likely
    // structure. Measured (ratio of the RMS error to uniform downsampling at equal count, with 3
    // flip rounds and 1 relocation sweep; weights 2^-0.1 / 2^-0.2 / 2^-0.35 per level): MRI 46k
    // 0.541 -> 0.536 / 0.530 / 0.532, 208k 0.427 -> 0.421 / 0.415 / 0.412, CT head 46k 0.518 ->
    // 0.512 / 0.509 / 0.505, 112k 0.384 -> 0.378 / 0.372 / 0.368; at 1.6k-13k within +-0.01
    // (the finer weights lose up to 0.01 on MRI 1.6k); 2^+0.1 (favouring small cells) is worse
    // throughout. A cell's fitted SSE minus 0.5x or 1x its local best-fit SSE (discounting what
    // a linear function on the cell alone cannot fit) was worse too (MRI 46k 0.549 / 0.554).
    return c.Fit * std::exp2(-FitLevelWeight * c.Level);
  }
  // Largest local error first (Binev/DeVore greedy). A one-level lookahead gain (error minus the
  // children's errors) was measured too: it changed the RMS error by < 1% on the benchmark data
  // and cost a second plane test per voxel, so the plain error is used.
  return c.Est;
}

std::int64_t BisectionMesh::CountedCells(const Control& c) const
{
  if (!c.OmitEmpty || !this->ValuesFitted)
  {
    return this->NumberOfCells();
  }
  std::int64_t n = 0;
  for (const Cell& cell : this->Cells)
  {
    n += this->Dropped(cell, c) ? 0 : 1;
  }
  return n;
}

double BisectionMesh::TotalEst() const
{
  double s = 0.0;
  for (const Cell& c : this->Cells)
  {
    s += this->Eff(c);
  }
  return s;
}

int BisectionMesh::DeepestLevel() const
{
  int l = 0;
  for (const Cell& c : this->Cells)
  {
    l = std::max(l, static_cast<int>(c.Level));
  }
  return l;
}

BisectionMesh::Stop BisectionMesh::Refine(const Control& ctl)
{
  if (ctl.OmitEmpty && !this->Ranges)
  {
    return Stop::Failed; // the emptiness test needs the value ranges (see Build)
  }
  this->Ctl = &ctl;
  // Rebuild the queue: MaxLevel and the emptiness rule may differ from the previous call.
  this->Queue.Clear();
  this->Queue.Reserve(this->Cells.size() + 1024);
  for (std::size_t t = 0; t < this->Cells.size(); ++t)
  {
    this->Push(static_cast<std::int32_t>(t));
  }
  this->TotalEstAcc = this->TotalEst();
  this->Counted = this->CountedCells(ctl);
  const double est0 = this->TotalEstAcc;
  const std::int64_t n0 = this->Counted;
  std::int64_t iter = 0;
  Stop result = Stop::Exhausted;
  while (true)
  {
    if (this->Broken)
    {
      result = Stop::Failed;
      break;
    }
    if (ctl.MaxTets > 0 && this->Counted >= ctl.MaxTets)
    {
      result = Stop::Count;
      break;
    }
    if (this->TotalEstAcc <= ctl.StopSSE)
    {
      // The running sum drifts by rounding; confirm with an exact sum before stopping.
      this->TotalEstAcc = this->TotalEst();
      if (this->TotalEstAcc <= ctl.StopSSE)
      {
        result = Stop::Error;
        break;
      }
    }
    if ((++iter & 31) == 0 && ctl.Mon)
    {
      if (ctl.Mon->Aborted())
      {
        result = Stop::Aborted;
        break;
      }
      // Progress: the larger of the count fraction and the (log) error fraction.
      double frac = 0.0;
      if (ctl.MaxTets > n0)
      {
        frac = static_cast<double>(this->Counted - n0) / static_cast<double>(ctl.MaxTets - n0);
      }
      if (ctl.StopSSE > 0.0 && est0 > ctl.StopSSE && this->TotalEstAcc > 0.0)
      {
        frac = std::max(frac,
          std::log(est0 / std::max(this->TotalEstAcc, ctl.StopSSE)) / std::log(est0 / ctl.StopSSE));
      }
      ctl.Mon->Progress(ctl.Progress0 + (ctl.Progress1 - ctl.Progress0) * std::min(1.0, frac));
    }
    bool found = false;
    while (!this->Queue.empty())
    {
      const QItem q = this->Queue.top();
      this->Queue.pop();
      if (this->Cells[q.T].Version == q.Ver)
      {
        found = true;
        this->RefineCell(q.T, 0);
        break;
      }
    }
    if (!found)
    {
      result = Stop::Exhausted;
      break;
    }
  }
  this->Ctl = nullptr;
  this->Queue = RefineQueue(); // not held through the passes that follow
  return result;
}

bool BisectionMesh::CollectStar(std::int32_t t,
  std::int32_t a,
  std::int32_t b,
  std::vector<std::int32_t>& star)
{
  star.clear();
  star.push_back(t);
  int others[2]; // the positions in t of the two vertices off the edge
  int n = 0;
  for (int i = 0; i < 4; ++i)
  {
    const std::int32_t v = this->Cells[t].V[i];
    if (v != a && v != b)
    {
      others[n++] = i;
    }
  }
  if (n != 2)
  {
    return false;
  }
  // Walk around the edge through the faces (a, b, third): the face of cur opposite its
  // position `opp`; a closed walk returns to t, an open one (edge on the boundary) is completed
  // by walking the other way from t.
  for (int dir = 0; dir < 2; ++dir)
  {
    std::int32_t cur = t;
    std::int32_t third = this->Cells[t].V[others[dir]];
    int opp = others[1 - dir];
    for (int guard = 0; guard < 256; ++guard)
    {
      const std::int32_t nb = this->Nbr[4 * static_cast<std::size_t>(cur) + opp];
      if (nb < 0)
      {
        break;
      }
      if (nb == t)
      {
        return dir == 0;
      }
      star.push_back(nb);
      // In nb: a, b, third (the face crossed) and the new vertex q; the next face is (a, b, q),
      // opposite third.
      const std::int32_t* nv = this->Cells[nb].V;
      int onEdge = 0, at = -1, q = -1;
      for (int i = 0; i < 4; ++i)
      {
        if (nv[i] == a || nv[i] == b)
        {
          ++onEdge;
        }
        else if (nv[i] == third)
        {
          at = i;
        }
        else
        {
          q = i;
        }
      }
      if (onEdge != 2 || at < 0 || q < 0)
      {
        return false; // the table does not match the cells
      }
      cur = nb;
      third = nv[q];
      opp = at;
      if (guard == 255)
      {
        return false;
      }
    }
  }
  return true;
}

void BisectionMesh::RefineCell(std::int32_t t, int depth)
{
  if (depth > 100)
  {
    // Cannot happen for a Kuhn mesh (bounded by the level difference); refuse rather than
    // recurse without end if the invariants were ever broken.
    this->Broken = true;
    return;
  }
  if (static_cast<std::size_t>(depth) >= this->Stars.size())
  {
    this->Stars.resize(depth + 1);
  }
  const std::uint32_t ver = this->Cells[t].Version;
  while (!this->Broken && this->Cells[t].Version == ver)
  {
    const Cell& c = this->Cells[t];
    const std::int32_t a = c.V[0];
    const std::int32_t b = c.V[c.Tag];
    std::vector<std::int32_t>& star = this->Stars[depth];
    if (!this->CollectStar(t, a, b, star))
    {
      this->Broken = true;
      return;
    }
    std::int32_t bad = -1;
    for (std::int32_t s : star)
    {
      const Cell& cs = this->Cells[s];
      const std::int32_t sa = cs.V[0];
      const std::int32_t sb = cs.V[cs.Tag];
      if (!((sa == a && sb == b) || (sa == b && sb == a)))
      {
        bad = s;
        break;
      }
    }
    if (bad >= 0)
    {
      this->RefineCell(bad, depth + 1);
      continue;
    }
    // The whole star shares the refinement edge: bisect it at one new midpoint.
    const std::int32_t m = static_cast<std::int32_t>(this->Value.size());
    for (int ax = 0; ax < 3; ++ax)
    {
      const std::int32_t lm = (this->L[3 * a + ax] + this->L[3 * b + ax]) / 2;
      this->L.push_back(lm);
    }
    for (int ax = 0; ax < 3; ++ax)
    {
      this->X.push_back(0.5 * (this->X[3 * a + ax] + this->X[3 * b + ax]));
    }
    this->Value.push_back(0.5 * (this->Value[a] + this->Value[b]));
    // Copy: BisectStar appends cells, and the star buffer of this depth is reused below us.
    const std::size_t ns = star.size();
    std::int32_t local[64];
    const std::size_t nl = std::min<std::size_t>(ns, 64);
    std::copy(star.begin(), star.begin() + nl, local);
    if (ns > 64)
    {
      this->Broken = true;
      return;
    }
    this->BisectStar(local, nl, m);
  }
}

void BisectionMesh::PrepareSplit(std::int32_t t, std::int32_t m, Split& sp) const
{
  const Cell& p = this->Cells[t];
  const int k = p.Tag;
  sp.T = t;
  Cell& c1 = sp.C1;
  Cell& c2 = sp.C2;
  c1 = p;
  c2 = p;
  c1.V[k] = m;
  for (int i = 0; i < k; ++i)
  {
    c2.V[i] = p.V[i + 1];
  }
  c2.V[k] = m;
  c1.Tag = c2.Tag = static_cast<std::uint8_t>(k > 1 ? k - 1 : 3);
  c1.Level = c2.Level = static_cast<std::uint8_t>(p.Level + 1);
  c1.Version = p.Version + 1;
  c2.Version = 0;
  this->Plane(p, &this->X[3 * m], sp.Nrm, sp.Off);
  for (int a = 0; a < 3; ++a)
  {
    sp.Org[0][a] = this->X[3 * c1.V[0] + a];
    sp.Org[1][a] = this->X[3 * c2.V[0] + a];
  }
}

void BisectionMesh::BisectStar(const std::int32_t* star, std::size_t n, std::int32_t m)
{
  // Voxels on x0's side of the bisecting plane go to T1 (which keeps x0), the others to T2;
  // points on the plane go to T1 (both children contain them, any choice is valid). Moments are
  // accumulated in each child's frame (its vertex 0). The star's cells own disjoint voxel
  // ranges, so their partitions, and then the moments of their children, are independent tasks;
  // the mesh bookkeeping (neighbours, queue, running error) follows serially in star order.
  this->Splits.resize(n);
  std::uint64_t voxels = 0;
  for (std::size_t s = 0; s < n; ++s)
  {
    this->PrepareSplit(star[s], m, this->Splits[s]);
    voxels += this->Splits[s].C1.End - this->Splits[s].C1.Begin;
  }
  // The cells across the parents' faces opposite x0 (outside the star, anywhere in the mesh)
  // get T2 below: their entries requested now, so that the loads overlap with the voxel work.
  const std::int32_t firstNew = static_cast<std::int32_t>(this->Cells.size());
  for (std::size_t s = 0; s < n; ++s)
  {
    Split& sp = this->Splits[s];
    sp.T2 = firstNew + static_cast<std::int32_t>(s);
    std::copy_n(&this->Nbr[4 * static_cast<std::size_t>(sp.T)], 4, sp.PN);
    if (sp.PN[0] >= 0)
    {
      __builtin_prefetch(&this->Nbr[4 * static_cast<std::size_t>(sp.PN[0])]);
    }
  }
  VoxelSet& vox = *this->Vox;
  auto partition = [&](std::int64_t b, std::int64_t e)
  {
    for (std::int64_t s = b; s < e; ++s)
    {
      Split& sp = this->Splits[s];
      sp.Mid = PartitionRange(vox, sp.C1.Begin, sp.C1.End, sp.Nrm, sp.Off);
    }
  };
  auto moments = [&](std::int64_t b, std::int64_t e)
  {
    for (std::int64_t q = b; q < e; ++q)
    {
      Split& sp = this->Splits[q / 2];
      if (q % 2 == 0)
      {
        AccumulateMoments(vox, sp.C1.Begin, sp.Mid, sp.Org[0], this->Ranges, sp.C1.M);
      }
      else
      {
        AccumulateMoments(vox, sp.Mid, sp.C2.End, sp.Org[1], this->Ranges, sp.C2.M);
      }
      sp.C1.Derived = sp.C2.Derived = 0;
    }
  };
  // Without value ranges (which do not subtract), the moments of the child with more voxels are
  // its parent's less its sibling's, moved to its origin: half the voxel work of a split. Only
  // from a parent whose own moments were summed, so that the rounding of a subtraction never
  // carries on to a grandchild (a chain of them would leave the moments of small cells, and
  // their error estimates, with the rounding of their large ancestors'): two thirds of the
  // splits then subtract. Measured (callgrind, one thread, the 256^3 wavelet to 200k): 73.5 ->
  // 69.9 billion instructions in the whole reduction, the same final mesh (the same relocation
  // moves and errors); CT head, MRI and Colin27 at 12.5k and 200k the same ratios to uniform.
  auto derived = [&](std::int64_t b, std::int64_t e)
  {
    for (std::int64_t q = b; q < e; ++q)
    {
      Split& sp = this->Splits[q];
      const Cell& p = this->Cells[sp.T];
      if (p.Derived)
      {
        AccumulateMoments(vox, sp.C1.Begin, sp.Mid, sp.Org[0], false, sp.C1.M);
        AccumulateMoments(vox, sp.Mid, sp.C2.End, sp.Org[1], false, sp.C2.M);
        sp.C1.Derived = sp.C2.Derived = 0;
        continue;
      }
      const bool first = sp.Mid - sp.C1.Begin <= sp.C2.End - sp.Mid; // sum the smaller child
      Cell& summed = first ? sp.C1 : sp.C2;
      Cell& rest = first ? sp.C2 : sp.C1;
      const double* os = sp.Org[first ? 0 : 1];
      const double* orest = sp.Org[first ? 1 : 0];
      AccumulateMoments(vox, first ? sp.C1.Begin : sp.Mid, first ? sp.Mid : sp.C2.End, os, false,
        summed.M);
      const double* op = &this->X[3 * static_cast<std::size_t>(p.V[0])];
      double dp[3], ds[3];
      for (int a = 0; a < 3; ++a)
      {
        dp[a] = orest[a] - op[a];
        ds[a] = orest[a] - os[a];
      }
      Moments m = p.M, sm = summed.M;
      m.MoveOrigin(dp);
      sm.MoveOrigin(ds);
      m -= sm;
      if (!(m.N > 0.0))
      {
        m = Moments();
      }
      m.FMin = 0.0f; // the bound of all values, as AccumulateMoments gives it without ranges
      m.FMax = 1.0f;
      rest.M = m;
      summed.Derived = 0;
      rest.Derived = 1;
    }
  };
  const std::int64_t ns = static_cast<std::int64_t>(n);
  if (this->PF && voxels >= ParallelStarVoxels)
  {
    (*this->PF)(ns, 1, partition);
    if (this->Ranges)
    {
      (*this->PF)(2 * ns, 1, moments);
    }
    else
    {
      (*this->PF)(ns, 1, derived);
    }
  }
  else
  {
    partition(0, ns);
    this->Ranges ? moments(0, 2 * ns) : derived(0, ns);
  }

  for (std::size_t s = 0; s < n; ++s)
  {
    Split& sp = this->Splits[s];
    const std::int32_t t = sp.T;
    const Cell& p = this->Cells[t];
    Cell& c1 = sp.C1;
    Cell& c2 = sp.C2;
    c1.End = sp.Mid;
    c2.Begin = sp.Mid;
    c1.Est = LocalBestFitSSE(c1.M);
    c2.Est = LocalBestFitSSE(c2.M);
    if (this->Ctl && this->Ctl->FitDriven)
    {
      // The midpoint's value is its edge average, so the children carry the parent's linear
      // function until the next fit: their error under it is the parent's error, split.
      c1.Fit = this->InheritedSSE(c1);
      c2.Fit = this->InheritedSSE(c2);
    }
    this->TotalEstAcc += this->Eff(c1) + this->Eff(c2) - this->Eff(p);
    if (this->Ctl)
    {
      const Control& cc = *this->Ctl;
      this->Counted += (this->Dropped(c1, cc) ? 0 : 1) + (this->Dropped(c2, cc) ? 0 : 1) -
        (this->Dropped(p, cc) ? 0 : 1);
    }

    // Neighbours (x0 = a, xk = b): T1 keeps the parent's across the face opposite xk (the cell
    // there keeps pointing to t), T2 takes the one across the face opposite x0 (that cell is
    // told), the children share their new face, and across the parent's two faces containing
    // the refinement edge lie the children of star members that contain a (for T1) or b (T2).
    const int k = p.Tag;
    const std::int32_t t2 = sp.T2;
    const std::int32_t a = p.V[0];
    const std::int32_t b = p.V[k];
    auto childWith = [&](std::int32_t y, std::int32_t x) -> std::int32_t
    {
      if (y < 0)
      {
        return -1;
      }
      for (std::size_t q = 0; q < n; ++q)
      {
        if (this->Splits[q].T == y)
        {
          return this->Splits[q].C1.V[0] == x ? y : this->Splits[q].T2;
        }
      }
      this->Broken = true; // across a face containing the edge, but not in its star
      return -1;
    };
    std::int32_t n1[4], n2[4];
    n1[0] = t2;
    n1[k] = sp.PN[k];
    n2[k - 1] = t;
    n2[k] = sp.PN[0];
    for (int i = 1; i < 4; ++i)
    {
      if (i != k)
      {
        n1[i] = childWith(sp.PN[i], a);
        // T2 holds the parent's vertex i at position i - 1 before xk's, at i after it.
        n2[i < k ? i - 1 : i] = childWith(sp.PN[i], b);
      }
    }
    if (sp.PN[0] >= 0)
    {
      std::int32_t* z = &this->Nbr[4 * static_cast<std::size_t>(sp.PN[0])];
      std::int32_t* at = std::find(z, z + 4, t);
      if (at == z + 4)
      {
        this->Broken = true;
      }
      else
      {
        *at = t2;
      }
    }
    this->Cells[t] = c1;
    std::copy_n(n1, 4, &this->Nbr[4 * static_cast<std::size_t>(t)]);
    if (static_cast<std::int32_t>(this->Cells.size()) != t2)
    {
      this->Broken = true;
    }
    this->Cells.push_back(c2);
    this->Nbr.insert(this->Nbr.end(), n2, n2 + 4);
    if (this->Ctl)
    {
      this->Push(t);
      this->Push(t2);
    }
  }
}

double BisectionMesh::InheritedSSE(const Cell& c) const
{
  const double* P[4];
  double u[4];
  for (int i = 0; i < 4; ++i)
  {
    P[i] = &this->X[3 * static_cast<std::size_t>(c.V[i])];
    u[i] = this->Value[c.V[i]];
  }
  double M[10], B[4], C;
  if (!ElementSystem(c.M, P, M, B, C))
  {
    return 0.0;
  }
  return CellSSE(M, B, C, u);
}

void BisectionMesh::SetFit(const std::vector<double>& cellSSE, const std::vector<double>& values)
{
  for (std::size_t t = 0; t < this->Cells.size() && t < cellSSE.size(); ++t)
  {
    this->Cells[t].Fit = cellSSE[t];
  }
  this->Value = values;
  this->ValuesFitted = true;
}

void BisectionMesh::Reserve(std::int64_t cells)
{
  if (cells > 0)
  {
    this->Cells.reserve(static_cast<std::size_t>(cells));
    this->Nbr.reserve(4 * static_cast<std::size_t>(cells));
  }
}

void BisectionMesh::ReleaseTopology()
{
  std::vector<Cell, LargeAllocator<Cell>>().swap(this->Cells);
  std::vector<std::int32_t>().swap(this->L);
  std::vector<std::int32_t, LargeAllocator<std::int32_t>>().swap(this->Nbr);
  this->Queue = RefineQueue();
  std::vector<std::vector<std::int32_t>>().swap(this->Stars);
}

void BisectionMesh::Export(LeafMesh& out) const
{
  // Moments are not copied: the element systems come from the cells directly
  // (ElementSystems()), the value range is all the rest of the pipeline needs of them.
  out.X = this->X;
  const std::size_t n = this->Cells.size();
  out.Tets.resize(4 * n);
  out.Begin.resize(n);
  out.End.resize(n);
  std::vector<Moments>().swap(out.Mom);
  out.Level.resize(n);
  out.FLo.resize(n);
  out.FHi.resize(n);
  for (std::size_t t = 0; t < n; ++t)
  {
    const Cell& c = this->Cells[t];
    for (int i = 0; i < 4; ++i)
    {
      out.Tets[4 * t + i] = c.V[i];
    }
    out.Begin[t] = c.Begin;
    out.End[t] = c.End;
    out.Level[t] = c.Level;
    out.FLo[t] = c.M.FMin;
    out.FHi[t] = c.M.FMax;
  }
}

void BisectionMesh::ElementSystems(const ParallelFor& pf,
  SystemArray& em,
  SystemArray& eb,
  SystemArray& ec) const
{
  ComputeElementSystems(
    this->NumberOfCells(),
    this->X,
    [this](std::int64_t t) -> const std::int32_t* { return this->Cells[t].V; },
    [this](std::int64_t t) -> const Moments& { return this->Cells[t].M; },
    pf,
    em,
    eb,
    ec);
}

} // namespace detail
} // namespace tetracast
