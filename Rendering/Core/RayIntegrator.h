// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file RayIntegrator.h
 * @brief Private: transfer-function preparation and the per-segment integration rules.
 *
 * Along one cell segment of length L the scalar is linear (paper eq. 1), so the optical
 * properties are known functions of the distance. Three rules integrate the emission-absorption
 * model C = int c(x) tau(x) exp(-int_0^x tau) dx, alpha = 1 - exp(-int_0^L tau):
 *
 * - Trapezoid (paper section 2.3): transfer function at the two face values only, extinction
 *   averaged, colour averaged. Fastest; wrong when the transfer function has features inside
 *   the scalar interval of a cell.
 * - StiffAware: the segment is split where the scalar crosses a transfer-function node, so
 *   colour and opacity are linear in distance on each piece; the optical depth of a piece is
 *   exact (closed form for both conventions), and the emission uses a rule that is exact for
 *   constant extinction with linear colour, applied on sub-pieces of bounded optical depth.
 *   Opaque pieces (unit distance 1e-4 of a cell) therefore keep their front colour, and the
 *   accumulated opacity is exact Beer-Lambert whatever the step.
 * - Reference: uniform fine midpoint sub-steps, the converged reference for error figures.
 *
 * Transmittance is accumulated multiplicatively, so opacity stays in [0,1] by construction.
 */
#ifndef tetracast_RayIntegrator_h
#define tetracast_RayIntegrator_h

#include "TetraRayCaster.h"

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

namespace tetracast
{

/// Opacities are clamped below 1 so that the exponential convention stays finite: alpha = 1
/// over one unit distance becomes an optical depth of about 20.7 per unit.
constexpr double MaxAlpha = 1.0 - 1e-9;

/// E for constant extinction: (1 - e^-T) / T, written so that 1 - E keeps its precision.
inline double ConstantE(double T)
{
  return T < 1e-3 ? 1.0 - T * (0.5 - T * (1.0 / 6.0 - T * (1.0 / 24.0))) : -std::expm1(-T) / T;
}

/// The colour and opacity functions merged onto one sorted node list. Interval 0 is left of
/// the first node, interval k in 1..n-1 spans [X[k-1], X[k]], interval n is right of the last
/// node; each interval stores both end values, so steps at nodes are represented exactly.
struct PreparedTF
{
  struct Interval
  {
    double X0, InvDX;
    double A0, DA; ///< alpha(s) = A0 + DA * (s - X0) * InvDX
    double C0[3], DC[3];
  };
  std::vector<double> X;
  std::vector<Interval> Iv;
  double InvUnit = 1.0;
  double UnitDistance = 1.0;
  double MinSpacing = 0.0; ///< smallest node spacing (Reference sub-stepping)
  bool Exponential = true;

  bool Prepare(const TransferFunction& tf, std::string& error);

  int Locate(double s) const
  {
    const int n = static_cast<int>(this->X.size());
    int k = static_cast<int>(std::upper_bound(this->X.begin(), this->X.end(), s) - this->X.begin());
    if (k == n && n >= 2 && s == this->X[n - 1])
    {
      k = n - 1;
    }
    return k;
  }

  void Eval(int k, double s, double& a, double c[3]) const
  {
    const Interval& iv = this->Iv[k];
    double u = (s - iv.X0) * iv.InvDX;
    u = u < 0.0 ? 0.0 : (u > 1.0 ? 1.0 : u);
    a = iv.A0 + iv.DA * u;
    c[0] = iv.C0[0] + iv.DC[0] * u;
    c[1] = iv.C0[1] + iv.DC[1] * u;
    c[2] = iv.C0[2] + iv.DC[2] * u;
  }

  void Eval(double s, double& a, double c[3]) const { this->Eval(this->Locate(s), s, a, c); }

  /// Extinction per unit length for opacity @a a (DESIGN.md opacity convention).
  double Tau(double a) const
  {
    if (this->Exponential)
    {
      return -std::log1p(-std::min(a, MaxAlpha)) * this->InvUnit;
    }
    return a * this->InvUnit;
  }

