// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file SimdKernels.h
 * @brief Choice among the variants of the reduction's voxel loops (plain C++, SSE2, AVX2,
 * AVX-512).
 *
 * The vertex relocation and the edge flips evaluate candidate cells over their voxels, the edge
 * collapses search the new cell of each voxel that leaves its cell, and the bisection splits a
 * cell's voxels by the bisecting plane and sums the moments of the new cells, in loops that come
 * in several variants. Every
 * variant computes each voxel's terms with the same operations in the same order and no fused
 * multiply-add (the core is compiled with -ffp-contract=off, so that a build for a processor
 * with FMA does not contract them either), and sums them in the same order, so all give the
 * same mesh bit for bit; the fastest one the processor runs is used (AVX2 and AVX-512F are
 * compiled with function attributes and chosen at run time, so the build needs no special flags
 * and runs on any x86-64 processor). The AVX-512 variant has its own loops where eight or
 * sixteen voxels at a time pay (the relocation's start sums and escape scan, the flips' cell
 * errors, the bisection's partition) and runs the AVX2 ones elsewhere; sums over voxels keep
 * the four lanes of the AVX2 loops, so eight voxels are added as two groups of four.
 */
#ifndef tetracast_SimdKernels_h
#define tetracast_SimdKernels_h

#if defined(__GNUC__) && defined(__x86_64__)
#define TETRACAST_HAVE_AVX2_KERNEL 1
#define TETRACAST_HAVE_AVX512_KERNEL 1
#endif

#include <atomic>
#include <cstdint>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif
#if defined(TETRACAST_HAVE_AVX2_KERNEL)
#include <immintrin.h>
#endif

namespace tetracast
{
namespace detail
{

enum class SimdKernel
{
  Automatic = 0, ///< the fastest the processor runs
  Generic = 1,   ///< plain C++
  SSE2 = 2,
  AVX2 = 3,
  AVX512 = 4 ///< AVX-512F where a loop has such a variant, AVX2 elsewhere
};

/// Whether variant k runs the AVX2 loops (AVX512 does, for the loops without a 512-bit one).
inline bool UsesAVX2(SimdKernel k)
{
  return k == SimdKernel::AVX2 || k == SimdKernel::AVX512;
}

/// Forces a variant for all later reductions in the process (for tests that compare them);
/// false, and nothing changed, when this build or processor does not have it.
bool SetSimdKernel(SimdKernel kernel);

/// The variant in use (never Automatic), decided on first use (ActiveSimdKernel()).
extern std::atomic<int> CurrentSimdKernel;
SimdKernel ResolveSimdKernel();

/// The variant in use: the forced one, else the fastest available (never Automatic). Cheap: the
/// voxel loops ask for every cell.
inline SimdKernel ActiveSimdKernel()
{
  const int k = CurrentSimdKernel.load(std::memory_order_relaxed);
  return k != 0 ? static_cast<SimdKernel>(k) : ResolveSimdKernel();
}

#if defined(__SSE2__)
/// Two consecutive int32 / float values as doubles (exact).
inline __m128d Load2(const std::int32_t* p)
{
  return _mm_cvtepi32_pd(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(p)));
}
inline __m128d Load2(const float* p)
{
  return _mm_cvtps_pd(_mm_castsi128_ps(_mm_loadl_epi64(reinterpret_cast<const __m128i*>(p))));
}

/// A cell's barycentric map (12 doubles as BarycentricMap() makes them: rows 1-3, then the
/// origin) and vertex values, broadcast to SSE2 registers, for two voxels at a time with the
/// scalar code's operations in its order: q = p - origin, l_i = (R_i0 qx + R_i1 qy) + R_i2 qz,
/// l_0 = ((1 - l_1) - l_2) - l_3, value = ((l_0 u_0 + l_1 u_1) + l_2 u_2) + l_3 u_3.
struct CellMap2
{
  __m128d R[12];
  __m128d U[4];
  CellMap2(const double* r, const double* u)
  {
    for (int i = 0; i < 12; ++i)
    {
      this->R[i] = _mm_set1_pd(r[i]);
    }
    for (int i = 0; i < 4; ++i)
    {
      this->U[i] = _mm_set1_pd(u[i]);
    }
  }
  void Lambdas(__m128d x, __m128d y, __m128d z, __m128d l[4]) const
  {
    const __m128d qx = _mm_sub_pd(x, this->R[9]);
    const __m128d qy = _mm_sub_pd(y, this->R[10]);
    const __m128d qz = _mm_sub_pd(z, this->R[11]);
    for (int i = 1; i < 4; ++i)
    {
      const __m128d* r = this->R + 3 * (i - 1);
      l[i] = _mm_add_pd(_mm_add_pd(_mm_mul_pd(r[0], qx), _mm_mul_pd(r[1], qy)), _mm_mul_pd(r[2], qz));
    }
    l[0] = _mm_sub_pd(_mm_sub_pd(_mm_sub_pd(_mm_set1_pd(1.0), l[1]), l[2]), l[3]);
  }
  __m128d Value(const __m128d l[4]) const
  {
    return _mm_add_pd(_mm_add_pd(_mm_add_pd(_mm_mul_pd(l[0], this->U[0]), _mm_mul_pd(l[1], this->U[1])),
                        _mm_mul_pd(l[2], this->U[2])),
      _mm_mul_pd(l[3], this->U[3]));
  }
};
#endif

#if defined(TETRACAST_HAVE_AVX2_KERNEL)
/// CellMap2 for four voxels at a time (AVX2: only for the run-time chosen variants).
struct CellMap4
{
  __m256d R[12];
  __m256d U[4];
  __attribute__((target("avx2"))) CellMap4(const double* r, const double* u)
  {
    for (int i = 0; i < 12; ++i)
    {
      this->R[i] = _mm256_set1_pd(r[i]);
    }
    for (int i = 0; i < 4; ++i)
    {
      this->U[i] = _mm256_set1_pd(u[i]);
    }
  }
  __attribute__((target("avx2"))) void Lambdas(__m256d x, __m256d y, __m256d z, __m256d l[4]) const
  {
    const __m256d qx = _mm256_sub_pd(x, this->R[9]);
    const __m256d qy = _mm256_sub_pd(y, this->R[10]);
    const __m256d qz = _mm256_sub_pd(z, this->R[11]);
    for (int i = 1; i < 4; ++i)
    {
      const __m256d* r = this->R + 3 * (i - 1);
      l[i] = _mm256_add_pd(
        _mm256_add_pd(_mm256_mul_pd(r[0], qx), _mm256_mul_pd(r[1], qy)), _mm256_mul_pd(r[2], qz));
    }
    l[0] = _mm256_sub_pd(_mm256_sub_pd(_mm256_sub_pd(_mm256_set1_pd(1.0), l[1]), l[2]), l[3]);
  }
  __attribute__((target("avx2"))) __m256d Value(const __m256d l[4]) const
  {
    return _mm256_add_pd(
      _mm256_add_pd(_mm256_add_pd(_mm256_mul_pd(l[0], this->U[0]), _mm256_mul_pd(l[1], this->U[1])),
        _mm256_mul_pd(l[2], this->U[2])),
      _mm256_mul_pd(l[3], this->U[3]));
  }
};
#endif

#if defined(TETRACAST_HAVE_AVX512_KERNEL)
/// CellMap4 for eight voxels at a time (AVX-512F: only for the run-time chosen variants).
struct CellMap8
{
  __m512d R[12];
  __m512d U[4];
  __attribute__((target("avx512f"))) CellMap8(const double* r, const double* u)
  {
    for (int i = 0; i < 12; ++i)
    {
      this->R[i] = _mm512_set1_pd(r[i]);
    }
    for (int i = 0; i < 4; ++i)
    {
      this->U[i] = _mm512_set1_pd(u[i]);
    }
  }
  __attribute__((target("avx512f"))) void Lambdas(__m512d x, __m512d y, __m512d z, __m512d l[4]) const
  {
    const __m512d qx = _mm512_sub_pd(x, this->R[9]);
    const __m512d qy = _mm512_sub_pd(y, this->R[10]);
    const __m512d qz = _mm512_sub_pd(z, this->R[11]);
    for (int i = 1; i < 4; ++i)
    {
      const __m512d* r = this->R + 3 * (i - 1);
      l[i] = _mm512_add_pd(
        _mm512_add_pd(_mm512_mul_pd(r[0], qx), _mm512_mul_pd(r[1], qy)), _mm512_mul_pd(r[2], qz));
    }
    l[0] = _mm512_sub_pd(_mm512_sub_pd(_mm512_sub_pd(_mm512_set1_pd(1.0), l[1]), l[2]), l[3]);
  }
  __attribute__((target("avx512f"))) __m512d Value(const __m512d l[4]) const
  {
    return _mm512_add_pd(
      _mm512_add_pd(_mm512_add_pd(_mm512_mul_pd(l[0], this->U[0]), _mm512_mul_pd(l[1], this->U[1])),
        _mm512_mul_pd(l[2], this->U[2])),
      _mm512_mul_pd(l[3], this->U[3]));
  }
};
#endif

} // namespace detail
} // namespace tetracast

#endif
