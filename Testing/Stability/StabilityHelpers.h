// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file StabilityHelpers.h
 * @brief Shared pieces of the stability suite and the fuzz targets: analytic optical depth of a
 * piecewise-linear transfer function along a ray through a linear field, and a mesh checker
 * (positive volumes, conformity, boundary on the box) that works on raw arrays only.
 *
 * VTK-free. The ray-caster helpers (Kuhn meshes, cameras, thread pool) come from
 * Rendering/Testing/Cxx/TetraCoreTestUtilities.h, the reduction's (volumes, Orient6) from
 * Filters/Testing/Cxx/ReductionTestUtilities.h.
 */
#ifndef tetracast_StabilityHelpers_h
#define tetracast_StabilityHelpers_h

#include "ReductionTestUtilities.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <map>
#include <vector>

namespace tetracast
{
namespace stability
{

/// Integral of -ln(1 - a) da from a0 to a1 (a linear in the integration variable), per unit
/// of da: [w ln w - w] between w = 1 - a0 and w = 1 - a1, signs arranged for a0 -> a1.
inline double IntegralMinusLog1m(double a0, double a1)
{
  auto F = [](double a)
  {
    const double w = 1.0 - a;
    return w > 0.0 ? w * std::log(w) - w : 0.0;
  };
  // d/da F(a) = -ln(1-a) * (-1) * ... : F'(a) = (ln w + 1)(-1) + 1 = -ln w. So the integral of
  // -ln(1-a) da over [a0, a1] is F(a1) - F(a0).
  return F(a1) - F(a0);
}

/**
 * Optical depth per unit of scalar, i.e. the integral of tau(s) ds over [s0, s1] (s0 <= s1 or
 * not) for opacity nodes (x, y), clamped outside the node range, with the exponential
 * (tau = -ln(1-alpha)/u) or linear (tau = alpha/u) convention. Returns +inf where alpha = 1 on
 * an interval of positive length.
 */
template <class Y>
double ScalarIntegralOfTau(const std::vector<double>& x, const std::vector<Y>& y,
  double s0, double s1, double unit, bool exponential)
{
  double sign = 1.0;
  if (s1 < s0)
  {
    std::swap(s0, s1);
    sign = -1.0;
  }
  auto alphaAt = [&](double s)
  {
    if (s <= x.front())
    {
      return double(y.front());
    }
    if (s >= x.back())
    {
      return double(y.back());
    }
    const std::size_t k = std::upper_bound(x.begin(), x.end(), s) - x.begin();
    const double xa = x[k - 1], xb = x[k];
    return xb > xa ? y[k - 1] + (y[k] - y[k - 1]) * (s - xa) / (xb - xa) : double(y[k]);
  };
  // Breakpoints: s0, nodes inside, s1.
  std::vector<double> b = { s0 };
  for (double xi : x)
  {
    if (xi > s0 && xi < s1)
    {
      b.push_back(xi);
    }
  }
  b.push_back(s1);
  double sum = 0.0;
  for (std::size_t k = 0; k + 1 < b.size(); ++k)
  {
    const double lo = b[k], hi = b[k + 1];
    if (!(hi > lo))
    {
      continue;
    }
    // Inside one node interval alpha is linear; take its one-sided end values.
    const double mid = 0.5 * (lo + hi);
    const std::size_t kk = std::upper_bound(x.begin(), x.end(), mid) - x.begin();
    double a0, a1;
    if (kk == 0 || kk == x.size())
    {
      a0 = a1 = alphaAt(mid);
    }
    else
    {
      const double xa = x[kk - 1], xb = x[kk];
      const double ya = y[kk - 1], yb = y[kk];
      a0 = ya + (yb - ya) * (lo - xa) / (xb - xa);
      a1 = ya + (yb - ya) * (hi - xa) / (xb - xa);
    }
    if (!exponential)
    {
      sum += 0.5 * (a0 + a1) * (hi - lo);
    }
    else if (std::fabs(a1 - a0) < 1e-14)
    {
      const double a = 0.5 * (a0 + a1);
      if (a >= 1.0)
      {
        return std::numeric_limits<double>::infinity();
      }
      sum += -std::log1p(-a) * (hi - lo);
    }
    else
    {
      sum += (hi - lo) / (a1 - a0) * IntegralMinusLog1m(a0, a1);
    }
  }
  return sign * sum / unit;
}

/**
 * Optical depth of a ray segment of length L along which the scalar goes linearly from f0 to
 * f1: L / (f1 - f0) * integral of tau over [f0, f1], or L tau(f0) when the scalar is constant.
 */
template <class Y>
double SegmentOpticalDepth(const std::vector<double>& x, const std::vector<Y>& y,
  double f0, double f1, double L, double unit, bool exponential)
{
  if (!(L > 0.0))
  {
    return 0.0;
  }
  const double df = f1 - f0;
  const double span = std::max(1e-300, x.back() - x.front());
  if (std::fabs(df) < 1e-12 * span)
  {
    const double e = 1e-9 * span;
    return L * ScalarIntegralOfTau(x, y, f0 - e, f0 + e, unit, exponential) / (2 * e);
  }
  return L / df * ScalarIntegralOfTau(x, y, f0, f1, unit, exponential);
}

// ----- mesh checks on raw arrays ----------------------------------------------------------

using rtest::Orient6;

struct MeshCheck
{
  bool IdsValid = true;
  bool PointsFinite = true;
  bool ValuesFinite = true;
  bool PositiveVolumes = true;   ///< every 6*volume > 0
  bool FacesAtMostTwice = true;  ///< no face shared by three or more cells
  bool InteriorOpposite = true;  ///< a shared face is seen with opposite orientation
  bool BoundaryOnBox = true;     ///< every unshared face lies in a face plane of the box
  double MinRelVolume = std::numeric_limits<double>::infinity(); ///< min volume / mean volume
  double VolumeRelError = 0.0;   ///< |sum of volumes - box volume| / box volume
  double AreaRelError = 0.0;     ///< |boundary area - box surface| / box surface
  std::int64_t BoundaryFaces = 0;
  bool Conforming() const
  {
    return this->IdsValid && this->PointsFinite && this->PositiveVolumes &&
      this->FacesAtMostTwice && this->InteriorOpposite && this->BoundaryOnBox &&
      this->VolumeRelError < 1e-9 && this->AreaRelError < 1e-9;
  }
};

/**
 * Checks a tetrahedral mesh meant to tile the box [lo, hi]. Conforming: with positive volumes,
 * unshared faces only on the box surface, the boundary area equal to the box surface and the
 * volumes summing to the box, no face can carry a hanging vertex (a face split on one side
 * only would be an unshared face inside the box).
 */
inline MeshCheck CheckTetMesh(const std::vector<double>& pts, const std::vector<std::int64_t>& tets,
  const std::vector<float>& values, const double lo[3], const double hi[3])
{
  MeshCheck m;
  const std::int64_t np = static_cast<std::int64_t>(pts.size() / 3);
  for (double p : pts)
  {
    m.PointsFinite = m.PointsFinite && std::isfinite(p);
  }
  for (float v : values)
  {
    m.ValuesFinite = m.ValuesFinite && std::isfinite(v);
  }
  for (std::int64_t id : tets)
  {
    m.IdsValid = m.IdsValid && id >= 0 && id < np;
  }
  if (!m.IdsValid || tets.empty())
  {
    m.IdsValid = m.IdsValid && !tets.empty();
    return m;
  }
  const std::size_t nt = tets.size() / 4;
  const double boxV = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]);
  const double boxA = 2.0 *
    ((hi[0] - lo[0]) * (hi[1] - lo[1]) + (hi[1] - lo[1]) * (hi[2] - lo[2]) +
      (hi[0] - lo[0]) * (hi[2] - lo[2]));
  std::map<std::array<std::int64_t, 3>, std::array<int, 3>> faces; // count, sign sum
  static const int F[4][3] = { { 1, 2, 3 }, { 0, 3, 2 }, { 0, 1, 3 }, { 0, 2, 1 } };
  double vsum = 0.0;
  std::vector<double> vols(nt);
  for (std::size_t t = 0; t < nt; ++t)
  {
    const std::int64_t* v = &tets[4 * t];
    const double v6 = Orient6(&pts[3 * v[0]], &pts[3 * v[1]], &pts[3 * v[2]], &pts[3 * v[3]]);
    vols[t] = v6 / 6.0;
    vsum += v6 / 6.0;
    m.PositiveVolumes = m.PositiveVolumes && v6 > 0.0;
    for (int f = 0; f < 4; ++f)
    {
      std::array<std::int64_t, 3> k = { v[F[f][0]], v[F[f][1]], v[F[f][2]] };
      int sign = 1;
      for (int a = 0; a < 2; ++a)
      {
        for (int b = 0; b < 2 - a; ++b)
        {
          if (k[b] > k[b + 1])
          {
            std::swap(k[b], k[b + 1]);
            sign = -sign;
          }
        }
      }
      auto& e = faces[k];
      e[0] += 1;
      e[1] += sign;
    }
  }
  const double mean = vsum / nt;
  for (double v : vols)
  {
    m.MinRelVolume = std::min(m.MinRelVolume, v / mean);
  }
  double area = 0.0;
  for (const auto& kv : faces)
  {
    if (kv.second[0] > 2)
    {
      m.FacesAtMostTwice = false;
    }
    else if (kv.second[0] == 2)
    {
      m.InteriorOpposite = m.InteriorOpposite && kv.second[1] == 0;
    }
    else
    {
      ++m.BoundaryFaces;
      const double* a = &pts[3 * kv.first[0]];
      const double* b = &pts[3 * kv.first[1]];
      const double* c = &pts[3 * kv.first[2]];
      const double u[3] = { b[0] - a[0], b[1] - a[1], b[2] - a[2] };
      const double w[3] = { c[0] - a[0], c[1] - a[1], c[2] - a[2] };
      const double n[3] = { u[1] * w[2] - u[2] * w[1], u[2] * w[0] - u[0] * w[2],
        u[0] * w[1] - u[1] * w[0] };
      area += 0.5 * std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
      bool onBox = false;
      for (int ax = 0; ax < 3 && !onBox; ++ax)
      {
        const double tol = 1e-9 * (hi[ax] - lo[ax]);
        for (double plane : { lo[ax], hi[ax] })
        {
          onBox = onBox ||
            (std::fabs(a[ax] - plane) <= tol && std::fabs(b[ax] - plane) <= tol &&
              std::fabs(c[ax] - plane) <= tol);
        }
      }
      m.BoundaryOnBox = m.BoundaryOnBox && onBox;
    }
  }
  m.VolumeRelError = std::fabs(vsum - boxV) / boxV;
  m.AreaRelError = std::fabs(area - boxA) / boxA;
  return m;
}

} // namespace stability
} // namespace tetracast

#endif
