// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file FuzzAdaptiveReduction.cxx
 * @brief libFuzzer target: tetracast::ReduceVolume on random tiny volumes.
 *
 * The bytes decode into dimensions (1..6 per axis), spacing/origin (1e-6 .. 1e6), options
 * (count or error target at any magnitude, maximum level, fit, strategy, empty-cell omission)
 * and voxel values (raw floats: NaN, Inf, denormals, +-FLT_MAX included). Asserts: no crash,
 * success or a message; on success every point finite, fitted values and cell errors finite,
 * ids in range, every tetrahedron positively oriented, and (without omission) the volumes
 * summing to the box.
 */
#include "AdaptiveReduction.h"

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

namespace
{
void Fail(const char* what)
{
  std::fprintf(stderr, "FuzzAdaptiveReduction invariant violated: %s\n", what);
  std::abort();
}
} // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size)
{
  using namespace tetracast;
  std::size_t i = 0;
  auto byte = [&]() -> std::uint8_t { return i < size ? data[i++] : 0; };
  VolumeGrid g;
  for (int a = 0; a < 3; ++a)
  {
    g.Dims[a] = 1 + byte() % 6;
    g.Spacing[a] = std::pow(10.0, (byte() % 13) - 6.0);
    g.Origin[a] = (byte() & 1) ? std::pow(10.0, byte() % 7) : 0.0;
  }
  ReductionOptions o;
  const std::uint8_t m = byte();
  if (m & 1)
    o.TargetNumberOfTetrahedra = static_cast<std::int64_t>(std::pow(10.0, byte() % 13));
  if (m & 2)
    o.TargetRelativeError = std::pow(10.0, -double(byte() % 12));
  o.MaximumLevel = byte() % 40;
  o.Fit = (m & 4) ? FitMethod::Sampling : FitMethod::LeastSquares;
  o.Strategy = (m & 8) ? MeshStrategy::TetGenDelaunay : MeshStrategy::Bisection;
  o.FitDrivenRefinement = (m & 16) == 0;
  o.OmitEmptyCells = (m & 32) != 0;
  o.KeepRange[0] = 0.25;
  o.KeepRange[1] = 1e30;
  if (m & 128)
  {
    o.CoarseningFraction = (byte() % 11) / 10.0; // edge collapses from 0 (off) to 1
    o.QualityFraction = (byte() + 1) / 256.0; // quality floors in (0, 1]
  }
  const std::size_t n = static_cast<std::size_t>(g.Dims[0]) * g.Dims[1] * g.Dims[2];
  std::vector<float> v(n);
  const bool raw = (m & 64) != 0;
  for (float& x : v)
  {
    if (raw)
    {
      std::uint8_t b[4] = { byte(), byte(), byte(), byte() };
      std::memcpy(&x, b, 4);
    }
    else
    {
      x = static_cast<float>(byte()) / 255.0f;
    }
  }
  g.Values = v.data();
  // The passes' voxel sublattice, from a byte after the values (older inputs end before it:
  // 0, automatic, the default): 0, 1, 2 or 4.
  {
    static const int strides[4] = { 0, 1, 2, 4 };
    o.OptimizationVoxelStride = strides[byte() % 4];
  }
  ReductionResult r;
  std::string err;
  if (!ReduceVolume(g, o, r, err))
  {
    if (err.empty())
      Fail("ReduceVolume failed without a message");
    return 0;
  }
  const std::int64_t np = static_cast<std::int64_t>(r.Points.size() / 3);
  for (double p : r.Points)
    if (!std::isfinite(p))
      Fail("point not finite");
  for (float p : r.PointValues)
    if (!std::isfinite(p))
      Fail("fitted value not finite");
  for (float e : r.CellError)
    if (!std::isfinite(e))
      Fail("cell error not finite");
  if (r.PointValues.size() != static_cast<std::size_t>(np) ||
    r.CellError.size() != r.Tets.size() / 4 || r.CellLevel.size() != r.Tets.size() / 4)
    Fail("array sizes");
  double vsum = 0.0;
  for (std::size_t t = 0; t + 3 < r.Tets.size(); t += 4)
  {
    const double* P[4];
    for (int q = 0; q < 4; ++q)
    {
      const std::int64_t id = r.Tets[t + q];
      if (id < 0 || id >= np)
        Fail("tet id out of range");
      P[q] = &r.Points[3 * id];
    }
    double u[3], w[3], z[3];
    for (int k = 0; k < 3; ++k)
    {
      u[k] = P[1][k] - P[0][k];
      w[k] = P[2][k] - P[0][k];
      z[k] = P[3][k] - P[0][k];
    }
    const double v6 = u[0] * (w[1] * z[2] - w[2] * z[1]) - u[1] * (w[0] * z[2] - w[2] * z[0]) +
      u[2] * (w[0] * z[1] - w[1] * z[0]);
    if (!(v6 > 0.0))
      Fail("tetrahedron not positively oriented");
    vsum += v6 / 6.0;
  }
  if (!o.OmitEmptyCells && !r.Tets.empty())
  {
    // Points far from the origin carry an absolute rounding of ulp(origin): the relative volume
    // error allowed is 1e-9 plus that rounding over each axis' spacing.
    double box = 1.0, tol = 1e-9;
    for (int a = 0; a < 3; ++a)
    {
      const double ext = (g.Dims[a] - 1) * g.Spacing[a];
      box *= ext;
      tol += 16.0 * 2.220446049250313e-16 * (std::fabs(g.Origin[a]) + ext) / g.Spacing[a];
    }
    if (!(std::fabs(vsum - box) <= tol * box))
      Fail("volumes do not sum to the box");
  }
  if (!std::isfinite(r.RelativeRmsError) || !std::isfinite(r.RelativeMaxError))
    Fail("error figures not finite");
  return 0;
}
