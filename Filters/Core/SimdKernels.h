// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file SimdKernels.h
 * @brief Choice among the variants of the reduction's voxel loops (plain C++, SSE2, AVX2).
 *
 * The vertex relocation and the edge flips evaluate candidate cells over their voxels, and the
 * bisection sums the moments of new cells, in loops that come in several variants. Every
 * variant computes each voxel's terms with the same operations in the same order and no fused
 * multiply-add (the core is compiled with -ffp-contract=off, so that a build for a processor
 * with FMA does not contract them either), and sums them in the same order, so all give the
 * same mesh bit for bit; the fastest one the processor runs is used (AVX2 is compiled with a
 * function attribute and chosen at run time, so the build needs no special flags and runs on
 * any x86-64 processor).
 */
#ifndef tetracast_SimdKernels_h
#define tetracast_SimdKernels_h

#if defined(__GNUC__) && defined(__x86_64__)
#define TETRACAST_HAVE_AVX2_KERNEL 1
#endif

#include <atomic>

namespace tetracast
{
namespace detail
{

enum class SimdKernel
{
  Automatic = 0, ///< the fastest the processor runs
  Generic = 1,   ///< plain C++
  SSE2 = 2,
  AVX2 = 3
};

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

} // namespace detail
} // namespace tetracast

#endif