  /// Mean extinction over a piece on which alpha is linear from @a aa to @a ab. Linear
  /// convention: exact average. Exponential: closed form of int -ln(1 - alpha), with a series
  /// in (beta1 - beta0) / (beta1 + beta0) where the closed form cancels.
  double MeanTau(double aa, double ab) const
  {
    if (!this->Exponential)
    {
      return 0.5 * (aa + ab) * this->InvUnit;
    }
    aa = std::min(aa, MaxAlpha);
    ab = std::min(ab, MaxAlpha);
    const double ba = 1.0 - aa, bb = 1.0 - ab;
    const double x = (bb - ba) / (bb + ba);
    if (std::fabs(x) < 0.05)
    {
      const double x2 = x * x;
      const double r =
        -std::log1p(-0.5 * (aa + ab)) + x2 * (1.0 / 6.0 + x2 * (1.0 / 20.0 + x2 * (1.0 / 42.0)));
      return r * this->InvUnit;
    }
    const double r = 1.0 - (bb * std::log1p(-ab) - ba * std::log1p(-aa)) / (bb - ba);
    return r * this->InvUnit;
  }

  /// Mean extinction from the end extinctions @a ta, tb (per unit length) of a piece with
  /// alpha linear from @a aa to @a ab: the trapezoid value minus the exact convexity correction
  /// sum x^2k / (2k+1), x = (beta1 - beta0) / (beta1 + beta0), for the exponential convention;
  /// no logarithm beyond those of the end values. Far from constant it uses MeanTau().
  double MeanTauFromEnds(double aa, double ab, double ta, double tb) const
  {
    if (!this->Exponential)
    {
      return 0.5 * (ta + tb);
    }
    const double ba = 1.0 - std::min(aa, MaxAlpha), bb = 1.0 - std::min(ab, MaxAlpha);
    const double x = (bb - ba) / (bb + ba);
    if (std::fabs(x) >= 0.05)
    {
      return this->MeanTau(aa, ab);
    }
    const double x2 = x * x;
    const double corr = x2 * (1.0 / 3.0 + x2 * (1.0 / 5.0 + x2 * (1.0 / 7.0 + x2 * (1.0 / 9.0))));
    return std::max(0.0, 0.5 * (ta + tb) - corr * this->InvUnit);
  }

  /**
   * E = int_0^1 exp(-T(u)) du for a (sub-)piece of length @a len with end extinctions @a ta,
   * @a tb and exact mean @a tm (T = len tm). Where the extinction varies, emission is weighted
   * towards the denser end: the extinction profile is taken as the quadratic with these end
   * values and this mean (exact for the linear convention), and E follows from two-point
   * Gauss-Legendre, accurate to about T^4 / 4000 for the bounded sub-piece depths used here.
   * When that weighting cannot matter (@a dc: largest colour change across the piece) or the
   * piece is very deep (emission at its front), the constant-extinction value is used.
   */
  double EmissionE(double aa, double ab, double ta, double tb, double tm, double len, double dc)
    const
  {
    const double T = len * tm;
    if (T * dc < 2e-4 || T > 4.0 || std::fabs(tb - ta) <= 1e-6 * (ta + tb))
    {
      return ConstantE(T);
    }
    constexpr double g0 = 0.21132486540518711775, g1 = 0.78867513459481288225;
    if (this->Exponential && std::fabs(ab - aa) > 0.05 * (2.0 - aa - ab))
    {
      // Strongly varying -ln(1 - alpha) (a spike): exact partial depths at the Gauss nodes.
      const double da = ab - aa;
      const double T0 = len * g0 * this->MeanTau(aa, aa + da * g0);
      const double T1 = len * g1 * this->MeanTau(aa, aa + da * g1);
      return 0.5 * (std::exp(-T0) + std::exp(-T1));
    }
    const double k = 6.0 * (tm - 0.5 * (ta + tb));
    auto depth = [&](double u)
    { return len * u * (ta + 0.5 * (tb - ta) * u + k * (0.5 * u - u * u / 3.0)); };
    return 0.5 * (std::exp(-depth(g0)) + std::exp(-depth(g1)));
  }
};

/// Running front-to-back state: premultiplied colour and transmittance.
struct RayAccum
{
  double R = 0.0, G = 0.0, B = 0.0;
  double Transmittance = 1.0;
};

/**
 * Emission of a sub-piece with colour linear from @a ca to @a cb and optical depth T(u),
 * u in [0,1], T(1) = @a T. With W = 1 - e^-T and E = int_0^1 e^-T(u) du, integration by parts
 * gives C = int c dW = ca (1 - E) + cb (E - e^-T) exactly; both weights are non-negative and sum
 * to the opacity W. @a E comes from EmissionE() or, for constant extinction, from ConstantE().
 */
inline void EmitLinear(RayAccum& acc, double T, double E, const double ca[3], const double cb[3])
{
  const double W = -std::expm1(-T);
  const double oneMinusE = std::min(W, std::max(0.0, 1.0 - E));
  const double wa = oneMinusE * acc.Transmittance;
  const double wb = (W - oneMinusE) * acc.Transmittance;
  acc.R += wa * ca[0] + wb * cb[0];
  acc.G += wa * ca[1] + wb * cb[1];
  acc.B += wa * ca[2] + wb * cb[2];
  acc.Transmittance *= 1.0 - W;
}

/// Emission of a homogeneous step of optical depth @a T and colour @a c.
inline void EmitConstant(RayAccum& acc, double T, const double c[3])
{
  const double W = -std::expm1(-T) * acc.Transmittance;
  acc.R += W * c[0];
  acc.G += W * c[1];
  acc.B += W * c[2];
  acc.Transmittance *= std::exp(-T);
}

/// Shading parameters resolved per ray (the view direction changes per ray in perspective).
struct RayShader
{
  double Ambient = 0.0, Diffuse = 1.0, Specular = 0.0, Power = 1.0;
  int NumLights = 0;
  const double* LightDir = nullptr;   ///< 3 per light, unit, towards the light
  const double* LightColor = nullptr; ///< 3 per light
  double View[3] = { 0.0, 0.0, 1.0 }; ///< unit, from the sample towards the eye
  double Half[3 * 8];                 ///< Blinn half vectors for up to 8 lights
  double HeadDir[3];

