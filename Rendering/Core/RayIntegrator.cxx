// SPDX-License-Identifier: BSD-3-Clause
#include "RayIntegrator.h"

#include <limits>

namespace tetracast
{

namespace
{

/// Value of a piecewise-linear function of @a comps components at @a s, as the limit from the
/// left (side < 0) or the right (side > 0), so duplicated nodes (steps) keep both values.
void EvalSide(const std::vector<double>& xs,
  const float* ys,
  int comps,
  bool clamp,
  double s,
  int side,
  const double* empty,
  double* out)
{
  const std::size_t n = xs.size();
  if (n == 0)
  {
    std::copy(empty, empty + comps, out);
    return;
  }
  const bool left = s < xs[0] || (s == xs[0] && side < 0 && n > 1);
  const bool right = s > xs[n - 1] || (s == xs[n - 1] && side > 0 && n > 1);
  if (left || right)
  {
    const std::size_t j = left ? 0 : n - 1;
    for (int c = 0; c < comps; ++c)
    {
      out[c] = clamp ? static_cast<double>(ys[comps * j + c]) : 0.0;
    }
    return;
  }
  if (n == 1)
  {
    for (int c = 0; c < comps; ++c)
    {
      out[c] = ys[c];
    }
    return;
  }
  // Segment [x_j, x_j+1] holding s, from the side asked for.
  std::size_t j;
  if (side < 0)
  {
    j = static_cast<std::size_t>(std::lower_bound(xs.begin(), xs.end(), s) - xs.begin());
    j = j == 0 ? 0 : j - 1;
  }
  else
  {
    j = static_cast<std::size_t>(std::upper_bound(xs.begin(), xs.end(), s) - xs.begin());
    j = j == 0 ? 0 : j - 1;
    j = std::min(j, n - 2);
  }
  const double x0 = xs[j], x1 = xs[j + 1];
  const double u = x1 > x0 ? std::min(1.0, std::max(0.0, (s - x0) / (x1 - x0))) : 1.0;
  for (int c = 0; c < comps; ++c)
  {
    const double y0 = ys[comps * j + c], y1 = ys[comps * (j + 1) + c];
    out[c] = y0 + (y1 - y0) * u;
  }
}

bool CheckNodes(const std::vector<double>& xs,
  std::size_t nvalues,
  int comps,
  const char* what,
  std::string& error)
{
  if (nvalues != xs.size() * comps)
  {
    error = std::string("TransferFunction: ") + what + " has mismatched node and value counts";
    return false;
  }
  for (std::size_t i = 0; i < xs.size(); ++i)
  {
    if (!std::isfinite(xs[i]) || (i > 0 && xs[i] < xs[i - 1]))
    {
      error = std::string("TransferFunction: ") + what + " nodes must be finite and sorted";
      return false;
    }
  }
  return true;
}

} // namespace

double PreparedTF::GradientFactor(double g) const
{
  if (!this->GradientOpacity)
  {
    return 1.0;
  }
  const double m = std::isnan(g) ? 0.0 : std::min(this->GradientMax, this->GradientScale * g);
  static const double one[1] = { 1.0 };
  double f;
  EvalSide(this->GradientX, this->GradientY.data(), 1, this->ClampGradient, m, 1, one, &f);
  return std::min(1.0, std::max(0.0, f));
}

std::vector<int> PreparedTF::OpaquePrefix() const
{
  std::vector<int> prefix(this->Iv.size() + 1, 0);
  for (std::size_t k = 0; k < this->Iv.size(); ++k)
  {
    prefix[k + 1] = prefix[k] + (this->Iv[k].Transparent ? 0 : 1);
  }
  return prefix;
}

bool PreparedTF::Prepare(const TransferFunction& tf, std::string& error)
{
  if (tf.OpacityX.empty())
  {
    error = "TransferFunction: the opacity function is empty";
    return false;
  }
  if (!CheckNodes(tf.OpacityX, tf.OpacityY.size(), 1, "opacity", error) ||
    !CheckNodes(tf.ColorX, tf.ColorRGB.size(), 3, "colour", error))
  {
    return false;
  }
  if (!(tf.UnitDistance > 0.0) || !std::isfinite(tf.UnitDistance))
  {
    error = "TransferFunction: UnitDistance must be positive and finite";
    return false;
  }
  for (float y : tf.OpacityY)
  {
    if (!std::isfinite(y))
    {
      error = "TransferFunction: non-finite opacity";
      return false;
    }
  }
  for (float y : tf.ColorRGB)
  {
    if (!std::isfinite(y))
    {
      error = "TransferFunction: non-finite colour";
      return false;
    }
  }
  if (!CheckNodes(tf.GradientOpacityX, tf.GradientOpacityY.size(), 1, "gradient opacity", error))
  {
    return false;
  }
  this->GradientOpacity = false;
  for (float y : tf.GradientOpacityY)
  {
    if (!std::isfinite(y))
    {
      error = "TransferFunction: non-finite gradient opacity";
      return false;
    }
    this->GradientOpacity = this->GradientOpacity || y != 1.0f;
  }
  if (!tf.GradientOpacityX.empty() &&
    (!(tf.GradientOpacityScale > 0.0) || !std::isfinite(tf.GradientOpacityScale) ||
      !(tf.GradientOpacityMaxMagnitude > 0.0)))
  {
    error = "TransferFunction: GradientOpacityScale must be positive and finite, "
            "GradientOpacityMaxMagnitude positive";
    return false;
  }
  // Without clamping the function is 0 outside its nodes: not 1 everywhere.
  this->GradientOpacity = this->GradientOpacity ||
    (!tf.ClampGradientOpacity && !tf.GradientOpacityX.empty());
  this->GradientX = tf.GradientOpacityX;
  this->GradientY = tf.GradientOpacityY;
  this->ClampGradient = tf.ClampGradientOpacity;
  this->GradientScale = tf.GradientOpacityScale;
  this->GradientMax = tf.GradientOpacityMaxMagnitude;
  this->Exponential = tf.Convention == OpacityConvention::Exponential;
  this->UnitDistance = tf.UnitDistance;
  this->InvUnit = 1.0 / tf.UnitDistance;

  this->X.clear();
  this->X.insert(this->X.end(), tf.OpacityX.begin(), tf.OpacityX.end());
  this->X.insert(this->X.end(), tf.ColorX.begin(), tf.ColorX.end());
  std::sort(this->X.begin(), this->X.end());
  this->X.erase(std::unique(this->X.begin(), this->X.end()), this->X.end());
  const int n = static_cast<int>(this->X.size());
  this->MinSpacing = std::numeric_limits<double>::infinity();
  for (int i = 1; i < n; ++i)
  {
    this->MinSpacing = std::min(this->MinSpacing, this->X[i] - this->X[i - 1]);
  }

  // No colour function means white, i.e. VTK's gray ramp left to the VTK layer.
  static const double white[3] = { 1.0, 1.0, 1.0 };
  static const double zero[1] = { 0.0 };
  auto sample = [&](double s, int side, double& a, double c[3])
  {
    EvalSide(tf.OpacityX, tf.OpacityY.data(), 1, tf.ClampOpacity, s, side, zero, &a);
    EvalSide(tf.ColorX, tf.ColorRGB.data(), 3, tf.ClampColor, s, side, white, c);
    a = std::min(1.0, std::max(0.0, a));
    for (int k = 0; k < 3; ++k)
    {
      c[k] = std::min(1.0, std::max(0.0, c[k]));
    }
  };
  this->Iv.assign(n + 1, Interval());
  for (int k = 0; k <= n; ++k)
  {
    Interval& iv = this->Iv[k];
    double a0, a1, c0[3], c1[3];
    if (k == 0 || k == n)
    {
      // Outside the merged nodes both functions are outside their own node ranges: constant,
      // either the end value (clamped) or zero/black.
      const bool first = k == 0;
      const std::size_t no = tf.OpacityY.size(), nc = tf.ColorX.size();
      a0 = tf.ClampOpacity ? static_cast<double>(tf.OpacityY[first ? 0 : no - 1]) : 0.0;
      a0 = std::min(1.0, std::max(0.0, a0));
      for (int c = 0; c < 3; ++c)
      {
        c0[c] = nc == 0
          ? 1.0
          : (tf.ClampColor ? static_cast<double>(tf.ColorRGB[3 * (first ? 0 : nc - 1) + c]) : 0.0);
        c0[c] = std::min(1.0, std::max(0.0, c0[c]));
      }
      const double s = first ? this->X[0] : this->X[n - 1];
      a1 = a0;
      std::copy(c0, c0 + 3, c1);
      iv.X0 = s;
      iv.Pre = 1.0;
      iv.InvDX = 0.0;
    }
    else
    {
      sample(this->X[k - 1], 1, a0, c0);
      sample(this->X[k], -1, a1, c1);
      iv.X0 = this->X[k - 1];
      const double dx = this->X[k] - this->X[k - 1];
      iv.Pre = std::isfinite(1.0 / dx) ? 1.0 : std::ldexp(1.0, 600);
      iv.InvDX = 1.0 / (dx * iv.Pre);
    }
    iv.A0 = a0;
    iv.DA = a1 - a0;
    iv.Transparent = a0 <= 0.0 && a1 <= 0.0;
    for (int c = 0; c < 3; ++c)
    {
      iv.C0[c] = c0[c];
      iv.DC[c] = c1[c] - c0[c];
    }
  }

  this->Lut.clear();
  this->LutMixed.clear();
  const Interval& first = this->Iv.front();
  const Interval& last = this->Iv.back();
  this->LoTau = this->Tau(first.A0);
  this->HiTau = this->Tau(last.A0);
  for (int c = 0; c < 3; ++c)
  {
    this->LoC[c] = first.C0[c];
    this->HiC[c] = last.C0[c];
  }
  this->LutLo = this->X.front();
  this->LutHi = this->X.back();
  // Only for a finite bin width and finite table values (extreme node spacings or unit
  // distances keep the exact evaluation).
  this->LutScale = LutN / (this->LutHi - this->LutLo);
  if (n >= 2 && this->LutHi > this->LutLo && std::isfinite(this->LutHi - this->LutLo) &&
    std::isfinite(this->LutScale) && this->LutScale > 0.0)
  {
    // Per sample: tau, r, g, b, beta = 1 - min(alpha, MaxAlpha).
    std::vector<double> v(5 * static_cast<std::size_t>(LutN + 1));
    const double h = (this->LutHi - this->LutLo) / LutN;
    int k = 1;
    for (int i = 0; i <= LutN; ++i)
    {
      const double s = i == LutN ? this->LutHi : this->LutLo + i * h;
      while (k < n - 1 && s > this->X[k])
      {
        ++k;
      }
      double a, c[3];
      this->Eval(k, s, a, c);
      v[5 * i] = this->Tau(a);
      std::copy(c, c + 3, &v[5 * i + 1]);
      v[5 * i + 4] = 1.0 - std::min(a, MaxAlpha);
    }
    bool finite = true;
    for (double x : v)
    {
      finite = finite && std::isfinite(x);
    }
    if (!finite)
    {
      return true;
    }
    this->Lut.resize(8 * static_cast<std::size_t>(LutN));
    this->LutMixed.assign(LutN, 0);
    k = 1;
    for (int i = 0; i < LutN; ++i)
    {
      double* e = &this->Lut[8 * static_cast<std::size_t>(i)];
      const double* v0 = &v[5 * i];
      const double* v1 = &v[5 * (i + 1)];
      e[0] = v0[0];
      for (int q = 1; q < 4; ++q)
      {
        e[q] = v0[q];
        e[4 + q] = v1[q] - v0[q];
      }
      // Exponential: beta is linear inside a bin without a node, so tau(s) = tau_i -
      // ln(1 + w q) / unit with q = dbeta / beta_i, evaluated by a short series (TableTau).
      e[4] = this->Exponential ? (v1[4] - v0[4]) / v0[4] : v1[0] - v0[0];
      // Checked at the bin centre against the exact value: bins where the table is not exact
      // to 1e-9 relative (a node, the alpha clamp, |q| too large for the series) are
      // evaluated exactly by LookUp.
      const double sm = this->LutLo + (i + 0.5) * h;
      while (k < n - 1 && sm > this->X[k])
      {
        ++k;
      }
      double a, c[3];
      this->Eval(k, sm, a, c);
      const double exact = this->Tau(a);
      const double table = this->TableTau(e, 0.5);
      const bool ok = std::isfinite(e[4]) &&
        (!this->Exponential || std::fabs(e[4]) <= 1.0 / 64.0) &&
        std::fabs(table - exact) <= 1e-9 * exact;
      this->LutMixed[i] = ok ? 0 : 1;
    }
    for (int j = 0; j < n; ++j)
    {
      const int b = static_cast<int>((this->X[j] - this->LutLo) * this->LutScale);
      for (int i = std::max(0, b - 1); i <= std::min(LutN - 1, b + 1); ++i)
      {
        this->LutMixed[i] = 1;
      }
    }
  }
  return true;
}

} // namespace tetracast
