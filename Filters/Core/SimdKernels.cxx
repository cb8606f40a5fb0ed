// SPDX-License-Identifier: BSD-3-Clause
#include "SimdKernels.h"

#include <atomic>

namespace tetracast
{
namespace detail
{
namespace
{
bool Supported(SimdKernel k)
{
  switch (k)
  {
    case SimdKernel::Automatic:
    case SimdKernel::Generic:
      return true;
    case SimdKernel::SSE2:
#if defined(__SSE2__)
      return true;
#else
      return false;
#endif
    case SimdKernel::AVX2:
#if defined(TETRACAST_HAVE_AVX2_KERNEL)
      __builtin_cpu_init();
      return __builtin_cpu_supports("avx2") != 0;
#else
      return false;
#endif
    case SimdKernel::AVX512:
#if defined(TETRACAST_HAVE_AVX512_KERNEL)
      __builtin_cpu_init();
      return __builtin_cpu_supports("avx2") != 0 && __builtin_cpu_supports("avx512f") != 0;
#else
      return false;
#endif
  }
  return false;
}

SimdKernel Best()
{
  return Supported(SimdKernel::AVX512) ? SimdKernel::AVX512
    : Supported(SimdKernel::AVX2)      ? SimdKernel::AVX2
    : Supported(SimdKernel::SSE2)      ? SimdKernel::SSE2
                                       : SimdKernel::Generic;
}
} // namespace

std::atomic<int> CurrentSimdKernel{ 0 };

SimdKernel ResolveSimdKernel()
{
  static const SimdKernel best = Best();
  int expected = 0;
  CurrentSimdKernel.compare_exchange_strong(
    expected, static_cast<int>(best), std::memory_order_relaxed);
  return static_cast<SimdKernel>(CurrentSimdKernel.load(std::memory_order_relaxed));
}

bool SetSimdKernel(SimdKernel kernel)
{
  if (!Supported(kernel))
  {
    return false;
  }
  CurrentSimdKernel.store(
    static_cast<int>(kernel == SimdKernel::Automatic ? Best() : kernel), std::memory_order_relaxed);
  return true;
}

} // namespace detail
} // namespace tetracast