  void SetView(const double d[3])
  {
    this->View[0] = -d[0];
    this->View[1] = -d[1];
    this->View[2] = -d[2];
    const double* ld = this->NumLights > 0 ? this->LightDir : this->View;
    const int nl = this->NumLights > 0 ? this->NumLights : 1;
    for (int l = 0; l < nl; ++l)
    {
      double h[3] = {
        ld[3 * l] + this->View[0], ld[3 * l + 1] + this->View[1], ld[3 * l + 2] + this->View[2]
      };
      const double len = std::sqrt(h[0] * h[0] + h[1] * h[1] + h[2] * h[2]);
      for (int k = 0; k < 3; ++k)
      {
        this->Half[3 * l + k] = len > 0.0 ? h[k] / len : this->View[k];
      }
    }
  }

  /// Two-sided Blinn-Phong with VTK's ambient/diffuse/specular weights; a zero or non-finite
  /// gradient shades as a surface facing the viewer, so no NaN can appear.
  void Shade(const double g[3], const double c[3], double out[3]) const
  {
    double n[3];
    const double len = std::sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2]);
    if (len > 0.0 && std::isfinite(len))
    {
      n[0] = g[0] / len;
      n[1] = g[1] / len;
      n[2] = g[2] / len;
    }
    else
    {
      n[0] = this->View[0];
      n[1] = this->View[1];
      n[2] = this->View[2];
    }
    if (n[0] * this->View[0] + n[1] * this->View[1] + n[2] * this->View[2] < 0.0)
    {
      n[0] = -n[0];
      n[1] = -n[1];
      n[2] = -n[2];
    }
    double diff[3] = { 0.0, 0.0, 0.0 }, spec[3] = { 0.0, 0.0, 0.0 };
    static const double white[3] = { 1.0, 1.0, 1.0 };
    const int nl = this->NumLights > 0 ? this->NumLights : 1;
    const double* ld = this->NumLights > 0 ? this->LightDir : this->View;
    const double* lc = this->NumLights > 0 ? this->LightColor : white;
    for (int l = 0; l < nl; ++l)
    {
      const double nl_ = n[0] * ld[3 * l] + n[1] * ld[3 * l + 1] + n[2] * ld[3 * l + 2];
      const double nh =
        n[0] * this->Half[3 * l] + n[1] * this->Half[3 * l + 1] + n[2] * this->Half[3 * l + 2];
      const double dterm = nl_ > 0.0 ? nl_ : 0.0;
      const double sterm = (nh > 0.0 && nl_ > 0.0) ? std::pow(nh, this->Power) : 0.0;
      for (int k = 0; k < 3; ++k)
      {
        diff[k] += lc[3 * l + k] * dterm;
        spec[k] += lc[3 * l + k] * sterm;
      }
    }
    for (int k = 0; k < 3; ++k)
    {
      const double v = c[k] * (this->Ambient + this->Diffuse * diff[k]) + this->Specular * spec[k];
      out[k] = v < 0.0 ? 0.0 : (v > 1.0 ? 1.0 : v);
    }
  }
};

} // namespace tetracast

#endif
