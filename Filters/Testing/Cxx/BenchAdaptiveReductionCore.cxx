// SPDX-License-Identifier: BSD-3-Clause
/**
 * Benchmark of the adaptive reduction core: time and peak memory of a 256^3 reduction to
 * ~200,000 tetrahedra, and error-against-count curves of both mesh strategies next to uniform
 * downsampling (vtkImageResample + vtkDataSetTriangleFilter, 5 tetrahedra per cube, sampled
 * values, emulated exactly) on the real data sets.
 * Usage: BenchAdaptiveReductionCore [data-dir] [--quick] [--curves-only] [--no-tetgen]
 *        [--sweeps=N] (ReductionOptions::OptimizationSweeps; default: the option's default)
 *        [--flips=N] (ReductionOptions::FlipRounds; default: the option's default)
 *        [--tolerance=X] (ReductionOptions::OptimizationTolerance; default: the option's default)
 *        [--regularization=X] (ReductionOptions::FitRegularization; default: the option's default)
 *        [--threads=N] (time only the 1- or the 2-thread run; --no-tetgen also skips TetGen's)
 *        [--wavelet] (time vtkRTAnalyticSource's wavelet, extent 0..255 with its default
 *        parameters, instead of the smooth synthetic volume: rougher, so both optimization
 *        passes run)
 */
#include "AdaptiveReduction.h"
#include "ReductionTestUtilities.h"

#include <sys/resource.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

using namespace tetracast;

namespace
{
using rtest::LoadBrain;
using rtest::LoadHead;
using rtest::LoadIron;
using rtest::ThreadedFor;
using Volume = rtest::TestVolume;

/// Uniform baseline, as a VTK user builds it: vtkImageResample (linear interpolation) to an
/// m[0] x m[1] x m[2] lattice spanning the box, then vtkDataSetTriangleFilter, which splits every
/// voxel into 5 tetrahedra (vtkVoxel::Triangulate, the two mirror-image patterns alternating
/// with the parity of i+j+k so that faces match), values sampled at the lattice points. The error
/// is measured at every input voxel (what vtkProbeFilter of the mesh at the voxel centres gives).
/// With @a kuhn the 6-tetrahedra Kuhn split is used instead (the previous baseline).
void UniformError(const Volume& v, const int m[3], bool kuhn, std::int64_t& count, double& rms,
  double& mx)
{
  const int* d = v.Dims;
  auto at = [&](int i, int j, int k)
  {
    return static_cast<double>(
      v.V[i + static_cast<std::size_t>(d[0]) * (j + static_cast<std::size_t>(d[1]) * k)]);
  };
  double h[3];
  for (int a = 0; a < 3; ++a)
  {
    h[a] = static_cast<double>(d[a] - 1) / (m[a] - 1);
  }
  std::vector<double> s(static_cast<std::size_t>(m[0]) * m[1] * m[2]);
  for (int k = 0; k < m[2]; ++k)
  {
    for (int j = 0; j < m[1]; ++j)
    {
      for (int i = 0; i < m[0]; ++i)
      {
        const double c[3] = { std::min(i * h[0], d[0] - 1.0),
          std::min(j * h[1], d[1] - 1.0),
          std::min(k * h[2], d[2] - 1.0) };
        int i0[3];
        double t[3];
        for (int a = 0; a < 3; ++a)
        {
          i0[a] = std::min(static_cast<int>(c[a]), d[a] - 2);
          t[a] = c[a] - i0[a];
        }
        double val = 0;
        for (int q = 0; q < 8; ++q)
        {
          const int di = q & 1, dj = (q >> 1) & 1, dk = (q >> 2) & 1;
          val += (di ? t[0] : 1 - t[0]) * (dj ? t[1] : 1 - t[1]) * (dk ? t[2] : 1 - t[2]) *
            at(i0[0] + di, i0[1] + dj, i0[2] + dk);
        }
        s[i + static_cast<std::size_t>(m[0]) * (j + static_cast<std::size_t>(m[1]) * k)] = val;
      }
    }
  }
  count = (kuhn ? 6LL : 5LL) * (m[0] - 1) * (m[1] - 1) * (m[2] - 1);
  double fmin = 1e300, fmax = -1e300;
  for (float f : v.V)
  {
    fmin = std::min(fmin, static_cast<double>(f));
    fmax = std::max(fmax, static_cast<double>(f));
  }
  double sse = 0;
  mx = 0;
  for (int k = 0; k < d[2]; ++k)
  {
    for (int j = 0; j < d[1]; ++j)
    {
      for (int i = 0; i < d[0]; ++i)
      {
        const int ijk[3] = { i, j, k };
        int c[3];
        double u[3];
        for (int a = 0; a < 3; ++a)
        {
          const double t = ijk[a] / h[a];
          c[a] = std::min(static_cast<int>(t), m[a] - 2);
          u[a] = t - c[a];
        }
        // Value at lattice corner (c + o) of the current cube.
        auto sv = [&](int ox, int oy, int oz)
        {
          return s[(c[0] + ox) +
            static_cast<std::size_t>(m[0]) *
              ((c[1] + oy) + static_cast<std::size_t>(m[1]) * (c[2] + oz))];
        };
        double val = 0.0;
        if (kuhn)
        {
          int o[3] = { 0, 1, 2 };
          std::sort(o, o + 3, [&](int x, int y) { return u[x] > u[y]; });
          int p[3] = { 0, 0, 0 };
          val = (1.0 - u[o[0]]) * sv(p[0], p[1], p[2]);
          ++p[o[0]];
          val += (u[o[0]] - u[o[1]]) * sv(p[0], p[1], p[2]);
          ++p[o[1]];
          val += (u[o[1]] - u[o[2]]) * sv(p[0], p[1], p[2]);
          ++p[o[2]];
          val += u[o[2]] * sv(p[0], p[1], p[2]);
        }
        else
        {
          // Even cubes cut off the corners 100, 010, 001, 111 and keep the tetrahedron
          // (000, 110, 011, 101); odd cubes are the mirror image in x.
          const bool odd = ((c[0] + c[1] + c[2]) & 1) != 0;
          const double x = odd ? 1.0 - u[0] : u[0], y = u[1], z = u[2];
          auto f = [&](int ox, int oy, int oz) { return sv(odd ? 1 - ox : ox, oy, oz); };
          val = rtest::FiveTetValue(x, y, z, f);
        }
        const double e = val - at(i, j, k);
        sse += e * e;
        mx = std::max(mx, std::fabs(e));
      }
    }
  }
  const double range = fmax > fmin ? fmax - fmin : 1.0;
  rms = std::sqrt(sse / v.V.size()) / range;
  mx /= range;
}

double PeakRssMB()
{
  rusage ru;
  getrusage(RUSAGE_SELF, &ru);
  return ru.ru_maxrss / 1024.0;
}


double Seconds(std::chrono::steady_clock::time_point t0)
{
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}
} // namespace

