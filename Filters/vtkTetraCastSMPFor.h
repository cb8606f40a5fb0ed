// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file vtkTetraCastSMPFor.h
 * @brief Private (not installed): the VTK-free cores' ParallelFor on vtkSMPTools, shared by the
 * VTK classes of TetraCast::Filters and TetraCast::Rendering (which depends on Filters).
 */
#ifndef vtkTetraCastSMPFor_h
#define vtkTetraCastSMPFor_h

#include "vtkSMPTools.h"

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <exception>
#include <functional>
#include <mutex>

namespace tetracast_vtk
{

/// The signature of tetracast::ParallelFor (AdaptiveReduction.h, TetraRayCaster.h): body(begin,
/// end) over [0, n) in chunks of about @a grain.
using SMPParallelFor = std::function<void(
  std::int64_t n, std::int64_t grain, const std::function<void(std::int64_t, std::int64_t)>& body)>;

/// An exception in a chunk (std::bad_alloc) must reach the core's caller, which reports it:
/// vtkSMPTools' STDThread (and OpenMP) backends end the process when one leaves a worker. The
/// first is kept and thrown again after the loop; the chunks after it do nothing.
inline SMPParallelFor MakeSMPParallelFor()
{
  return [](std::int64_t n, std::int64_t grain,
           const std::function<void(std::int64_t, std::int64_t)>& body)
  {
    std::exception_ptr failure;
    std::mutex lock;
    std::atomic<bool> failed(false);
    vtkSMPTools::For(0, static_cast<vtkIdType>(n),
      static_cast<vtkIdType>(std::max<std::int64_t>(grain, 1)),
      [&](vtkIdType begin, vtkIdType end)
      {
        if (failed.load(std::memory_order_relaxed))
        {
          return;
        }
        try
        {
          body(begin, end);
        }
        catch (...)
        {
          std::lock_guard<std::mutex> guard(lock);
          if (!failure)
          {
            failure = std::current_exception();
          }
          failed = true;
        }
      });
    if (failure)
    {
      std::rethrow_exception(failure);
    }
  };
}

} // namespace tetracast_vtk

#endif
