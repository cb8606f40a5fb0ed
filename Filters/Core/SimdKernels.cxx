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
  }
  return false;
}

std::atomic<int> Forced{ static_cast<int>(SimdKernel::Automatic) };
} // namespace

bool SetSimdKernel(SimdKernel kernel)
{
  if (!Supported(kernel))
  {
    return false;
  }
  Forced.store(static_cast<int>(kernel), std::memory_order_relaxed);
  return true;
}

SimdKernel ActiveSimdKernel()
{
  static const SimdKernel best = Supported(SimdKernel::AVX2) ? SimdKernel::AVX2
    : Supported(SimdKernel::SSE2)                            ? SimdKernel::SSE2
                                                             : SimdKernel::Generic;
  const SimdKernel k = static_cast<SimdKernel>(Forced.load(std::memory_order_relaxed));
  return k == SimdKernel::Automatic ? best : k;
}

} // namespace detail
} // namespace tetracast