int main(int argc, char* argv[])
{
  std::string dir = "/work/shared/data";
  bool quick = false;
  bool timing = true;
  bool tetgen = true;
  int sweeps = ReductionOptions().OptimizationSweeps;
  int flips = ReductionOptions().FlipRounds;
  double tolerance = ReductionOptions().OptimizationTolerance;
  double regularization = ReductionOptions().FitRegularization;
  int onlyThreads = 0;
  bool wavelet = false;
  for (int i = 1; i < argc; ++i)
  {
    if (std::strcmp(argv[i], "--wavelet") == 0)
    {
      wavelet = true;
    }
    else if (std::strncmp(argv[i], "--threads=", 10) == 0)
    {
      onlyThreads = std::atoi(argv[i] + 10);
    }
    else if (std::strncmp(argv[i], "--flips=", 8) == 0)
    {
      flips = std::atoi(argv[i] + 8);
    }
    else if (std::strncmp(argv[i], "--regularization=", 17) == 0)
    {
      regularization = std::atof(argv[i] + 17);
    }
    else if (std::strncmp(argv[i], "--tolerance=", 12) == 0)
    {
      tolerance = std::atof(argv[i] + 12);
    }
    else if (std::strncmp(argv[i], "--sweeps=", 9) == 0)
    {
      sweeps = std::atoi(argv[i] + 9);
    }
    else if (std::strcmp(argv[i], "--quick") == 0)
    {
      quick = true;
    }
    else if (std::strcmp(argv[i], "--curves-only") == 0)
    {
      timing = false;
    }
    else if (std::strcmp(argv[i], "--no-tetgen") == 0)
    {
      tetgen = false;
    }
    else
    {
      dir = argv[i];
    }
  }

  // --- 256^3 timing -----------------------------------------------------------------------------
  if (timing)
  {
    const int n = quick ? 128 : 256;
    Volume v;
    v.Name = wavelet ? "wavelet" : "synthetic";
    v.Dims[0] = v.Dims[1] = v.Dims[2] = n;
    v.V.resize(static_cast<std::size_t>(n) * n * n);
    // A few blobs with sharp and soft boundaries, a smooth background and mild noise: features at
    // several scales, like a CT/MRI volume.
    std::uint32_t seed = 12345;
    for (int k = 0; k < n; ++k)
    {
      for (int j = 0; j < n; ++j)
      {
        for (int i = 0; i < n; ++i)
        {
          if (wavelet)
          {
            // vtkRTAnalyticSource's field with its defaults (maximum 255, centre at the origin,
            // standard deviation 0.5, frequencies 60 / 30 / 40, magnitudes 10 / 18 / 5), over
            // the extent 0..n-1 scaled to [0, 1] per axis.
            const double x = -i / (n - 1.0), y = -j / (n - 1.0), z = -k / (n - 1.0);
            const double f = 255.0 * std::exp(-(x * x + y * y + z * z) / (2.0 * 0.5 * 0.5)) +
              10.0 * std::sin(60.0 * x) + 18.0 * std::sin(30.0 * y) + 5.0 * std::cos(40.0 * z);
            v.V[i + static_cast<std::size_t>(n) * (j + static_cast<std::size_t>(n) * k)] =
              static_cast<float>(f);
            continue;
          }
          const double x = i / (n - 1.0), y = j / (n - 1.0), z = k / (n - 1.0);
          const double r1 =
            std::sqrt((x - 0.4) * (x - 0.4) + (y - 0.5) * (y - 0.5) + (z - 0.5) * (z - 0.5));
          const double r2 =
            std::sqrt((x - 0.7) * (x - 0.7) + (y - 0.3) * (y - 0.3) + (z - 0.6) * (z - 0.6));
          double f = 40.0 * x + 20.0 * std::sin(6.0 * y) * z;
          f += r1 < 0.3 ? 120.0 : 0.0;
          f += 80.0 * std::exp(-r2 * r2 / 0.005);
          seed = seed * 1664525u + 1013904223u;
          f += 2.0 * ((seed >> 8) / 16777216.0 - 0.5);
          v.V[i + static_cast<std::size_t>(n) * (j + static_cast<std::size_t>(n) * k)] =
            static_cast<float>(f);
        }
      }
    }
    std::printf("volume %d^3 float (%.0f MB), peak RSS before reduction %.0f MB\n",
      n,
      v.V.size() * 4.0 / 1048576.0,
      PeakRssMB());
    for (int threads : { 1, 2 })
    {
      if (onlyThreads > 0 && threads != onlyThreads)
      {
        continue;
      }
      ReductionOptions o;
      o.TargetNumberOfTetrahedra = quick ? 50000 : 200000;
      o.OptimizationSweeps = sweeps;
      o.FlipRounds = flips;
      o.OptimizationTolerance = tolerance;
      o.FitRegularization = regularization;
      if (threads > 1)
      {
        o.For = ThreadedFor(threads);
      }
      ReductionResult r;
      std::string err;
      const auto t0 = std::chrono::steady_clock::now();
      const bool ok = ReduceVolume(v.Grid(), o, r, err);
      const double t = Seconds(t0);
      // A fingerprint of the mesh (FNV-1a over its points, cells and values): two builds that
      // print the same one made the same mesh bit for bit.
      std::uint64_t print = 1469598103934665603ull;
      auto hash = [&print](const void* p, std::size_t n)
      {
        const unsigned char* c = static_cast<const unsigned char*>(p);
        for (std::size_t i = 0; i < n; ++i)
        {
          print = (print ^ c[i]) * 1099511628211ull;
        }
      };
      hash(r.Points.data(), r.Points.size() * sizeof(double));
      hash(r.Tets.data(), r.Tets.size() * sizeof(std::int64_t));
      hash(r.PointValues.data(), r.PointValues.size() * sizeof(float));
      std::printf("bisection %d thread(s): ok=%d %zu tets %zu points, %.3f s, rel RMS %.5f "
                  "(sampled %.5f), rel max %.4f, levels %d, CG its %d, peak RSS %.0f MB, mesh "
                  "%016llx %s\n",
        threads,
        ok,
        r.Tets.size() / 4,
        r.Points.size() / 3,
        t,
        r.RelativeRmsError,
        r.SamplingRelativeRmsError,
        r.RelativeMaxError,
        r.Levels,
        r.FitIterations,
        PeakRssMB(),
        static_cast<unsigned long long>(print),
        err.c_str());
    }
    if (tetgen)
    {
      ReductionOptions o;
      o.TargetNumberOfTetrahedra = quick ? 50000 : 200000;
      o.Strategy = MeshStrategy::TetGenDelaunay;
      ReductionResult r;
      std::string err;
      const auto t0 = std::chrono::steady_clock::now();
      const bool ok = ReduceVolume(v.Grid(), o, r, err);
      std::printf("tetgen   1 thread : ok=%d %zu tets, %.3f s, rel RMS %.5f (sampled %.5f), peak "
                  "RSS %.0f MB %s\n",
        ok,
        r.Tets.size() / 4,
        Seconds(t0),
        r.RelativeRmsError,
        r.SamplingRelativeRmsError,
        PeakRssMB(),
        err.c_str());
    }
  }

  // --- Error curves on real data ----------------------------------------------------------------
  std::vector<Volume> data(3);
  const bool have[3] = { LoadBrain(dir, data[0]), LoadHead(dir, data[1]), LoadIron(dir, data[2]) };
  for (int s = 0; s < 3; ++s)
  {
    if (!have[s])
    {
      std::printf("skip data set %d (not found in %s)\n", s, dir.c_str());
      continue;
    }
    const Volume& v = data[s];
    std::printf("\n%s: tets | uniform (vtkImageResample + vtkDataSetTriangleFilter) RMS max | "
                "bisection tets RMS max (sampled RMS) time | tetgen tets RMS max time | ratio "
                "bisection/uniform tetgen/uniform | Kuhn-6 uniform tets RMS\n",
      v.Name.c_str());
    const double ext[3] = {
      (v.Dims[0] - 1) * v.Spacing[0], (v.Dims[1] - 1) * v.Spacing[1], (v.Dims[2] - 1) * v.Spacing[2]
    };
    const double emax = std::max(ext[0], std::max(ext[1], ext[2]));
    for (int res : { 8, 12, 16, 24, 32, 40, 48 })
    {
      if (quick && res > 16)
      {
        break;
      }
      int m[3];
      for (int a = 0; a < 3; ++a)
      {
        m[a] =
          std::max(2, std::min(v.Dims[a], static_cast<int>(std::lround(res * ext[a] / emax)) + 1));
      }
      std::int64_t count = 0, countK = 0;
      double urms = 0, umax = 0, krms = 0, kmax = 0;
      UniformError(v, m, false, count, urms, umax);
      UniformError(v, m, true, countK, krms, kmax);
      ReductionOptions o;
      o.TargetNumberOfTetrahedra = count;
      o.OptimizationSweeps = sweeps;
      o.FlipRounds = flips;
      o.OptimizationTolerance = tolerance;
      o.FitRegularization = regularization;
      ReductionResult rb, rt;
      std::string err;
      auto t0 = std::chrono::steady_clock::now();
      ReduceVolume(v.Grid(), o, rb, err);
      const double tb = Seconds(t0);
      double tt = 0.0;
      if (tetgen)
      {
        o.Strategy = MeshStrategy::TetGenDelaunay;
        t0 = std::chrono::steady_clock::now();
        ReduceVolume(v.Grid(), o, rt, err);
        tt = Seconds(t0);
      }
      std::printf("%8lld | %.5f %.4f | %zu %.5f %.4f (%.5f) %.3fs | %zu %.5f %.4f %.3fs | %.3f "
                  "%.3f | %lld %.5f\n",
        static_cast<long long>(count),
        urms,
        umax,
        rb.Tets.size() / 4,
        rb.RelativeRmsError,
        rb.RelativeMaxError,
        rb.SamplingRelativeRmsError,
        tb,
        rt.Tets.size() / 4,
        rt.RelativeRmsError,
        rt.RelativeMaxError,
        tt,
        rb.RelativeRmsError / urms,
        tetgen ? rt.RelativeRmsError / urms : 0.0,
        static_cast<long long>(countK),
        krms);
      std::fflush(stdout);
    }
  }
  return 0;
}
