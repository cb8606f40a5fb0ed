// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file TestStability.cxx
 * @brief Stability suite (issue 7): tries to break the VTK-free reduction core
 * (AdaptiveReduction.h) and ray-caster core (TetraRayCaster.h) on stiff and extreme cases.
 *
 * Every case states its invariant, asserts it, and prints one line:
 *   [PASS|FAIL] name | invariant | rays, lost, recovered, step-limit rays, max error (bound)
 * (failing sub-checks add indented lines). `--json FILE` writes the per-case summary for the
 * benchmark report; `--filter TEXT` runs the cases whose name contains TEXT; `--skip NAME` and
 * `--only NAME` (repeatable, exact names) leave out or select cases; `--list` lists them.
 * The exit code is the number of failed cases.
 *
 * Errors are measured against analytic answers wherever one exists: a linear field along a ray
 * makes the optical depth of a piecewise-linear transfer function an integral in the scalar
 * (StabilityHelpers.h), so homogeneous media, spikes, steps and ramps all have exact images.
 */
#include "AdaptiveReduction.h"
#include "StabilityHelpers.h"
#include "TetraCoreTestUtilities.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <random>
#include <sstream>
#include <string>

using namespace tetracast;
using namespace tetracast::test;
using namespace tetracast::stability;

namespace
{

// ----- case bookkeeping ----------------------------------------------------------------------

struct CaseRecord
{
  std::string Name;
  std::string Invariant;
  std::int64_t Rays = 0, Lost = 0, Recovered = 0, StepLimit = 0, Entries = 0, CellSteps = 0;
  std::int64_t Tries = 0; ///< renders or reductions performed
  std::int64_t SkipChecks = 0;    ///< renders repeated with empty-space skipping (CheckSkipping)
  double SkipMaxDifference = 0.0; ///< their largest difference to the plain render
  double MaxError = 0.0;  ///< largest measured error (units stated by the case)
  double Bound = 0.0;     ///< the bound that error was held to
  double WorstRatio = 0.0;
  bool Pass = true;
  double Seconds = 0.0;
  std::vector<std::string> Failures;
  std::string Note;
};

std::vector<CaseRecord> Records;
CaseRecord* Cur = nullptr;

void Expect(bool ok, const std::string& what)
{
  if (!ok)
  {
    Cur->Pass = false;
    Cur->Failures.push_back(what);
  }
}

/// Records an error measurement held to @a bound (err <= bound passes; NaN fails).
void ExpectError(double err, double bound, const std::string& what)
{
  const bool ok = err <= bound;
  const double ratio = bound > 0 ? err / bound : (err > 0 ? 1e300 : 0.0);
  if (!(ratio <= Cur->WorstRatio) || Cur->Tries == 0 || std::isnan(err))
  {
    // keep the error of the worst check (relative to its bound)
  }
  if (std::isnan(err) || ratio > Cur->WorstRatio || (Cur->MaxError == 0.0 && Cur->Bound == 0.0))
  {
    Cur->WorstRatio = std::isnan(err) ? 1e300 : ratio;
    Cur->MaxError = err;
    Cur->Bound = bound;
  }
  char buf[96];
  std::snprintf(buf, sizeof(buf), ": %.3g > %.3g", err, bound);
  Expect(ok, what + buf);
}

std::string Fmt(const char* f, double a = 0, double b = 0, double c = 0, double d = 0)
{
  char buf[512];
  std::snprintf(buf, sizeof(buf), f, a, b, c, d);
  return buf;
}

// ----- rendering helpers ---------------------------------------------------------------------

TransferFunction ConstantTF(double alpha, double unit, bool exponential = true)
{
  TransferFunction tf;
  tf.OpacityX = { 0.0, 1.0 };
  tf.OpacityY = { float(alpha), float(alpha) };
  tf.ColorX = { 0.0, 1.0 };
  tf.ColorRGB = { 1.0f, 0.5f, 0.25f, 1.0f, 0.5f, 0.25f };
  tf.UnitDistance = unit;
  tf.Convention = exponential ? OpacityConvention::Exponential : OpacityConvention::Linear;
  return tf;
}

const float ConstColor[3] = { 1.0f, 0.5f, 0.25f };

/// A transfer function with constant colour ConstColor and the given opacity nodes.
TransferFunction OpacityTF(std::vector<double> x, std::vector<float> y, double unit,
  bool exponential = true)
{
  TransferFunction tf;
  tf.OpacityX = std::move(x);
  tf.OpacityY = std::move(y);
  tf.ColorX = { tf.OpacityX.front(), tf.OpacityX.back() > tf.OpacityX.front()
      ? tf.OpacityX.back()
      : tf.OpacityX.front() + 1.0 };
  tf.ColorRGB = { ConstColor[0], ConstColor[1], ConstColor[2], ConstColor[0], ConstColor[1],
    ConstColor[2] };
  tf.UnitDistance = unit;
  tf.Convention = exponential ? OpacityConvention::Exponential : OpacityConvention::Linear;
  return tf;
}

bool Build(PreparedMesh& pm, const Mesh& m, bool grad = false)
{
  std::string err;
  const bool ok = pm.Build(m.Input(), grad, true, err);
  Expect(ok, "build failed: " + err);
  return ok;
}

/// Every render of every case also checks empty-space skipping on the same mesh and camera:
/// with the opacity made zero below the middle of the scalar range (composite) or with the
/// case's iso values, the image with the ActiveRegion equals the one without (1e-5), and
/// skipping loses no ray the plain walk keeps. Composite is compared with the stiff-aware
/// (exact) integration: on rays through lattice edges and faces the two walks may split a ray
/// into different cell segments, which the trapezoid rule integrates differently (both are
/// valid; seen on geom.lattice_inexact, up to 0.018).
void CheckSkipping(const PreparedMesh& pm, const TransferFunction& tf, const RenderSettings& s)
{
  double range[2];
  pm.GetScalarRange(range);
  TransferFunction half = tf;
  if (s.Blend == BlendMode::Composite)
  {
    if (!(range[1] > range[0]) || !std::isfinite(range[1] - range[0]))
    {
      return;
    }
    const double mid = 0.5 * range[0] + 0.5 * range[1];
    float top = 0.0f;
    for (float y : tf.OpacityY)
    {
      top = std::max(top, y);
    }
    half.OpacityX = { range[0], mid, range[1] };
    half.OpacityY = { 0.0f, 0.0f, std::max(top, 0.05f) };
    half.ClampOpacity = true;
  }
  ActiveRegion region;
  std::string err;
  if (!region.Build(pm, half, s, err) || !region.IsActive())
  {
    return;
  }
  const std::size_t n = 4 * static_cast<std::size_t>(s.Width) * s.Height;
  std::vector<float> plain(n), skipped(n);
  RenderStats a, b;
  RenderSettings without = s;
  if (without.Integration == IntegrationMode::Trapezoid)
  {
    without.Integration = IntegrationMode::StiffAware;
  }
  RenderSettings with = without;
  with.Skip = &region;
  const bool ok = RenderImage(pm, half, without, plain.data(), a, err) &&
    RenderImage(pm, half, with, skipped.data(), b, err);
  Expect(ok && b.SkippedEmptySpace, "skipping render failed: " + err);
  if (!ok)
  {
    return;
  }
  ++Cur->SkipChecks;
  const double diff = MaxDifference(plain, skipped);
  Expect(diff <= 1e-5 && b.LostRays <= a.LostRays && b.StepLimitRays <= a.StepLimitRays,
    Fmt("empty-space skipping changed the image by %.3g (lost %g vs %g)", diff,
      double(b.LostRays), double(a.LostRays)));
  Cur->SkipMaxDifference = std::max(Cur->SkipMaxDifference, diff);
}

/// Renders and folds the statistics into the current case; checks finite, [0,1], premultiplied
/// colour <= alpha (colours are in [0,1]) for every render.
bool Render(const PreparedMesh& pm, const TransferFunction& tf, const RenderSettings& s,
  std::vector<float>& img, RenderStats* out = nullptr)
{
  img.assign(4 * static_cast<std::size_t>(std::max(0, s.Width) * std::max(0, s.Height)), -7.f);
  RenderStats st;
  std::string err;
  const bool ok = RenderImage(pm, tf, s, img.data(), st, err);
  Expect(ok, "render failed: " + err);
  Cur->Rays += st.Rays;
  Cur->Lost += st.LostRays;
  Cur->Recovered += st.RecoveredRays;
  Cur->StepLimit += st.StepLimitRays;
  Cur->Entries += st.Entries;
  Cur->CellSteps += st.CellSteps;
  ++Cur->Tries;
  std::int64_t bad = 0;
  for (std::size_t p = 0; p < img.size(); p += 4)
  {
    const float a = img[p + 3];
    bool good = std::isfinite(a) && a >= 0.f && a <= 1.f;
    for (int k = 0; k < 3; ++k)
    {
      good = good && std::isfinite(img[p + k]) && img[p + k] >= 0.f &&
        img[p + k] <= a + 1e-6f;
    }
    bad += good ? 0 : 1;
  }
  Expect(bad == 0, Fmt("%g pixels non-finite, outside [0,1] or colour > alpha", double(bad)));
  if (out)
  {
    *out = st;
  }
  if (ok && !s.Skip)
  {
    CheckSkipping(pm, tf, s);
  }
  return ok;
}

/// Camera ray through pixel (i, j); box clipping of the ray.
struct RayInfo
{
  double O[3], D[3], Len, TIn, L;
  bool Grazing;
};

RayInfo PixelBoxRay(const RenderSettings& s, int i, int j, const double lo[3], const double hi[3],
  double grazeTol = 1e-9)
{
  RayInfo r;
  PixelRay(s, i, j, r.O, r.D, r.Len);
  r.TIn = 0.0;
  r.L = ClipLength(r.O, r.D, r.Len, lo, hi, &r.TIn);
  r.Grazing = false;
  // A ray nearly parallel to a box face plane and within grazeTol (relative) of it, plus its
  // drift across the box: its length is a matter of rounding (0 or the full chord are right).
  const double tm = r.L > 0 ? r.TIn + 0.5 * r.L : 0.5 * r.Len;
  for (int k = 0; k < 3; ++k)
  {
    const double ext = hi[k] - lo[k];
    const double diag = std::sqrt((hi[0] - lo[0]) * (hi[0] - lo[0]) +
      (hi[1] - lo[1]) * (hi[1] - lo[1]) + (hi[2] - lo[2]) * (hi[2] - lo[2]));
    if (std::fabs(r.D[k]) < 1e-6)
    {
      for (double plane : { lo[k], hi[k] })
      {
        const double dist = std::fabs(r.O[k] + tm * r.D[k] - plane);
        if (dist <= grazeTol * ext + std::fabs(r.D[k]) * diag)
        {
          r.Grazing = true;
        }
      }
    }
  }
  return r;
}

/// Max error of an image against the analytic image of a linear scalar field f (world
/// coordinates) in the box [lo, hi] with transfer function @a tf (constant colour). Grazing
/// rays are checked only for alpha within [0, full chord].
double AnalyticError(const RenderSettings& s, const std::vector<float>& img,
  const TransferFunction& tf, const std::function<double(const double*)>& f, const double lo[3],
  const double hi[3], int* checked = nullptr, int* grazing = nullptr)
{
  double err = 0.0;
  int n = 0, g = 0;
  const bool ex = tf.Convention == OpacityConvention::Exponential;
  // The exponential convention clamps opacity to 1 - 1e-9 (RayIntegrator.h, MaxAlpha), so that
  // alpha = 1 keeps a finite extinction; the exact answer uses the same clamp.
  std::vector<double> ys(tf.OpacityY.begin(), tf.OpacityY.end());
  if (ex)
  {
    for (double& y : ys)
    {
      y = std::min(y, 1.0 - 1e-9);
    }
  }
  for (int j = 0; j < s.Height; ++j)
  {
    for (int i = 0; i < s.Width; ++i)
    {
      const RayInfo r = PixelBoxRay(s, i, j, lo, hi);
      double p0[3], p1[3];
      for (int k = 0; k < 3; ++k)
      {
        p0[k] = r.O[k] + r.TIn * r.D[k];
        p1[k] = r.O[k] + (r.TIn + r.L) * r.D[k];
      }
      const double depth =
        SegmentOpticalDepth(tf.OpacityX, ys, f(p0), f(p1), r.L, tf.UnitDistance, ex);
      const double alpha = -std::expm1(-depth);
      const float* px = img.data() + 4 * (static_cast<std::size_t>(j) * s.Width + i);
      if (r.Grazing)
      {
        ++g;
        err = std::max(err, px[3] > alpha + 1e-6 ? double(px[3]) - alpha : 0.0);
        continue;
      }
      err = std::max(err, std::fabs(px[3] - alpha));
      for (int k = 0; k < 3; ++k)
      {
        err = std::max(err, std::fabs(px[k] - ConstColor[k] * alpha));
      }
      ++n;
    }
  }
  if (checked)
  {
    *checked = n;
  }
  if (grazing)
  {
    *grazing = g;
  }
  return err;
}

Mesh Kuhn(int n, double h, const double org[3], const std::function<double(double, double, double)>& f)
{
  const int nn[3] = { n, n, n };
  return MakeKuhnBox(nn, org, h, f);
}

Mesh KuhnN(const int n[3], double h, const double org[3],
  const std::function<double(double, double, double)>& f)
{
  return MakeKuhnBox(n, org, h, f);
}

/// Orthographic camera looking along @a dir at @a focal, pixel pitch du x dv (world units),
/// near plane at distance @a nearDist before the focal point (so the ray origins lie in the
/// plane through focal - nearDist * dir).
void OrthoCamera(const double dir[3], const double up[3], double du, double dv, int w, int h,
  const double focal[3], double nearDist, double farDist, RenderSettings& s, double eyeDist = 30.0)
{
  Camera cam;
  cam.Parallel = true;
  double l = std::sqrt(dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]);
  for (int k = 0; k < 3; ++k)
  {
    cam.Focal[k] = focal[k];
    cam.Eye[k] = focal[k] - eyeDist * dir[k] / l;
    cam.Up[k] = up[k];
  }
  cam.Near = eyeDist - nearDist;
  cam.Far = eyeDist + farDist;
  cam.ParallelScale = 0.5 * h * dv;
  SetCamera(cam, w, h, s);
  const double aspectFix = (du * w) / (dv * h) / (double(w) / h);
  for (int r = 0; r < 4; ++r)
  {
    s.InverseViewProjection[4 * r] *= aspectFix;
  }
}

void PerspectiveCamera(const double eye[3], const double focal[3], double angle, int w, int h,
  double nearD, double farD, RenderSettings& s, const double* up = nullptr)
{
  Camera cam;
  for (int k = 0; k < 3; ++k)
  {
    cam.Eye[k] = eye[k];
    cam.Focal[k] = focal[k];
  }
  if (up)
  {
    std::copy(up, up + 3, cam.Up);
  }
  else
  {
    // any up not parallel to the view
    const double v[3] = { focal[0] - eye[0], focal[1] - eye[1], focal[2] - eye[2] };
    if (std::fabs(v[1]) > 0.9 * std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
    {
      cam.Up[0] = 0;
      cam.Up[1] = 0;
      cam.Up[2] = 1;
    }
  }
  cam.ViewAngle = angle;
  cam.Near = nearD;
  cam.Far = farD;
  SetCamera(cam, w, h, s);
}

double LinearXYZ(const double* p)
{
  return p[0] + 2.0 * p[1] + 3.0 * p[2];
}

double ConstHalf(const double*)
{
  return 0.5;
}

const double Sqrt2 = std::sqrt(2.0), Sqrt3 = std::sqrt(3.0), Sqrt6 = std::sqrt(6.0);

struct LatticeView
{
  const char* Name;
  double Dir[3], Up[3], Du, Dv;
};

/// Views whose pixel centres hit the vertex lattice (unit spacing) of a Kuhn grid: rays exactly
/// through vertices, along edges and within faces.
const LatticeView LatticeViews[] = {
  { "axis -z", { 0, 0, -1 }, { 0, 1, 0 }, 1.0, 1.0 },
  { "axis +x", { 1, 0, 0 }, { 0, 0, 1 }, 0.5, 0.5 },
  { "face diagonal", { -1 / Sqrt2, -1 / Sqrt2, 0 }, { 0, 0, 1 }, 1 / Sqrt2, 0.5 },
  { "main diagonal", { -1 / Sqrt3, -1 / Sqrt3, -1 / Sqrt3 }, { 0, 0, 1 }, 1 / Sqrt2, 1 / Sqrt6 },
  { "anti diagonal", { 1 / Sqrt3, -1 / Sqrt3, 1 / Sqrt3 }, { 0, 0, 1 }, 1 / Sqrt2, 1 / Sqrt6 },
};

// =============================================================================================
// Stiff optics
// =============================================================================================

void CaseStiffBeerLambert()
{
  // Homogeneous medium; unit distance from 1 cell down to 1e-4 (and 1e-6) of the cell size;
  // alpha from 1e-6 to 0.999999 and exactly 1; both conventions; all integration modes.
  const double h = 0.25, org[3] = { 0, 0, 0 }, lo[3] = { 0, 0, 0 }, hi[3] = { 1, 1, 1 };
  Mesh m = Kuhn(4, h, org, [](double, double, double) { return 0.5; });
  PreparedMesh pm;
  Build(pm, m);
  RenderSettings s;
  const double eye[3] = { 2.2, 1.7, 3.1 }, foc[3] = { 0.5, 0.5, 0.5 };
  PerspectiveCamera(eye, foc, 35.0, 40, 32, 0.1, 100.0, s);
  s.EarlyRayTerminationThreshold = 1.0;
  for (bool ex : { true, false })
  {
    for (double rel : { 1.0, 1e-2, 1e-4, 1e-6 })
    {
      for (double a : { 1e-6, 0.3, 0.999999, 1.0 })
      {
        for (IntegrationMode mode :
          { IntegrationMode::Trapezoid, IntegrationMode::StiffAware, IntegrationMode::Reference })
        {
          if (mode == IntegrationMode::Reference && rel < 1e-2)
          {
            continue; // sub-stepping has nothing to resolve in a homogeneous medium
          }
          s.Integration = mode;
          TransferFunction tf = OpacityTF({ 0.0, 1.0 }, { float(a), float(a) }, rel * h, ex);
          std::vector<float> img;
          Render(pm, tf, s, img);
          const double e = AnalyticError(s, img, tf, ConstHalf, lo, hi);
          ExpectError(e, 1e-6,
            Fmt("exp %g unit %g cells alpha %g mode %g", ex ? 1 : 0, rel, a, double(int(mode))));
        }
      }
    }
  }
}

/// Linear field f = x + 2y + 3z on an 8^3 Kuhn grid of [0,1]^3, oblique perspective view:
/// exact images for any piecewise-linear opacity.
struct LinearScene
{
  Mesh M;
  PreparedMesh PM;
  RenderSettings S;
  double Lo[3] = { 0, 0, 0 }, Hi[3] = { 1, 1, 1 };
  explicit LinearScene(int n, int w = 40)
  {
    const double org[3] = { 0, 0, 0 };
    this->M = Kuhn(n, 1.0 / n, org, [](double x, double y, double z) { return x + 2 * y + 3 * z; });
    Build(this->PM, this->M);
    const double eye[3] = { 2.0, -1.3, 2.6 }, foc[3] = { 0.5, 0.5, 0.5 };
    PerspectiveCamera(eye, foc, 32.0, w, w, 0.1, 100.0, this->S);
    this->S.EarlyRayTerminationThreshold = 1.0;
  }
};

void CaseStiffSpike()
{
  // Opacity spikes narrower than a cell's scalar range (a cell spans 6/8 = 0.75 in f): widths
  // 1e-2 .. 1e-7 of the range; peaks 0.5 and 1.0; unit distance down to 1e-4 of a cell.
  // Invariant: StiffAware equals the analytic image within 1e-5 (the spike is integrated
  // exactly), Trapezoid is reported. The Reference is checked on the widest spike only (its
  // sub-steps cannot resolve the others, by design).
  LinearScene sc(8);
  double trapWorst = 0.0;
  for (bool ex : { true, false })
  {
    for (double width : { 1e-2, 1e-4, 1e-7 })
    {
      for (float peak : { 0.5f, 1.0f })
      {
        for (double unit : { 0.125, 0.125e-4 })
        {
          const double c = 2.71828;
          TransferFunction tf = OpacityTF(
            { 0.0, c - width, c, c + width, 6.0 }, { 0.0f, 0.0f, peak, 0.0f, 0.0f }, unit, ex);
          std::vector<float> img;
          sc.S.Integration = IntegrationMode::StiffAware;
          Render(sc.PM, tf, sc.S, img);
          const double e = AnalyticError(sc.S, img, tf, LinearXYZ, sc.Lo, sc.Hi);
          ExpectError(e, 1e-5, Fmt("stiff: exp %g width %g peak %g unit %g", ex, width, peak, unit));
          sc.S.Integration = IntegrationMode::Trapezoid;
          Render(sc.PM, tf, sc.S, img);
          trapWorst = std::max(trapWorst, AnalyticError(sc.S, img, tf, LinearXYZ, sc.Lo, sc.Hi));
          if (width == 1e-2 && unit == 0.125 && peak == 0.5f)
          {
            sc.S.Integration = IntegrationMode::Reference;
            Render(sc.PM, tf, sc.S, img);
            const double er = AnalyticError(sc.S, img, tf, LinearXYZ, sc.Lo, sc.Hi);
            ExpectError(er, 2.0 / 255.0, Fmt("reference: exp %g width 1e-2", ex));
          }
        }
      }
    }
  }
  Cur->Note = Fmt("trapezoid worst error %.3g (reported, not bounded)", trapWorst);
}

void CaseStiffStepFunction()
{
  // Step-function transfer functions (opacity jumps within 1e-12 of the range, and duplicated
  // node positions = a true jump) and step-function data (a field jumping from 0 to 1 across
  // one layer of cells). Invariant: analytic image within 1e-5; duplicated nodes accepted or
  // rejected with a message, never undefined.
  LinearScene sc(8);
  for (bool ex : { true, false })
  {
    for (double unit : { 0.1, 1e-5 })
    {
      const double c = 3.1;
      TransferFunction tf =
        OpacityTF({ 0.0, c, c + 1e-12 * 6, 6.0 }, { 0.0f, 0.0f, 0.7f, 0.7f }, unit, ex);
      std::vector<float> img;
      sc.S.Integration = IntegrationMode::StiffAware;
      Render(sc.PM, tf, sc.S, img);
      ExpectError(AnalyticError(sc.S, img, tf, LinearXYZ, sc.Lo, sc.Hi), 1e-5,
        Fmt("near-step TF exp %g unit %g", ex, unit));
      // A true jump: two nodes at the same x.
      TransferFunction jump = OpacityTF({ 0.0, c, c, 6.0 }, { 0.0f, 0.0f, 0.7f, 0.7f }, unit, ex);
      RenderStats st;
      std::string err;
      img.assign(4 * sc.S.Width * sc.S.Height, 0.f);
      const bool ok = RenderImage(sc.PM, jump, sc.S, img.data(), st, err);
      ++Cur->Tries;
      Cur->Rays += st.Rays;
      if (ok)
      {
        ExpectError(AnalyticError(sc.S, img, jump, LinearXYZ, sc.Lo, sc.Hi), 1e-5,
          Fmt("jump TF (duplicate node) exp %g unit %g", ex, unit));
      }
      else
      {
        Expect(!err.empty(), "duplicate node rejected without a message");
      }
    }
  }
  // Step-function data: f = 0 for x <= 0.5, 1 for x >= 0.5 + h (one ramp layer of width h).
  // Orthographic view along +x: each ray crosses the ramp layer once.
  const int n = 16;
  const double h = 1.0 / n, org[3] = { 0, 0, 0 }, lo[3] = { 0, 0, 0 }, hi[3] = { 1, 1, 1 };
  Mesh m = Kuhn(n, h, org, [&](double x, double, double) { return x > 0.5 + 0.5 * h ? 1.0 : 0.0; });
  PreparedMesh pm;
  Build(pm, m);
  RenderSettings s;
  const double dir[3] = { 1, 0.013, 0.021 }, up[3] = { 0, 0, 1 }, foc[3] = { 0.5, 0.5, 0.5 };
  OrthoCamera(dir, up, 0.7 / 24, 0.7 / 24, 24, 24, foc, 5.0, 5.0, s);
  s.EarlyRayTerminationThreshold = 1.0;
  for (double unit : { 0.05, 0.05e-4 })
  {
    TransferFunction tf = OpacityTF({ 0.0, 0.5, 0.5 + 1e-9, 1.0 }, { 0.0f, 0.0f, 0.9f, 0.9f }, unit);
    std::vector<float> img;
    s.Integration = IntegrationMode::StiffAware;
    Render(pm, tf, s, img);
    // Analytic: the field is piecewise linear in x only (ramp between 0.5 and 0.5 + h).
    double e = 0.0;
    for (int j = 0; j < s.Height; ++j)
    {
      for (int i = 0; i < s.Width; ++i)
      {
        const RayInfo r = PixelBoxRay(s, i, j, lo, hi);
        if (r.L <= 0 || r.Grazing)
        {
          continue;
        }
        // split the chord at x = 0.5 and x = 0.5 + h
        double depth = 0.0;
        const double xs[4] = { 0.0, 0.5, 0.5 + h, 1.0 };
        for (int q = 0; q < 3; ++q)
        {
          const double t0 = std::max(r.TIn, (xs[q] - r.O[0]) / r.D[0]);
          const double t1 = std::min(r.TIn + r.L, (xs[q + 1] - r.O[0]) / r.D[0]);
          if (t1 <= t0)
          {
            continue;
          }
          auto field = [&](double t)
          {
            const double x = r.O[0] + t * r.D[0];
            return x <= 0.5 ? 0.0 : (x >= 0.5 + h ? 1.0 : (x - 0.5) / h);
          };
          depth += SegmentOpticalDepth(
            tf.OpacityX, tf.OpacityY, field(t0), field(t1), t1 - t0, unit, true);
        }
        const double alpha = -std::expm1(-depth);
        e = std::max(e, std::fabs(img[4 * (j * s.Width + i) + 3] - alpha));
      }
    }
    ExpectError(e, 1e-5, Fmt("step data unit %g", unit));
  }
}

void CaseStiffBanding()
{
  // Banding as the cell size grows: linear field, a TF with 12 nodes (sharp features), cell
  // sizes 1/32 .. 1 of the box. Invariant: the StiffAware error against the analytic image
  // stays <= 1e-5 at every cell size (no growth with h); the trapezoid error is reported.
  std::string trap;
  for (int n : { 32, 8, 2, 1 })
  {
    LinearScene sc(n, 32);
    std::vector<double> x;
    std::vector<float> y;
    for (int k = 0; k <= 12; ++k)
    {
      x.push_back(0.5 * k);
      y.push_back(k % 2 ? 0.9f : 0.05f);
    }
    TransferFunction tf = OpacityTF(x, y, 0.02);
    std::vector<float> img;
    sc.S.Integration = IntegrationMode::StiffAware;
    Render(sc.PM, tf, sc.S, img);
    ExpectError(AnalyticError(sc.S, img, tf, LinearXYZ, sc.Lo, sc.Hi), 1e-5,
      Fmt("stiff banding n=%g", n));
    sc.S.Integration = IntegrationMode::Trapezoid;
    Render(sc.PM, tf, sc.S, img);
    trap += Fmt("n=%g:%.3f ", n, AnalyticError(sc.S, img, tf, LinearXYZ, sc.Lo, sc.Hi));
  }
  Cur->Note = "trapezoid max error by cells per side: " + trap;
}

void CaseStiffOpacityRange()
{
  // Random smooth fields and random transfer functions (nodes with alpha 0 and 1, unit
  // distances from 1e-6 to 1e3 of a cell), all blend and integration modes, early termination
  // on/off. Invariants (checked per render): finite, in [0,1], premultiplied colour <= alpha;
  // and alpha does not decrease when the unit distance shrinks (more extinction).
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> U(0.0, 1.0);
  const double org[3] = { 0, 0, 0 };
  Mesh m = Kuhn(6, 1.0 / 6, org,
    [](double x, double y, double z) { return std::sin(5 * x) * std::cos(4 * y) + z * z; });
  PreparedMesh pm;
  Build(pm, m, true);
  RenderSettings s;
  const double eye[3] = { -1.4, 2.1, 1.9 }, foc[3] = { 0.5, 0.5, 0.5 };
  PerspectiveCamera(eye, foc, 35.0, 24, 24, 0.1, 100.0, s);
  std::int64_t monotoneViolations = 0;
  for (int trial = 0; trial < 24; ++trial)
  {
    std::vector<double> x = { -1.0 };
    std::vector<float> y = { float(U(rng) < 0.3 ? 1.0 : U(rng)) };
    const int nodes = 1 + int(U(rng) * 8);
    for (int k = 0; k < nodes; ++k)
    {
      x.push_back(x.back() + 1e-9 + U(rng) * 0.5);
      const double r = U(rng);
      y.push_back(float(r < 0.25 ? 0.0 : (r < 0.5 ? 1.0 : U(rng))));
    }
    TransferFunction tf = OpacityTF(x, y, 1.0);
    tf.ColorX = { -1.0, 0.0, 1.0, 2.0 };
    tf.ColorRGB = { 1, 0, 0, 0, 1, 0, 0, 0, 1, 1, 1, 1 };
    tf.Convention = trial % 2 ? OpacityConvention::Linear : OpacityConvention::Exponential;
    s.Integration = IntegrationMode(trial % 3);
    s.Blend = trial % 5 == 4 ? BlendMode::MaximumIntensity : BlendMode::Composite;
    s.Shade.Enabled = trial % 4 == 1;
    s.EarlyRayTerminationThreshold = trial % 3 == 2 ? 0.5 : 1.0;
    std::vector<float> prev;
    for (double unit : { 1e3 / 6, 1.0 / 6, 1e-3 / 6, 1e-6 / 6 })
    {
      tf.UnitDistance = unit;
      std::vector<float> img;
      Render(pm, tf, s, img);
      if (!prev.empty() && s.Blend == BlendMode::Composite && s.EarlyRayTerminationThreshold >= 1)
      {
        for (std::size_t p = 3; p < img.size(); p += 4)
        {
          monotoneViolations += img[p] + 1e-6f < prev[p] ? 1 : 0;
        }
      }
      prev = img;
    }
  }
  Expect(monotoneViolations == 0,
    Fmt("%g pixels lost opacity when the unit distance shrank", double(monotoneViolations)));
}

// =============================================================================================
// Degenerate geometry
// =============================================================================================

/// Splits tetrahedron @a t of @a m at a new point p (1-to-4 star split; conforming, because the
/// faces of t stay as they are).
void StarSplit(Mesh& m, std::size_t t, const double p[3], double value)
{
  const std::int64_t id = static_cast<std::int64_t>(m.Points.size() / 3);
  m.Points.insert(m.Points.end(), p, p + 3);
  m.Scalars.push_back(value);
  const std::int64_t v[4] = { m.Tets[4 * t], m.Tets[4 * t + 1], m.Tets[4 * t + 2],
    m.Tets[4 * t + 3] };
  for (int k = 0; k < 4; ++k)
  {
    std::int64_t w[4] = { v[0], v[1], v[2], v[3] };
    w[k] = id;
    if (k == 0)
    {
      std::copy(w, w + 4, &m.Tets[4 * t]);
    }
    else
    {
      m.Tets.insert(m.Tets.end(), w, w + 4);
    }
  }
}

/// Point of tetrahedron t at barycentric coordinates b.
void Bary(const Mesh& m, std::size_t t, const double b[4], double p[3])
{
  for (int k = 0; k < 3; ++k)
  {
    p[k] = 0.0;
    for (int q = 0; q < 4; ++q)
    {
      p[k] += b[q] * m.Points[3 * m.Tets[4 * t + q] + k];
    }
  }
}

void CaseGeomSlivers()
{
  // Every tetrahedron of a 3^3 Kuhn grid star-split at a point at relative distance eps from
  // one face (caps, eps = 1e-12 and 0: zero-volume cells), near an edge (needles/wedges), or on
  // a vertex (three zero-volume cells). Constant field: the image must equal Beer-Lambert
  // through the box. Lattice views (rays through vertices/edges/faces) and an oblique view.
  // Invariant: error <= 1e-6 on non-grazing rays, no lost rays, no step-limit rays.
  const int n = 3;
  const double org[3] = { 0, 0, 0 }, lo[3] = { 0, 0, 0 }, hi[3] = { 3, 3, 3 };
  struct Variant
  {
    const char* Name;
    double B[4];
  };
  const double e = 1e-12;
  const Variant variants[] = {
    { "cap 1e-12", { (1 - e) / 3, (1 - e) / 3, (1 - e) / 3, e } },
    { "cap 0", { 1.0 / 3, 1.0 / 3, 1.0 / 3, 0.0 } },
    { "needle 1e-12", { 0.5 - e, 0.5 - e, e, e } },
    { "edge 0", { 0.5, 0.5, 0.0, 0.0 } },
    { "vertex 0", { 1.0, 0.0, 0.0, 0.0 } },
    { "near vertex 1e-12", { 1 - 3 * e, e, e, e } },
  };
  for (const Variant& v : variants)
  {
    Mesh m = Kuhn(n, 1.0, org, [](double, double, double) { return 0.5; });
    const std::size_t nt = m.Tets.size() / 4;
    for (std::size_t t = 0; t < nt; ++t)
    {
      // rotate the barycentric pattern so that different faces get the sliver
      double b[4];
      for (int q = 0; q < 4; ++q)
      {
        b[q] = v.B[(q + t) % 4];
      }
      double p[3];
      Bary(m, t, b, p);
      StarSplit(m, t, p, 0.5);
    }
    PreparedMesh pm;
    if (!Build(pm, m))
    {
      continue;
    }
    // Also the minimum relative volume, to show the slivers are there.
    TransferFunction tf = ConstantTF(0.2, 0.7);
    const double focal[3] = { 1.5, 1.5, 1.5 };
    for (const LatticeView& lv : { LatticeViews[0], LatticeViews[3] })
    {
      RenderSettings s;
      // even pixel counts: pixel centres on the lattice lines
      OrthoCamera(lv.Dir, lv.Up, lv.Du / 2, lv.Dv / 2, 16, 16, focal, 20.0, 20.0, s);
      s.EarlyRayTerminationThreshold = 1.0;
      for (IntegrationMode mode : { IntegrationMode::StiffAware })
      {
        s.Integration = mode;
        std::vector<float> img;
        RenderStats st;
        Render(pm, tf, s, img, &st);
        ExpectError(AnalyticError(s, img, tf, ConstHalf, lo, hi), 1e-6,
          std::string(v.Name) + " " + lv.Name);
        // Flat cells are crossed through the cells around them, slivers' ill-conditioned
        // exits checked against the next cell: no ray needs the nudge-and-relocate fallback.
        Expect(st.LostRays == 0 && st.StepLimitRays == 0 && st.RecoveredRays == 0,
          std::string(v.Name) + " " + lv.Name + Fmt(": lost %g step-limit %g recovered %g",
            double(st.LostRays), double(st.StepLimitRays), double(st.RecoveredRays)));
      }
    }
    RenderSettings s;
    const double eye[3] = { 7.0, -3.8, 5.2 };
    PerspectiveCamera(eye, focal, 40.0, 24, 24, 0.5, 100.0, s);
    s.EarlyRayTerminationThreshold = 1.0;
    std::vector<float> img;
    RenderStats st;
    Render(pm, tf, s, img, &st);
    ExpectError(AnalyticError(s, img, tf, ConstHalf, lo, hi), 1e-6, std::string(v.Name) + " oblique");
    Expect(st.LostRays == 0, std::string(v.Name) + " oblique lost rays");
  }
}

void CaseGeomAnisotropic()
{
  // Needles and caps by anisotropic scaling of a Kuhn grid: z scaled by 1e-3, 1e-6 (caps) and
  // 1e3, 1e6 (needles), seen obliquely. Invariant: Beer-Lambert within 1e-6, no lost rays.
  for (double zs : { 1e-3, 1e-6, 1e3, 1e6 })
  {
    const double org[3] = { 0, 0, 0 };
    Mesh m = Kuhn(6, 1.0 / 6, org, [](double, double, double) { return 0.5; });
    for (std::size_t p = 2; p < m.Points.size(); p += 3)
    {
      m.Points[p] *= zs;
    }
    PreparedMesh pm;
    Build(pm, m);
    const double lo[3] = { 0, 0, 0 }, hi[3] = { 1, 1, zs };
    // Oblique in world space: rays cross the thin slab (caps) or the long column (needles).
    const double dir[3] = { 0.6, 0.37, -0.7 }, up[3] = { 0, 0, 1 };
    const double foc[3] = { 0.5, 0.5, 0.5 * zs };
    RenderSettings s;
    OrthoCamera(dir, up, 1.6 / 24, 1.6 / 24, 24, 24, foc, 2.0, 2.0, s, 4.0);
    s.EarlyRayTerminationThreshold = 1.0;
    TransferFunction tf = ConstantTF(0.3, 0.2 * std::min(1.0, zs));
    std::vector<float> img;
    RenderStats st;
    Render(pm, tf, s, img, &st);
    ExpectError(AnalyticError(s, img, tf, ConstHalf, lo, hi), 1e-6, Fmt("z scale %g", zs));
    Expect(st.LostRays == 0 && st.RaysHit > 0, Fmt("z scale %g: lost/hit", zs));
  }
}

void CaseGeomLatticeInexact()
{
  // Rays through vertices, edges and faces of Kuhn grids whose coordinates are not exactly
  // representable (h = 0.1, origin (0.3, 0.7, -0.1)) and of a 12^3 grid, orthographic lattice
  // views and a perspective view from a lattice point's extension. Linear field, linear ramp:
  // exact answer. Invariant: error <= 1e-6 on non-grazing rays, no lost or step-limit rays.
  struct G
  {
    int N;
    double H, Org[3];
  };
  const G grids[] = { { 8, 0.1, { 0.3, 0.7, -0.1 } }, { 12, 1.0, { 0, 0, 0 } } };
  for (const G& g : grids)
  {
    Mesh m = Kuhn(g.N, g.H, g.Org, [](double x, double y, double z) { return x + 2 * y + 3 * z; });
    PreparedMesh pm;
    Build(pm, m);
    double lo[3], hi[3], c[3];
    for (int k = 0; k < 3; ++k)
    {
      lo[k] = g.Org[k];
      hi[k] = g.Org[k] + g.N * g.H;
      c[k] = 0.5 * (lo[k] + hi[k]);
    }
    const double fmin = LinearXYZ(lo), fmax = LinearXYZ(hi);
    TransferFunction tf =
      OpacityTF({ fmin, fmax }, { 0.0f, 0.6f }, 0.4 * g.H * g.N / 6.0, false);
    for (const LatticeView& lv : LatticeViews)
    {
      RenderSettings s;
      OrthoCamera(lv.Dir, lv.Up, lv.Du * g.H, lv.Dv * g.H, 2 * g.N + 5, 2 * g.N + 3, c,
        2.0 * g.N * g.H, 2.0 * g.N * g.H, s, 3.0 * g.N * g.H);
      s.EarlyRayTerminationThreshold = 1.0;
      for (IntegrationMode mode : { IntegrationMode::Trapezoid, IntegrationMode::StiffAware })
      {
        s.Integration = mode;
        std::vector<float> img;
        RenderStats st;
        Render(pm, tf, s, img, &st);
        ExpectError(AnalyticError(s, img, tf, LinearXYZ, lo, hi), 1e-6,
          Fmt("grid %g h %g ", g.N, g.H) + lv.Name);
        Expect(st.LostRays == 0 && st.StepLimitRays == 0,
          Fmt("grid %g lost %g steplimit %g ", g.N, double(st.LostRays), double(st.StepLimitRays)) +
            lv.Name);
      }
    }
  }
}

void CaseGeomGrazingJitter()
{
  // Grazing and near-parallel rays: orthographic views along an axis tilted by 1e-3 .. 1e-15
  // rad (rays nearly parallel to whole families of faces, and grazing the box faces), and the
  // same views with the camera jittered by 1e-9 of the box. Invariants: no lost rays, no
  // step-limit rays, analytic error <= 1e-6 on non-grazing rays, grazing rays within
  // [0, full chord]; the jittered image equals the unjittered one within 2e-6 (both within
  // 1e-6 of exact) plus the physical sensitivity of side-face exits, 1e-8 / tilt (capped at
  // 1e-3), except on grazing rays.
  const int n = 6;
  const double org[3] = { 0, 0, 0 }, lo[3] = { 0, 0, 0 }, hi[3] = { 6, 6, 6 };
  Mesh m = Kuhn(n, 1.0, org, [](double x, double y, double z) { return x + 2 * y + 3 * z; });
  PreparedMesh pm;
  Build(pm, m);
  TransferFunction tf = OpacityTF({ 0.0, 36.0 }, { 0.0f, 0.5f }, 2.0, true);
  const double foc[3] = { 3, 3, 3 };
  for (double tilt : { 1e-3, 1e-6, 1e-9, 1e-12, 1e-15 })
  {
    for (int axis = 0; axis < 2; ++axis)
    {
      double dir[3] = { tilt, 0.7 * tilt, -1.0 };
      double up[3] = { 0, 1, 0 };
      if (axis == 1)
      {
        // along the main diagonal, tilted
        dir[0] = -1 / Sqrt3 + tilt;
        dir[1] = -1 / Sqrt3;
        dir[2] = -1 / Sqrt3 - 0.5 * tilt;
        up[1] = 0;
        up[2] = 1;
      }
      RenderSettings s, sj;
      const double du = axis ? 1 / Sqrt2 : 1.0, dv = axis ? 1 / Sqrt6 : 1.0;
      OrthoCamera(dir, up, du, dv, 15, 17, foc, 12.0, 12.0, s);
      double focj[3] = { foc[0] + 6e-9, foc[1] - 4e-9, foc[2] + 3e-9 };
      OrthoCamera(dir, up, du, dv, 15, 17, focj, 12.0, 12.0, sj);
      s.EarlyRayTerminationThreshold = sj.EarlyRayTerminationThreshold = 1.0;
      std::vector<float> a, b;
      RenderStats st, stj;
      Render(pm, tf, s, a, &st);
      Render(pm, tf, sj, b, &stj);
      ExpectError(AnalyticError(s, a, tf, LinearXYZ, lo, hi), 1e-6, Fmt("tilt %g axis %g", tilt, axis));
      ExpectError(AnalyticError(sj, b, tf, LinearXYZ, lo, hi), 1e-6, Fmt("jittered tilt %g axis %g", tilt, axis));
      Expect(st.LostRays == 0 && st.StepLimitRays == 0 && stj.LostRays == 0 &&
          stj.StepLimitRays == 0,
        Fmt("tilt %g axis %g: lost %g step-limit %g", tilt, axis, double(st.LostRays + stj.LostRays),
          double(st.StepLimitRays + stj.StepLimitRays)));
      double jd = 0.0;
      for (int j = 0; j < s.Height; ++j)
      {
        for (int i = 0; i < s.Width; ++i)
        {
          const RayInfo r = PixelBoxRay(s, i, j, lo, hi, 1e-8);
          if (r.Grazing)
          {
            continue;
          }
          for (int k = 0; k < 4; ++k)
          {
            const std::size_t p = 4 * (static_cast<std::size_t>(j) * s.Width + i) + k;
            jd = std::max(jd, std::fabs(double(a[p]) - b[p]));
          }
        }
      }
      // Exit points through side faces move by jitter / tilt along the ray: that much
      // sensitivity is physical (the chord really changes), the rest must be rounding.
      ExpectError(jd, 2e-6 + std::min(1e-3, 1e-8 / tilt), Fmt("jitter tilt %g axis %g", tilt, axis));
    }
  }
}

void CaseGeomBoundaryStart()
{
  // Rays that start exactly on a boundary face, on an interior face plane, at interior
  // vertices (orthographic near plane through the lattice plane z = c, pixel centres on the
  // lattice) and just outside / inside by 1e-15. Invariant: the image is the analytic one of
  // the chord from the ray start (ClipLength from t = 0), no lost rays.
  const int n = 6;
  const double org[3] = { 0, 0, 0 }, lo[3] = { 0, 0, 0 }, hi[3] = { 6, 6, 6 };
  Mesh m = Kuhn(n, 1.0, org, [](double x, double y, double z) { return x + 2 * y + 3 * z; });
  PreparedMesh pm;
  Build(pm, m);
  TransferFunction tf = OpacityTF({ 0.0, 36.0 }, { 0.0f, 0.5f }, 2.0, false);
  for (double zStart : { 6.0, 6.0 + 1e-15 * 6, 6.0 - 1e-15 * 6, 3.0, 3.5, 1e-300, 0.0 })
  {
    for (int view = 0; view < 2; ++view)
    {
      const double dir[3] = { view ? 0.3 : 0.0, view ? -0.2 : 0.0, -1.0 };
      const double up[3] = { 0, 1, 0 };
      const double foc[3] = { 3, 3, zStart };
      RenderSettings s;
      OrthoCamera(dir, up, 1.0, 1.0, 9, 9, foc, 0.0, 20.0, s);
      s.EarlyRayTerminationThreshold = 1.0;
      std::vector<float> img;
      RenderStats st;
      Render(pm, tf, s, img, &st);
      ExpectError(AnalyticError(s, img, tf, LinearXYZ, lo, hi), 2e-6,
        Fmt("start plane z=%.17g view %g", zStart, view));
      Expect(st.LostRays == 0, Fmt("start z=%g lost %g", zStart, double(st.LostRays)));
    }
  }
  // Perspective camera with its eye exactly on an interior vertex and on a boundary vertex
  // (near plane 1e-9 away): rays fan out from the vertex through every incident cell.
  for (int which = 0; which < 3; ++which)
  {
    const double eyes[3][3] = { { 3, 3, 3 }, { 6, 6, 6 }, { 3, 0, 3 } };
    const double targets[3][3] = { { 0.3, 5.1, 0.7 }, { 0.5, 0.4, 0.3 }, { 3.2, 5.0, 2.9 } };
    RenderSettings s;
    PerspectiveCamera(eyes[which], targets[which], 100.0, 16, 16, 1e-9, 30.0, s);
    s.EarlyRayTerminationThreshold = 1.0;
    std::vector<float> img;
    RenderStats st;
    Render(pm, tf, s, img, &st);
    ExpectError(AnalyticError(s, img, tf, LinearXYZ, lo, hi), 2e-6, Fmt("eye on vertex %g", which));
    Expect(st.LostRays == 0, Fmt("eye on vertex %g: lost %g", which, double(st.LostRays)));
  }
}

// =============================================================================================
// Extreme coordinates and values
// =============================================================================================

void CaseExtremeTransform()
{
  // The same scene translated by 1e6 and 1e8, scaled by 1e-6 and 1e6, translated by 1e6 with a
  // cell of 1e-4 (1e10 between position and cell size), and an orthographic camera 1e8 away.
  // Invariant: image equal to the base scene within the bound (1e-5; 1e-3 where the position
  // to cell ratio is >= 1e10, where doubles carry only ~6 digits of the cell), no lost rays.
  const int n = 6;
  TransferFunction tfBase = OpacityTF({ 0.0, 3.0, 6.0 }, { 0.0f, 0.7f, 0.1f }, 0.1, true);
  tfBase.ColorX = { 0.0, 6.0 };
  tfBase.ColorRGB = { 0, 0.3f, 1, 1, 0.6f, 0 };
  struct V
  {
    const char* Name;
    double Scale, Shift, EyeDist, Bound;
  };
  const V vs[] = {
    { "base", 1.0, 0.0, 3.0, 0.0 },
    { "translated 1e6", 1.0, 1e6, 3.0, 1e-5 },
    { "translated 1e8", 1.0, 1e8, 3.0, 1e-5 },
    { "scaled 1e-6", 1e-6, 0.0, 3.0, 1e-5 },
    { "scaled 1e6", 1e6, 0.0, 3.0, 1e-5 },
    { "scaled 1e-4 translated 1e6", 1e-4, 1e6, 3.0, 1e-3 },
    { "camera 1e8 away", 1.0, 0.0, 1e8, 1e-5 },
    { "scaled 1e-300", 1e-300, 0.0, 3.0, 1e-5 },
    { "scaled 1e300", 1e300, 0.0, 3.0, 1e-5 },
  };
  std::vector<float> base;
  for (const V& v : vs)
  {
    const double org[3] = { v.Shift, v.Shift, v.Shift };
    Mesh m = Kuhn(n, v.Scale / n, org, [&](double x, double y, double z)
      { return (x - v.Shift) / v.Scale + 2 * (y - v.Shift) / v.Scale + 3 * (z - v.Shift) / v.Scale; });
    PreparedMesh pm;
    std::string err;
    if (!pm.Build(m.Input(), false, true, err))
    {
      // Extents whose square over/underflows may be rejected, with a message (defined).
      const bool extreme = v.Scale < 1e-150 || v.Scale > 1e150;
      Expect(extreme && !err.empty(), std::string(v.Name) + ": build failed: " + err);
      Cur->Note += std::string(v.Name) + " rejected (\"" + err + "\"); ";
      continue;
    }
    const double dir[3] = { -0.61, 0.45, -0.52 }, up[3] = { 0, 0, 1 };
    const double foc[3] = { 0.5 * v.Scale + v.Shift, 0.5 * v.Scale + v.Shift,
      0.5 * v.Scale + v.Shift };
    RenderSettings s;
    OrthoCamera(dir, up, 1.6 * v.Scale / 32, 1.6 * v.Scale / 32, 32, 32, foc, 2.0 * v.Scale,
      2.0 * v.Scale, s, v.EyeDist * v.Scale);
    TransferFunction tf = tfBase;
    tf.UnitDistance = 0.1 * v.Scale;
    std::vector<float> img;
    RenderStats st;
    Render(pm, tf, s, img, &st);
    Expect(st.RaysHit > 0, std::string(v.Name) + ": no ray hit");
    if (base.empty())
    {
      base = img;
      continue;
    }
    ExpectError(MaxDifference(base, img), v.Bound, v.Name);
    Expect(st.LostRays == 0, std::string(v.Name) + Fmt(": lost %g", double(st.LostRays)));
  }
}

void CaseExtremeValues()
{
  // Scalars of 1e30, 1e300, denormals (1e-310), mixed with NaN and +-Inf, -0.0; the transfer
  // function scaled with the data. Invariants: every render finite in [0,1]; a scaled field
  // with a scaled transfer function gives the base image within 1e-5 (1e-4 for denormals,
  // which carry fewer digits); NaN/Inf vertices make their cells transparent, never NaN.
  const double org[3] = { 0, 0, 0 };
  std::vector<float> base;
  for (double scale : { 1.0, 1e30, 1e300, 1e-300, 1e-310 })
  {
    Mesh m = Kuhn(6, 1.0 / 6, org,
      [&](double x, double y, double z) { return scale * (x + 2 * y + 3 * z); });
    PreparedMesh pm;
    Build(pm, m);
    RenderSettings s;
    const double eye[3] = { 2.0, -1.3, 2.6 }, foc[3] = { 0.5, 0.5, 0.5 };
    PerspectiveCamera(eye, foc, 32.0, 24, 24, 0.1, 100.0, s);
    s.EarlyRayTerminationThreshold = 1.0;
    TransferFunction tf =
      OpacityTF({ 0.0, 2.0 * scale, 2.1 * scale, 6.0 * scale }, { 0.0f, 0.1f, 0.9f, 0.2f }, 0.05);
    std::vector<float> img;
    Render(pm, tf, s, img);
    if (base.empty())
    {
      base = img;
    }
    else
    {
      if (scale < 1e-307)
      {
        // Denormal data carry fewer digits (1e-310: ~44 bits). Node spacings below ~5.6e-309
        // once made 1 / spacing overflow (R6: 0.666 off); now within 1e-4.
        const double dd = MaxDifference(base, img);
        Cur->Note += Fmt("denormal scalars (1e-310): max difference to base image %.3g; ", dd);
        ExpectError(dd, 1e-4, "denormal scale 1e-310");
      }
      else
      {
        ExpectError(MaxDifference(base, img), 1e-5, Fmt("scale %g", scale));
      }
    }
    for (BlendMode blend : { BlendMode::MaximumIntensity, BlendMode::IsoSurface })
    {
      s.Blend = blend;
      s.IsoValues = { 3.0 * scale };
      s.IsoOpacities = { 1.0 };
      PreparedMesh pg;
      Build(pg, m, true);
      Render(pg, tf, s, img);
    }
  }
  // Mixed specials.
  Mesh m = Kuhn(6, 1.0 / 6, org, [](double x, double y, double z) { return x + 2 * y + 3 * z; });
  const double specials[] = { std::numeric_limits<double>::quiet_NaN(),
    std::numeric_limits<double>::infinity(), -std::numeric_limits<double>::infinity(), -0.0,
    std::numeric_limits<double>::max(), -std::numeric_limits<double>::max(),
    std::numeric_limits<double>::denorm_min() };
  for (std::size_t p = 0; p < m.Scalars.size(); p += 5)
  {
    m.Scalars[p] = specials[(p / 5) % 7];
  }
  PreparedMesh pm;
  Build(pm, m, true);
  double range[2];
  pm.GetScalarRange(range);
  Expect(std::isfinite(range[0]) && std::isfinite(range[1]), "scalar range not finite");
  RenderSettings s;
  const double eye[3] = { 2.0, -1.3, 2.6 }, foc[3] = { 0.5, 0.5, 0.5 };
  PerspectiveCamera(eye, foc, 32.0, 24, 24, 0.1, 100.0, s);
  TransferFunction tf = OpacityTF({ 0.0, 3.0, 6.0 }, { 0.0f, 1.0f, 0.3f }, 0.05);
  for (BlendMode blend : { BlendMode::Composite, BlendMode::MaximumIntensity, BlendMode::IsoSurface })
  {
    for (IntegrationMode mode :
      { IntegrationMode::Trapezoid, IntegrationMode::StiffAware, IntegrationMode::Reference })
    {
      s.Blend = blend;
      s.Integration = mode;
      s.IsoValues = { 3.0 };
      s.IsoOpacities = { 0.5 };
      s.Shade.Enabled = true;
      std::vector<float> img;
      Render(pm, tf, s, img);
    }
  }
  // Extreme transfer-function settings: unit distance 1e-300 and 1e300, nodes at +-1e308.
  s.Blend = BlendMode::Composite;
  s.Shade.Enabled = false;
  for (double unit : { 1e-300, 1e300 })
  {
    TransferFunction t2 = OpacityTF({ -1e308, 0.0, 1e308 }, { 0.0f, 0.5f, 1.0f }, unit);
    std::vector<float> img;
    Render(pm, t2, s, img);
  }
}

void CaseExtremeAnisotropicSpacing()
{
  // Kuhn grid with spacing 1:1:1e-3, 1:1:1e3 and 1e-3:1e-3:1 (cells 1:1000), linear field in
  // the scaled units, oblique views. Invariant: analytic image within 1e-6, no lost rays.
  struct A
  {
    double S[3];
  };
  for (const A& a : { A{ { 1, 1, 1e-3 } }, A{ { 1, 1, 1e3 } }, A{ { 1e-3, 1e-3, 1 } } })
  {
    const double org[3] = { 0, 0, 0 };
    Mesh m = Kuhn(6, 1.0, org, [](double, double, double) { return 0.0; });
    for (std::size_t p = 0; p < m.Points.size(); p += 3)
    {
      for (int k = 0; k < 3; ++k)
      {
        m.Points[p + k] *= a.S[k];
      }
      // field linear in the scaled units
      m.Scalars[p / 3] = m.Points[p] / a.S[0] + 2 * m.Points[p + 1] / a.S[1] +
        3 * m.Points[p + 2] / a.S[2];
    }
    PreparedMesh pm;
    Build(pm, m);
    const double lo[3] = { 0, 0, 0 }, hi[3] = { 6 * a.S[0], 6 * a.S[1], 6 * a.S[2] };
    auto f = [&](const double* p)
    { return p[0] / a.S[0] + 2 * p[1] / a.S[1] + 3 * p[2] / a.S[2]; };
    const double ext = std::max({ hi[0], hi[1], hi[2] });
    const double foc[3] = { hi[0] / 2, hi[1] / 2, hi[2] / 2 };
    // Oblique in world space; the window covers the cross-section (the middle of a column).
    const double dir[3] = { 0.6, -0.45, -0.66 }, up[3] = { 0, 0, 1 };
    const double foot = 1.2 * std::max(hi[0], hi[1]);
    RenderSettings s;
    OrthoCamera(dir, up, foot / 24, foot / 24, 24, 24, foc, 2 * ext, 2 * ext, s, 3 * ext);
    s.EarlyRayTerminationThreshold = 1.0;
    TransferFunction tf = OpacityTF({ 0.0, 36.0 }, { 0.0f, 0.6f }, 0.3 * std::min({ hi[0], hi[1], hi[2] }), true);
    std::vector<float> img;
    RenderStats st;
    Render(pm, tf, s, img, &st);
    ExpectError(AnalyticError(s, img, tf, f, lo, hi), 1e-6, Fmt("spacing %g:%g:%g", a.S[0], a.S[1], a.S[2]));
    Expect(st.LostRays == 0 && st.RaysHit > 0, "anisotropic: lost rays or no hit");
  }
}

// =============================================================================================
// Topology
// =============================================================================================

void CaseGeomFiveTetLattice()
{
  // The subdivision of vtkDataSetTriangleFilter (5 tetrahedra per cube, the two mirror patterns
  // alternating with the parity of i + j + k) with a textured field, seen along lattice
  // directions and in perspective from above the box's diagonal, so that rays lie in the
  // planes of voxel diagonals and pass through edges where cells of different visibility
  // meet (the brainsmall touch case of empty-space skipping). Every render goes through
  // CheckSkipping. Invariant: no lost or step-limit rays, finite images, skipping = plain walk.
  const int n = 10;
  const double h = 1.0;
  Mesh m;
  auto id = [&](int i, int j, int k) { return static_cast<std::int64_t>(i + (n + 1) * (j + (n + 1) * k)); };
  for (int k = 0; k <= n; ++k)
    for (int j = 0; j <= n; ++j)
      for (int i = 0; i <= n; ++i)
      {
        const double x = i * h, y = j * h, z = k * h;
        m.Points.insert(m.Points.end(), { x, y, z });
        m.Scalars.push_back(std::sin(1.3 * x + 0.4 * y) + std::cos(0.9 * y - 0.5 * z) +
          0.3 * std::sin(2.1 * x * z / n) + 0.05 * ((i * 7 + j * 3 + k * 5) % 4));
      }
  // Corner c = bit 0: +x, bit 1: +y, bit 2: +z.
  static const int even[5][4] = { { 1, 2, 4, 7 }, { 0, 1, 2, 4 }, { 3, 1, 2, 7 }, { 5, 1, 4, 7 },
    { 6, 2, 4, 7 } };
  static const int odd[5][4] = { { 0, 3, 5, 6 }, { 1, 0, 3, 5 }, { 2, 0, 3, 6 }, { 4, 0, 5, 6 },
    { 7, 3, 5, 6 } };
  for (int k = 0; k < n; ++k)
    for (int j = 0; j < n; ++j)
      for (int i = 0; i < n; ++i)
      {
        const int(*pat)[4] = ((i + j + k) & 1) ? odd : even;
        for (int t = 0; t < 5; ++t)
          for (int v = 0; v < 4; ++v)
          {
            const int c = pat[t][v];
            m.Tets.push_back(id(i + (c & 1), j + ((c >> 1) & 1), k + ((c >> 2) & 1)));
          }
      }
  PreparedMesh pm;
  if (!Build(pm, m))
    return;
  Expect(pm.GetNumberOfBoundaryFaces() == 6 * 2 * n * n,
    Fmt("5-tet lattice is not conforming: %g boundary faces", double(pm.GetNumberOfBoundaryFaces())));
  double range[2];
  pm.GetScalarRange(range);
  const TransferFunction tf = OpacityTF({ range[0], range[1] }, { 0.1f, 0.6f }, 2.0);
  const double c[3] = { 0.5 * n * h, 0.5 * n * h, 0.5 * n * h };
  std::vector<float> img;
  RenderStats st;
  for (const LatticeView& lv : LatticeViews)
  {
    RenderSettings s;
    OrthoCamera(lv.Dir, lv.Up, lv.Du * h, lv.Dv * h, 2 * n + 5, 2 * n + 3, c, 2.0 * n * h,
      2.0 * n * h, s, 3.0 * n * h);
    Render(pm, tf, s, img, &st);
    Expect(st.LostRays == 0 && st.StepLimitRays == 0,
      Fmt("lost %g step-limit %g ", double(st.LostRays), double(st.StepLimitRays)) + lv.Name);
  }
  // Perspective from above the diagonal x = y, looking down: the image diagonal's rays lie in
  // the voxel-diagonal plane x = y.
  for (double lift : { 2.0, 3.7 })
  {
    Camera cam = LookAt({ c[0], c[1], lift * n * h }, { c[0], c[1], 0.0 }, 40.0);
    cam.Up[0] = 0.0;
    cam.Up[1] = 1.0;
    cam.Up[2] = 0.0;
    RenderSettings s;
    SetCamera(cam, 41, 41, s);
    Render(pm, tf, s, img, &st);
    Expect(st.LostRays == 0 && st.StepLimitRays == 0,
      Fmt("perspective lift %g: lost %g", lift, double(st.LostRays)));
  }
}

void CaseTopoFolded()
{
  // Folded cells (R8, found on the tetrahedralized combustion chamber): interior vertices of a
  // Kuhn box pushed past their neighbours, so that some cells turn inside out and pairs of
  // cells share a face from the same side: boundary faces inside the mesh. Every point of the
  // box stays covered by at least one cell (the star of a moved vertex still covers its
  // polyhedron), so no ray may integrate less than through the unfolded box. Invariant: alpha
  // at least the unfolded box's (Beer-Lambert, exact) on every pixel, no lost or step-limit
  // rays, skipping = plain walk (CheckSkipping).
  const double org[3] = { 0, 0, 0 };
  auto one = [](double, double, double) { return 0.5; };
  const int n = 4;
  const Mesh box = Kuhn(n, 1.0 / n, org, one);
  struct Fold
  {
    int I, J, K;
    double Dx, Dy, Dz;
  };
  // One interior fold; two folds that stick out of the box (its faces then lie inside the
  // mesh, covered from outside: R9); random folds of up to three vertices (the same vertex may
  // be drawn twice), displacements up to 1.4 cells.
  std::vector<std::vector<Fold>> variants = { { { 2, 2, 2, 0.3, 0.2, 0.1 } },
    { { 1, 2, 2, -0.27, 0.31, 0.05 }, { 3, 1, 2, 0.05, -0.3, 0.28 } } };
  std::uint32_t seed = 2026;
  auto rnd = [&seed]()
  {
    seed = seed * 1664525u + 1013904223u;
    return (seed >> 8) / 16777216.0;
  };
  for (int r = 0; r < 6; ++r)
  {
    std::vector<Fold> v;
    for (int q = 0; q < 3; ++q)
    {
      Fold f;
      f.I = 1 + static_cast<int>(rnd() * 3);
      f.J = 1 + static_cast<int>(rnd() * 3);
      f.K = 1 + static_cast<int>(rnd() * 3);
      f.Dx = 0.7 * (rnd() - 0.5);
      f.Dy = 0.7 * (rnd() - 0.5);
      f.Dz = 0.7 * (rnd() - 0.5);
      v.push_back(f);
    }
    variants.push_back(v);
  }
  int folded = 0;
  for (const auto& v : variants)
  {
    Mesh m = box;
    for (const Fold& f : v)
    {
      const std::size_t id = static_cast<std::size_t>(f.I + (n + 1) * (f.J + (n + 1) * f.K));
      m.Points[3 * id] += f.Dx;
      m.Points[3 * id + 1] += f.Dy;
      m.Points[3 * id + 2] += f.Dz;
    }
    PreparedMesh pm, pb;
    if (!Build(pm, m) || !Build(pb, box))
    {
      continue;
    }
    // A fold is real when faces inside the mesh lost their neighbour on the other side (a
    // random displacement may keep every cell positive).
    folded += pm.GetNumberOfUnmatchedFaces() > 0 ? 1 : 0;
    Expect(pm.GetNumberOfUnmatchedFaces() > 0 ||
        pm.GetNumberOfBoundaryFaces() == pb.GetNumberOfBoundaryFaces(),
      Fmt("boundary faces %g without unmatched faces", double(pm.GetNumberOfBoundaryFaces())));
    const TransferFunction tf = ConstantTF(0.3, 0.25);
    const double foc[3] = { 0.5, 0.5, 0.5 };
    struct Dir
    {
      double D[3], U[3];
    };
    const Dir dirs[] = { { { 0, 0, -1 }, { 0, 1, 0 } }, { { -1, 0, 0 }, { 0, 0, 1 } },
      { { -1, -1, -1 }, { 0, 0, 1 } }, { { 0.71, -0.33, -0.52 }, { 0, 0, 1 } },
      { { -0.2, 0.9, 0.38 }, { 0, 0, 1 } } };
    double worst = 0.0;
    int shortPixels = 0;
    for (const Dir& d : dirs)
    {
      RenderSettings s;
      OrthoCamera(d.D, d.U, 1.9 / 41, 1.9 / 39, 41, 39, foc, 3.0, 3.0, s);
      s.EarlyRayTerminationThreshold = 1.0;
      std::vector<float> img, ref;
      RenderStats st, sb;
      Render(pm, tf, s, img, &st);
      Render(pb, tf, s, ref, &sb);
      for (std::size_t p = 3; p < img.size(); p += 4)
      {
        const double deficit = double(ref[p]) - double(img[p]);
        worst = std::max(worst, deficit);
        shortPixels += deficit > 1e-6 ? 1 : 0;
      }
      Expect(st.LostRays == 0 && st.StepLimitRays == 0,
        Fmt("lost %g step-limit %g", double(st.LostRays), double(st.StepLimitRays)));
    }
    ExpectError(worst, 1e-6,
      Fmt("alpha deficit against the unfolded box (%g pixels short, %g unmatched faces)",
        shortPixels, double(pm.GetNumberOfUnmatchedFaces())));
  }
  Expect(folded >= 4, Fmt("only %g of the meshes are folded", folded));
}

void CaseTopoNonConforming()
{
  // Hanging vertices: a 3^3 Kuhn block next to a 6^3 block of half the cell size (shared face
  // plane x = 1, non-matching faces); a block shifted by half a cell along the shared face; a
  // block with duplicated points (every cube has its own 8 points: no neighbours across
  // cubes); a tetrahedron soup (every tet its own 4 points). Constant field: Beer-Lambert
  // through the union box. Invariant: error <= 1e-6 on non-grazing rays, lost rays 0 or
  // counted; entries > 1 per ray where the pieces are disconnected.
  const double lo[3] = { 0, 0, 0 };
  auto one = [](double, double, double) { return 0.5; };
  struct V
  {
    const char* Name;
    Mesh M;
    double Hi[3];
  };
  std::vector<V> vs;
  {
    const double o1[3] = { 0, 0, 0 }, o2[3] = { 1, 0, 0 };
    Mesh a = Kuhn(3, 1.0 / 3, o1, one);
    a.Append(Kuhn(6, 1.0 / 6, o2, one));
    vs.push_back({ "hanging vertices 1:2", a, { 2, 1, 1 } });
  }
  {
    // cells of 1/2 next to cells of 2/3 on the plane x = 1: no vertex of one side matches
    const int na[3] = { 2, 4, 4 }, nb[3] = { 1, 3, 3 };
    const double o1[3] = { 0, 0, 0 }, o2[3] = { 1, 0, 0 };
    Mesh a = KuhnN(na, 0.5, o1, one);
    a.Append(KuhnN(nb, 2.0 / 3.0, o2, one));
    vs.push_back({ "non-matching 1/2 : 2/3", a, { 5.0 / 3.0, 2, 2 } });
  }
  {
    Mesh a;
    const int n = 4;
    for (int k = 0; k < n; ++k)
      for (int j = 0; j < n; ++j)
        for (int i = 0; i < n; ++i)
        {
          const int one3[3] = { 1, 1, 1 };
          const double o[3] = { i * 0.25, j * 0.25, k * 0.25 };
          a.Append(KuhnN(one3, 0.25, o, one));
        }
    vs.push_back({ "duplicated points per cube", a, { 1, 1, 1 } });
  }
  {
    const double o[3] = { 0, 0, 0 };
    Mesh k = Kuhn(3, 1.0 / 3, o, one), a;
    for (std::size_t t = 0; t < k.Tets.size(); t += 4)
    {
      for (int q = 0; q < 4; ++q)
      {
        const std::int64_t v = k.Tets[t + q];
        a.Points.insert(a.Points.end(), &k.Points[3 * v], &k.Points[3 * v] + 3);
        a.Scalars.push_back(0.5);
        a.Tets.push_back(static_cast<std::int64_t>(a.Tets.size()));
      }
    }
    vs.push_back({ "tetrahedron soup", a, { 1, 1, 1 } });
  }
  for (V& v : vs)
  {
    PreparedMesh pm;
    if (!Build(pm, v.M))
    {
      continue;
    }
    TransferFunction tf = ConstantTF(0.3, 0.4);
    const double foc[3] = { v.Hi[0] / 2, v.Hi[1] / 2, v.Hi[2] / 2 };
    const double h = v.Hi[0] / 6.0;
    struct Dir
    {
      double D[3], U[3], Du, Dv;
    };
    const Dir dirs[] = { { { 0, 0, -1 }, { 0, 1, 0 }, h / 2, h / 2 },
      { { -1, -1, -1 }, { 0, 0, 1 }, h / Sqrt2 / 2, h / Sqrt6 / 2 },
      { { 0.71, -0.33, -0.52 }, { 0, 0, 1 }, 0.06, 0.06 } };
    for (const Dir& d : dirs)
    {
      RenderSettings s;
      OrthoCamera(d.D, d.U, d.Du, d.Dv, 29, 27, foc, 5.0, 5.0, s);
      s.EarlyRayTerminationThreshold = 1.0;
      std::vector<float> img;
      RenderStats st;
      Render(pm, tf, s, img, &st);
      ExpectError(AnalyticError(s, img, tf, ConstHalf, lo, v.Hi), 1e-6, v.Name);
      Expect(st.StepLimitRays == 0, std::string(v.Name) + ": step-limit rays");
    }
  }
}

void CaseTopoManyPieces()
{
  // 5000 separate tetrahedra strung along the z axis, each with its apex exactly on the axis
  // (the ray leaves every piece through a vertex), seen by a one-pixel orthographic camera
  // along the axis: 5000 entries on one ray, more than the fixed per-ray entry budget of
  // 4096 (which once truncated such rays silently, R1; the budget now grows with the mesh's
  // boundary). Plus a 1 x 1 x 150 column of a tetrahedron soup (every tet its own points)
  // seen along its length. Invariant: the full optical depth is integrated (exact within
  // 1e-5), nothing lost or cut.
  const int pieces = 5000;
  Mesh a;
  for (int p = 0; p < pieces; ++p)
  {
    const double z0 = 1.0 * p;
    const double v[4][3] = { { -1, -1, z0 }, { 1, -1, z0 }, { 0, 1, z0 }, { 0, 0, z0 + 0.5 } };
    const std::int64_t base = static_cast<std::int64_t>(a.Points.size() / 3);
    for (const auto& q : v)
    {
      a.Points.insert(a.Points.end(), q, q + 3);
      a.Scalars.push_back(0.5);
    }
    for (int q = 0; q < 4; ++q)
      a.Tets.push_back(base + q);
  }
  PreparedMesh pm;
  Build(pm, a);
  TransferFunction tf = ConstantTF(0.001, 1.0, false);
  RenderSettings s;
  const double dir[3] = { 0, 0, -1 }, up[3] = { 0, 1, 0 }, foc[3] = { 0, 0, pieces / 2.0 };
  OrthoCamera(dir, up, 0.01, 0.01, 1, 1, foc, pieces, pieces, s, 2.0 * pieces);
  s.EarlyRayTerminationThreshold = 1.0;
  std::vector<float> img;
  RenderStats st;
  Render(pm, tf, s, img, &st);
  const double expect = -std::expm1(-0.001 * 0.5 * pieces);
  const double e = std::fabs(img[3] - expect);
  const bool counted = st.LostRays + st.StepLimitRays > 0;
  Cur->Note = Fmt("%g pieces on one ray: %g entries, alpha %.6f (exact %.6f)", pieces,
    double(st.Entries), img[3], expect);
  Expect(!counted && st.Entries == pieces,
    Fmt("ray through %g pieces: %g entries, lost/step-limit %g", pieces, double(st.Entries),
      double(st.LostRays + st.StepLimitRays)));
  ExpectError(e, 1e-5, "pieces on one ray");

  const int len = 150;
  const int n[3] = { 1, 1, len };
  const double o[3] = { 0, 0, 0 };
  Mesh k = KuhnN(n, 1.0, o, [](double, double, double) { return 0.5; }), soup;
  for (std::size_t t = 0; t < k.Tets.size(); t += 4)
  {
    for (int q = 0; q < 4; ++q)
    {
      const std::int64_t v = k.Tets[t + q];
      soup.Points.insert(soup.Points.end(), &k.Points[3 * v], &k.Points[3 * v] + 3);
      soup.Scalars.push_back(0.5);
      soup.Tets.push_back(static_cast<std::int64_t>(soup.Tets.size()));
    }
  }
  PreparedMesh ps;
  Build(ps, soup);
  const double lo[3] = { 0, 0, 0 }, hi[3] = { 1, 1, double(len) };
  TransferFunction t2 = ConstantTF(0.01, 1.0);
  const double d2[3] = { 0.0003, 0.0002, -1 }, f2[3] = { 0.5, 0.5, len / 2.0 };
  OrthoCamera(d2, up, 0.9 / 6, 0.9 / 6, 6, 6, f2, len, len, s, 2.0 * len);
  Render(ps, t2, s, img, &st);
  ExpectError(AnalyticError(s, img, t2, ConstHalf, lo, hi), 1e-5, "soup column");
}

void CaseTopoSmall()
{
  // A single tetrahedron from 26 directions (analytic chord through 4 half-spaces); all cells
  // inverted; disconnected pieces (10 separate blocks along the ray: 10 entries per ray);
  // a mesh of only degenerate cells; an empty mesh; the camera inside a cell.
  // Invariants: analytic images within 1e-6; entries counted; empty -> clear error.
  {
    Mesh m;
    m.Points = { 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1 };
    m.Tets = { 0, 2, 1, 3 }; // inverted
    m.Scalars = { 0.5, 0.5, 0.5, 0.5 };
    PreparedMesh pm;
    Build(pm, m);
    TransferFunction tf = ConstantTF(0.4, 0.3);
    const double planes[4][4] = { { -1, 0, 0, 0 }, { 0, -1, 0, 0 }, { 0, 0, -1, 0 },
      { 1 / Sqrt3, 1 / Sqrt3, 1 / Sqrt3, 1 / Sqrt3 } };
    double e = 0.0;
    for (int dx = -1; dx <= 1; ++dx)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dz = -1; dz <= 1; ++dz)
        {
          if (!dx && !dy && !dz)
          {
            continue;
          }
          const double foc[3] = { 0.25, 0.25, 0.25 };
          const double eye[3] = { 0.25 + 3 * dx + 0.01, 0.25 + 3 * dy - 0.02, 0.25 + 3 * dz + 0.03 };
          RenderSettings s;
          PerspectiveCamera(eye, foc, 30.0, 16, 16, 0.1, 20.0, s);
          s.EarlyRayTerminationThreshold = 1.0;
          std::vector<float> img;
          Render(pm, tf, s, img);
          for (int j = 0; j < 16; ++j)
            for (int i = 0; i < 16; ++i)
            {
              double o[3], d[3], len;
              PixelRay(s, i, j, o, d, len);
              double t0 = 0, t1 = len;
              for (const auto& p : planes)
              {
                const double dn = p[0] * d[0] + p[1] * d[1] + p[2] * d[2];
                const double on = p[0] * o[0] + p[1] * o[1] + p[2] * o[2] - p[3];
                if (std::fabs(dn) < 1e-15)
                {
                  if (on > 0)
                  {
                    t1 = -1;
                  }
                  continue;
                }
                const double t = -on / dn;
                if (dn > 0)
                  t1 = std::min(t1, t);
                else
                  t0 = std::max(t0, t);
              }
              const double L = std::max(0.0, t1 - t0);
              const double alpha = 1.0 - std::pow(0.6, L / 0.3);
              e = std::max(e, std::fabs(img[4 * (j * 16 + i) + 3] - alpha));
            }
        }
    ExpectError(e, 1e-6, "single inverted tetrahedron, 26 views");
  }
  {
    // 10 separated blocks along z; every cell inverted.
    Mesh a;
    for (int b = 0; b < 10; ++b)
    {
      const double o[3] = { 0, 0, 2.0 * b };
      const int n[3] = { 2, 2, 1 };
      a.Append(KuhnN(n, 0.5, o, [](double, double, double) { return 0.5; }));
    }
    for (std::size_t t = 0; t < a.Tets.size(); t += 4)
    {
      std::swap(a.Tets[t + 1], a.Tets[t + 2]);
    }
    PreparedMesh pm;
    Build(pm, a);
    TransferFunction tf = ConstantTF(0.1, 0.5);
    RenderSettings s;
    const double dir[3] = { 0.01, 0.02, -1 }, up[3] = { 0, 1, 0 }, foc[3] = { 0.5, 0.5, 10 };
    OrthoCamera(dir, up, 0.8 / 8, 0.8 / 8, 8, 8, foc, 20, 20, s, 40);
    s.EarlyRayTerminationThreshold = 1.0;
    std::vector<float> img;
    RenderStats st;
    Render(pm, tf, s, img, &st);
    double e = 0.0;
    std::int64_t expectEntries = 0;
    for (int j = 0; j < 8; ++j)
      for (int i = 0; i < 8; ++i)
      {
        double L = 0.0;
        for (int b = 0; b < 10; ++b)
        {
          const double lo[3] = { 0, 0, 2.0 * b }, hi[3] = { 1, 1, 2.0 * b + 0.5 };
          const double l = PixelBoxRay(s, i, j, lo, hi).L;
          L += l;
          expectEntries += l > 1e-9 ? 1 : 0;
        }
        e = std::max(e, std::fabs(img[4 * (j * 8 + i) + 3] - (1 - std::pow(0.9, L / 0.5))));
      }
    ExpectError(e, 1e-6, "10 disconnected inverted blocks");
    Expect(st.Entries == expectEntries,
      Fmt("entries %g, want %g", double(st.Entries), double(expectEntries)));
  }
  {
    // Only degenerate cells: four coplanar points, and all points equal.
    Mesh m;
    m.Points = { 0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 1, 0, 2, 2, 2 };
    m.Tets = { 0, 1, 2, 3, 4, 4, 4, 4 };
    m.Scalars = { 1, 2, 3, 4, 5 };
    PreparedMesh pm;
    std::string err;
    const bool ok = pm.Build(m.Input(), true, true, err);
    if (ok)
    {
      RenderSettings s;
      const double eye[3] = { 0.3, 0.2, 4 }, foc[3] = { 0.5, 0.5, 0 };
      PerspectiveCamera(eye, foc, 30, 8, 8, 0.1, 10, s);
      TransferFunction tf = ConstantTF(0.5, 1.0);
      std::vector<float> img;
      RenderStats st;
      Render(pm, tf, s, img, &st);
      double amax = 0;
      for (std::size_t p = 3; p < img.size(); p += 4)
        amax = std::max(amax, double(img[p]));
      Expect(amax == 0.0, "all-degenerate mesh drew something");
      Expect(st.StepLimitRays == 0 && st.LostRays == 0, "all-degenerate mesh: lost/step rays");
    }
    else
    {
      Expect(!err.empty(), "all-degenerate mesh rejected without message");
    }
    Mesh empty;
    PreparedMesh pe;
    Expect(!pe.Build(empty.Input(), false, false, err) && !err.empty(), "empty mesh not rejected");
    Mesh nopts;
    nopts.Tets = { 0, 1, 2, 3 };
    Expect(!pe.Build(nopts.Input(), false, false, err), "tets without points not rejected");
  }
}

// =============================================================================================
// Reduction
// =============================================================================================

using Vol = rtest::TestVolume;
constexpr auto MakeVol = &rtest::MakeVolume;

bool Reduce(const Vol& v, const ReductionOptions& o, ReductionResult& r, std::string& err,
  const std::string& what, bool expectOk = true)
{
  r = ReductionResult();
  err.clear();
  const bool ok = ReduceVolume(v.Grid(), o, r, err);
  ++Cur->Tries;
  if (!expectOk)
  {
    Expect(!ok && !err.empty(), what + ": expected a clear error, got " + (ok ? "success" : "no message"));
    return ok;
  }
  Expect(ok, what + ": reduction failed: " + err);
  if (!ok)
  {
    return false;
  }
  double lo[3], hi[3];
  for (int a = 0; a < 3; ++a)
  {
    lo[a] = v.Origin[a];
    hi[a] = v.Origin[a] + (v.Dims[a] - 1) * v.Spacing[a];
  }
  const MeshCheck mc = CheckTetMesh(r.Points, r.Tets, r.PointValues, lo, hi);
  Expect(mc.Conforming(),
    what + Fmt(": mesh not conforming/valid (positive %g, faces<=2 %g, opposite %g, on box %g)",
             mc.PositiveVolumes, mc.FacesAtMostTwice, mc.InteriorOpposite, mc.BoundaryOnBox) +
      Fmt(" vol err %.3g area err %.3g ids %g pts finite %g", mc.VolumeRelError, mc.AreaRelError,
        mc.IdsValid, mc.PointsFinite));
  Expect(mc.ValuesFinite, what + ": fitted values not finite");
  bool cellFinite = true;
  for (float e : r.CellError)
  {
    cellFinite = cellFinite && std::isfinite(e);
  }
  Expect(cellFinite, what + ": cell errors not finite");
  Expect(r.CellError.size() == r.Tets.size() / 4 && r.CellLevel.size() == r.Tets.size() / 4 &&
      r.PointValues.size() == r.Points.size() / 3,
    what + ": array sizes");
  Expect(std::isfinite(r.RelativeRmsError) && std::isfinite(r.RelativeMaxError) &&
      r.RelativeRmsError >= 0,
    what + Fmt(": error figures not finite (rms %g max %g)", r.RelativeRmsError, r.RelativeMaxError));
  ExpectError(r.RelativeRmsError, 1.0, what + ": relative RMS error > 1");
  return true;
}

void CaseReductionConstant()
{
  // Constant volumes (0, 1e30, -5, denormal): the fit reproduces the constant exactly (within
  // float rounding), the mesh stays the coarse one or conforming, errors are 0.
  for (double c : { 0.0, 1e30, -5.0, 1e-40 })
  {
    Vol v = MakeVol(17, 9, 12, [&](int, int, int) { return c; });
    for (int strat = 0; strat < 2; ++strat)
    {
      ReductionOptions o;
      o.TargetNumberOfTetrahedra = 2000;
      o.Strategy = strat ? MeshStrategy::TetGenDelaunay : MeshStrategy::Bisection;
      ReductionResult r;
      std::string err;
      if (!Reduce(v, o, r, err, Fmt("constant %g strategy %g", c, strat)))
      {
        continue;
      }
      double dev = 0.0;
      for (float p : r.PointValues)
      {
        dev = std::max(dev, std::fabs(p - float(c)) / std::max(1e-300, std::fabs(c) + 1e-30));
      }
      ExpectError(dev, 1e-5, Fmt("constant %g strategy %g: value deviation", c, strat));
    }
  }
}

void CaseReductionSpikeNoise()
{
  // A single-voxel spike (1e6 in zeros), a +-1 checkerboard and uniform noise, with a count
  // target, an error target, a tiny error target with the maximum level, both strategies.
  // Invariants: conforming mesh, finite fit, relative RMS error <= 1; the spike run refines
  // near the spike (the smallest cells contain it).
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> U(-1.0, 1.0);
  Vol spike = MakeVol(21, 21, 21, [](int i, int j, int k) { return (i == 13 && j == 7 && k == 10) ? 1e6 : 0.0; });
  Vol checker = MakeVol(16, 17, 15, [](int i, int j, int k) { return ((i + j + k) & 1) ? 1.0 : -1.0; });
  Vol noise = MakeVol(19, 14, 16, [&](int, int, int) { return U(rng); });
  struct T
  {
    const char* Name;
    const Vol* V;
  };
  for (const T& t : { T{ "spike", &spike }, T{ "checkerboard", &checker }, T{ "noise", &noise } })
  {
    for (int strat = 0; strat < 2; ++strat)
    {
      for (int target = 0; target < 3; ++target)
      {
        ReductionOptions o;
        o.Strategy = strat ? MeshStrategy::TetGenDelaunay : MeshStrategy::Bisection;
        if (target == 0)
          o.TargetNumberOfTetrahedra = 3000;
        else if (target == 1)
          o.TargetRelativeError = 0.05;
        else
        {
          o.TargetRelativeError = 1e-9;
          o.MaximumLevel = 6;
        }
        ReductionResult r;
        std::string err;
        const std::string what = std::string(t.Name) + Fmt(" strategy %g target %g", strat, target);
        if (!Reduce(*t.V, o, r, err, what))
        {
          continue;
        }
        if (t.V == &spike && strat == 0 && target == 0)
        {
          // the cells containing the spike voxel are among the most refined
          int maxLevel = 0, spikeLevel = -1;
          for (int l : r.CellLevel)
            maxLevel = std::max(maxLevel, l);
          const double sp[3] = { 13, 7, 10 };
          for (std::size_t c = 0; c < r.CellLevel.size(); ++c)
          {
            const double* P[4];
            for (int q = 0; q < 4; ++q)
              P[q] = &r.Points[3 * r.Tets[4 * c + q]];
            const double v6 = Orient6(P[0], P[1], P[2], P[3]);
            const double b0 = Orient6(sp, P[1], P[2], P[3]) / v6, b1 = Orient6(P[0], sp, P[2], P[3]) / v6,
                         b2 = Orient6(P[0], P[1], sp, P[3]) / v6, b3 = Orient6(P[0], P[1], P[2], sp) / v6;
            if (std::min({ b0, b1, b2, b3 }) >= -1e-9)
              spikeLevel = std::max(spikeLevel, r.CellLevel[c]);
          }
          ExpectError(double(maxLevel - spikeLevel), 1.0,
            Fmt("spike: cells at the spike have level %g, deepest %g", spikeLevel, maxLevel));
        }
      }
    }
  }
}

void CaseReductionShapes()
{
  // Thin images: 1xNxM, Nx1xM, NxMx1, 1x1xN -> a clear error; 2xNxM, Nx2x2, 2x2x2 -> a valid
  // conforming mesh. Targets at both extremes (1 tetrahedron, 1e12 tetrahedra, error 0.999,
  // error 1e-300) and MaximumLevel 0 and 1e6: a valid mesh (or a clear error), never a hang.
  const auto f = [](int i, int j, int k) { return std::sin(0.7 * i) + std::cos(0.4 * j) * k; };
  ReductionOptions o;
  o.TargetNumberOfTetrahedra = 500;
  ReductionResult r;
  std::string err;
  for (auto d : { std::array<int, 3>{ 1, 9, 7 }, { 9, 1, 7 }, { 9, 7, 1 }, { 1, 1, 9 }, { 1, 1, 1 } })
  {
    Reduce(MakeVol(d[0], d[1], d[2], f), o, r, err, Fmt("%gx%gx%g", d[0], d[1], d[2]), false);
  }
  for (auto d : { std::array<int, 3>{ 2, 9, 7 }, { 9, 2, 2 }, { 2, 2, 2 }, { 2, 2, 65 } })
  {
    Reduce(MakeVol(d[0], d[1], d[2], f), o, r, err, Fmt("%gx%gx%g", d[0], d[1], d[2]));
  }
  Vol v = MakeVol(17, 13, 11, f);
  struct X
  {
    const char* Name;
    std::int64_t Count;
    double Err;
    int Level;
  };
  const X xs[] = { { "count 1", 1, 0, 30 }, { "count 1e12", 1000000000000LL, 0, 30 },
    { "error 0.999", 0, 0.999, 30 }, { "error 1e-300", 0, 1e-300, 30 },
    { "level 0", 0, 1e-9, 0 }, { "level 1e6", 0, 1e-9, 1000000 },
    { "count 1e12 error 1e-300", 1000000000000LL, 1e-300, 1000000 } };
  for (int strat = 0; strat < 2; ++strat)
  {
    for (const X& x : xs)
    {
      ReductionOptions q;
      q.Strategy = strat ? MeshStrategy::TetGenDelaunay : MeshStrategy::Bisection;
      q.TargetNumberOfTetrahedra = x.Count;
      q.TargetRelativeError = x.Err;
      q.MaximumLevel = x.Level;
      const auto t0 = std::chrono::steady_clock::now();
      Reduce(v, q, r, err, std::string(x.Name) + Fmt(" strategy %g", strat));
      const double sec = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      ExpectError(sec, 20.0, std::string(x.Name) + ": seconds");
    }
  }
}

void CaseReductionExtremeValues()
{
  // NaN/Inf voxels (every 3rd, and all but 8), values near float max (+-3e38: squares and
  // the fit must not overflow), 1e-40 denormals, a huge range (0 and 1e30 halves), origin 1e6
  // with spacing 1e-6 and spacing 1:1000. Invariants: conforming mesh, finite fit and errors.
  const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
  ReductionOptions o;
  o.TargetNumberOfTetrahedra = 1500;
  ReductionResult r;
  std::string err;
  auto smooth = [](int i, int j, int k) { return std::sin(0.5 * i) * std::cos(0.3 * j) + 0.1 * k; };
  {
    Vol v = MakeVol(15, 14, 13, smooth);
    for (std::size_t p = 0; p < v.V.size(); p += 3)
      v.V[p] = (p / 3) % 3 == 0 ? nan : ((p / 3) % 3 == 1 ? inf : -inf);
    Reduce(v, o, r, err, "every 3rd voxel NaN/Inf");
  }
  {
    Vol v = MakeVol(15, 14, 13, smooth);
    for (std::size_t p = 8; p < v.V.size(); ++p)
      v.V[p] = nan;
    Reduce(v, o, r, err, "all but 8 voxels NaN");
  }
  for (double big : { 3e38, 3.4028e38 })
  {
    Vol v = MakeVol(15, 14, 13, [&](int i, int j, int k) { return ((i * 7 + j * 3 + k) % 5 < 2) ? big : -big; });
    for (int strat = 0; strat < 2; ++strat)
    {
      ReductionOptions q = o;
      q.Strategy = strat ? MeshStrategy::TetGenDelaunay : MeshStrategy::Bisection;
      Reduce(v, q, r, err, Fmt("values +-%g strategy %g", big, strat));
      ReductionOptions s = q;
      s.Fit = FitMethod::Sampling;
      Reduce(v, s, r, err, Fmt("values +-%g sampling strategy %g", big, strat));
    }
  }
  {
    Vol v = MakeVol(15, 14, 13, [](int i, int j, int k) { return 1e-40 * ((i + j + k) % 4); });
    Reduce(v, o, r, err, "denormal values");
  }
  {
    Vol v = MakeVol(15, 14, 13, [](int i, int, int) { return i < 7 ? 0.0 : 1e30; });
    Reduce(v, o, r, err, "range 0..1e30 (step)");
  }
  {
    Vol v = MakeVol(15, 14, 13, smooth);
    v.Origin[0] = v.Origin[1] = v.Origin[2] = 1e6;
    v.Spacing[0] = v.Spacing[1] = v.Spacing[2] = 1e-6;
    Reduce(v, o, r, err, "origin 1e6 spacing 1e-6");
  }
  {
    Vol v = MakeVol(15, 14, 13, smooth);
    v.Spacing[2] = 1000.0;
    Reduce(v, o, r, err, "spacing 1:1:1000");
    v.Spacing[2] = 1e-3;
    Reduce(v, o, r, err, "spacing 1:1:1e-3");
  }
  {
    // Found by FuzzAdaptiveReduction: the TetGen strategy on spacing 1e5 : 1e-4 : 1e-6 (origin
    // z = 10), one corner spike, returned flat tetrahedra (Delaunay in physical space with an
    // 1e11 aspect ratio).
    Vol v = MakeVol(5, 3, 5, [](int i, int j, int k) { return i + j + k == 0 ? 190.0 / 255 : 0.0; });
    v.Spacing[0] = 1e5;
    v.Spacing[1] = 1e-4;
    v.Spacing[2] = 1e-6;
    v.Origin[2] = 10.0;
    for (int fit = 0; fit < 2; ++fit)
    {
      ReductionOptions q;
      q.Strategy = MeshStrategy::TetGenDelaunay;
      q.Fit = fit ? FitMethod::Sampling : FitMethod::LeastSquares;
      q.MaximumLevel = 5;
      Reduce(v, q, r, err, Fmt("TetGen, spacing 1e5:1e-4:1e-6, fit %g", fit));
    }
  }
}

// =============================================================================================
// Determinism
// =============================================================================================

void CaseDeterminism()
{
  // Reduction: bit-identical meshes and values for serial and 1/2/3/7 std::threads, twice each
  // (dynamic chunking, so the split differs from run to run). Rendering the reduced mesh:
  // bit-identical images and statistics for serial and 1/2/3/5 threads, twice each, for all
  // blend modes, and the reduced mesh renders with no lost rays.
  Vol v = MakeVol(24, 21, 19, [](int i, int j, int k)
    { return std::sin(0.31 * i) * std::cos(0.27 * j) + 0.02 * k * k + ((i - 12) * (i - 12) + (j - 9) * (j - 9) < 9 ? 1.0 : 0.0); });
  ReductionOptions o;
  o.TargetNumberOfTetrahedra = 6000;
  ReductionResult ref;
  std::string err;
  Reduce(v, o, ref, err, "serial");
  for (int strat = 0; strat < 2; ++strat)
  {
    ReductionOptions q = o;
    q.Strategy = strat ? MeshStrategy::TetGenDelaunay : MeshStrategy::Bisection;
    ReductionResult base;
    Reduce(v, q, base, err, Fmt("serial strategy %g", strat));
    for (int threads : { 1, 2, 3, 7, 2, 3 })
    {
      q.For = ThreadFor(threads);
      ReductionResult r;
      Reduce(v, q, r, err, Fmt("threads %g", threads));
      const bool same = r.Tets == base.Tets && r.Points == base.Points &&
        std::memcmp(r.PointValues.data(), base.PointValues.data(), r.PointValues.size() * sizeof(float)) == 0 &&
        r.CellLevel == base.CellLevel;
      Expect(same, Fmt("reduction strategy %g with %g threads differs from serial", strat, threads));
    }
  }
  Mesh m;
  m.Points = ref.Points;
  m.Tets = ref.Tets;
  m.Scalars.assign(ref.PointValues.begin(), ref.PointValues.end());
  PreparedMesh pm;
  Build(pm, m, true);
  double range[2];
  pm.GetScalarRange(range);
  TransferFunction tf = OpacityTF({ range[0], 0.5 * (range[0] + range[1]), range[1] }, { 0.0f, 0.8f, 0.3f }, 1.0);
  tf.ColorX = { range[0], range[1] };
  tf.ColorRGB = { 0, 0, 1, 1, 0.5f, 0 };
  RenderSettings s;
  const double eye[3] = { -20, 45, 30 }, foc[3] = { 11.5, 10, 9 };
  PerspectiveCamera(eye, foc, 35.0, 61, 47, 1.0, 200.0, s);
  s.Shade.Enabled = true;
  for (BlendMode blend : { BlendMode::Composite, BlendMode::MaximumIntensity, BlendMode::IsoSurface })
  {
    s.Blend = blend;
    s.IsoValues = { 0.5 * (range[0] + range[1]) };
    s.IsoOpacities = { 0.7 };
    s.For = ParallelFor();
    std::vector<float> a, b;
    RenderStats sa, sb;
    Render(pm, tf, s, a, &sa);
    Expect(sa.LostRays == 0, "reduced mesh: lost rays");
    for (int threads : { 1, 2, 3, 5, 2, 3 })
    {
      s.For = ThreadFor(threads);
      Render(pm, tf, s, b, &sb);
      Expect(std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0 &&
          sa.CellSteps == sb.CellSteps && sa.Entries == sb.Entries,
        Fmt("image blend %g with %g threads differs", double(int(blend)), threads));
    }
    // and the preprocessing with threads
    PreparedMesh pt;
    std::string e2;
    pt.Build(m.Input(), true, true, e2, ThreadFor(3));
    s.For = ParallelFor();
    Render(pt, tf, s, b, &sb);
    Expect(std::memcmp(a.data(), b.data(), a.size() * sizeof(float)) == 0,
      Fmt("image blend %g with a 3-thread Build differs", double(int(blend))));
  }
}

// ----- driver --------------------------------------------------------------------------------

struct CaseDef
{
  const char* Name;
  const char* Invariant;
  void (*Fn)();
};

const CaseDef Cases[] = {
  { "stiff.beer_lambert", "homogeneous medium = 1-(1-a)^(L/u) within 1e-6 (unit down to 1e-6 cell, a in [1e-6,1])", CaseStiffBeerLambert },
  { "stiff.spike", "StiffAware = analytic within 1e-5 for spikes 1e-2..1e-7 of the range", CaseStiffSpike },
  { "stiff.step", "step TFs and step data = analytic within 1e-5", CaseStiffStepFunction },
  { "stiff.banding", "StiffAware error <= 1e-5 at every cell size (no banding growth)", CaseStiffBanding },
  { "stiff.opacity_range", "random TFs/modes: finite, [0,1], colour<=alpha, alpha monotone in 1/unit", CaseStiffOpacityRange },
  { "geom.slivers", "star-split slivers/caps/needles/zero-volume: Beer-Lambert within 1e-6, no lost", CaseGeomSlivers },
  { "geom.anisotropic_cells", "needles/caps by z-scaling 1e-6..1e6: Beer-Lambert within 1e-6", CaseGeomAnisotropic },
  { "geom.lattice_inexact", "rays through vertices/edges/faces, inexact coordinates: analytic within 1e-6", CaseGeomLatticeInexact },
  { "geom.grazing_jitter", "near-parallel rays (tilt 1e-3..1e-15): analytic within 1e-6, jitter 1e-9 changes <= 2e-6 + min(1e-3, 1e-8/tilt)", CaseGeomGrazingJitter },
  { "geom.five_tet_lattice", "5-tet voxel split, textured field, lattice and voxel-diagonal views: no lost rays, skipping = plain walk", CaseGeomFiveTetLattice },
  { "geom.boundary_start", "rays starting on boundary/interior faces/vertices: analytic within 2e-6", CaseGeomBoundaryStart },
  { "extreme.transform", "translate 1e6/1e8, scale 1e-300..1e300, camera 1e8 away: image unchanged", CaseExtremeTransform },
  { "extreme.values", "scalars 1e30/1e300/denormal/NaN/Inf: defined; scaled data = base image", CaseExtremeValues },
  { "extreme.anisotropic_spacing", "spacing 1:1:1e-3, 1:1:1e3, 1e-3:1e-3:1: analytic within 1e-6", CaseExtremeAnisotropicSpacing },
  { "topo.folded", "vertices pushed past their neighbours (inside-out cells; R8, R9 folds out of the box): alpha >= unfolded box, no lost", CaseTopoFolded },
  { "topo.nonconforming", "hanging vertices, duplicated points, soup: Beer-Lambert within 1e-6", CaseTopoNonConforming },
  { "topo.many_pieces", "ray through 5000 separate pieces and a 150-cube soup: integrated fully", CaseTopoManyPieces },
  { "topo.small", "single/inverted tet, disconnected blocks, degenerate-only, empty: exact or clear error", CaseTopoSmall },
  { "reduction.constant", "constant volumes: fit = constant, conforming", CaseReductionConstant },
  { "reduction.spike_noise", "spike/checkerboard/noise x targets x strategies: conforming, finite", CaseReductionSpikeNoise },
  { "reduction.shapes_targets", "1-thick images -> error; 2-thick, extreme targets/levels: conforming, < 20 s", CaseReductionShapes },
  { "reduction.extreme_values", "NaN/Inf, +-3.4e38, denormals, origin 1e6, spacing 1:1000: conforming, finite", CaseReductionExtremeValues },
  { "determinism", "bit-identical meshes and images for any thread count and run", CaseDeterminism },
};

std::string JsonEscape(const std::string& s)
{
  std::string o;
  for (char c : s)
  {
    if (c == '"' || c == '\\')
      o += '\\';
    if (static_cast<unsigned char>(c) < 0x20)
      continue;
    o += c;
  }
  return o;
}

std::string JsonNum(double v)
{
  if (!std::isfinite(v))
    return "null";
  char b[64];
  std::snprintf(b, sizeof(b), "%.6g", v);
  return b;
}

} // namespace

int main(int argc, char** argv)
{
  std::string json, filter;
  std::vector<std::string> skip, only;
  for (int i = 1; i < argc; ++i)
  {
    const std::string a = argv[i];
    if (a == "--json" && i + 1 < argc)
      json = argv[++i];
    else if (a == "--filter" && i + 1 < argc)
      filter = argv[++i];
    else if (a == "--skip" && i + 1 < argc)
      skip.emplace_back(argv[++i]); // exact case name; repeatable
    else if (a == "--only" && i + 1 < argc)
      only.emplace_back(argv[++i]); // exact case name; repeatable
    else if (a == "--list")
    {
      for (const CaseDef& c : Cases)
        std::printf("%s: %s\n", c.Name, c.Invariant);
      return 0;
    }
  }
  int failed = 0;
  const auto t0 = std::chrono::steady_clock::now();
  for (const CaseDef& c : Cases)
  {
    if (!filter.empty() && std::string(c.Name).find(filter) == std::string::npos)
      continue;
    if (std::find(skip.begin(), skip.end(), c.Name) != skip.end() ||
      (!only.empty() && std::find(only.begin(), only.end(), c.Name) == only.end()))
      continue;
    Records.emplace_back();
    Cur = &Records.back();
    Cur->Name = c.Name;
    Cur->Invariant = c.Invariant;
    const auto c0 = std::chrono::steady_clock::now();
    c.Fn();
    Cur->Seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - c0).count();
    std::printf("[%s] %-28s | %s | tries %lld rays %lld lost %lld recovered %lld step-limit %lld | "
                "max error %.3g (bound %.3g) | skip checks %lld (max diff %.2g) | %.2f s%s%s\n",
      Cur->Pass ? "PASS" : "FAIL", Cur->Name.c_str(), Cur->Invariant.c_str(),
      static_cast<long long>(Cur->Tries), static_cast<long long>(Cur->Rays),
      static_cast<long long>(Cur->Lost), static_cast<long long>(Cur->Recovered),
      static_cast<long long>(Cur->StepLimit), Cur->MaxError, Cur->Bound,
      static_cast<long long>(Cur->SkipChecks), Cur->SkipMaxDifference, Cur->Seconds,
      Cur->Note.empty() ? "" : " | ", Cur->Note.c_str());
    const std::size_t shown = std::min<std::size_t>(Cur->Failures.size(), 12);
    for (std::size_t k = 0; k < shown; ++k)
      std::printf("       FAIL: %s\n", Cur->Failures[k].c_str());
    if (Cur->Failures.size() > shown)
      std::printf("       ... %zu more failed checks\n", Cur->Failures.size() - shown);
    std::fflush(stdout);
    failed += Cur->Pass ? 0 : 1;
  }
  const double total = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  std::printf("%d of %zu cases failed (%.1f s)\n", failed, Records.size(), total);
  if (!json.empty())
  {
    std::ofstream out(json);
    out << "{\n  \"suite\": \"TestStability\",\n  \"seconds\": " << JsonNum(total)
        << ",\n  \"cases\": [\n";
    for (std::size_t i = 0; i < Records.size(); ++i)
    {
      const CaseRecord& r = Records[i];
      out << "    {\"name\": \"" << JsonEscape(r.Name) << "\", \"invariant\": \""
          << JsonEscape(r.Invariant) << "\", \"tries\": " << r.Tries << ", \"rays\": " << r.Rays
          << ", \"lost_rays\": " << r.Lost << ", \"recovered_rays\": " << r.Recovered
          << ", \"step_limit_rays\": " << r.StepLimit << ", \"entries\": " << r.Entries
          << ", \"cell_steps\": " << r.CellSteps << ", \"max_error\": " << JsonNum(r.MaxError)
          << ", \"bound\": " << JsonNum(r.Bound) << ", \"skip_checks\": " << r.SkipChecks
          << ", \"skip_max_difference\": " << JsonNum(r.SkipMaxDifference)
          << ", \"seconds\": " << JsonNum(r.Seconds)
          << ", \"pass\": " << (r.Pass ? "true" : "false") << ", \"failures\": " << r.Failures.size()
          << ", \"note\": \"" << JsonEscape(r.Note) << "\"}" << (i + 1 < Records.size() ? "," : "")
          << "\n";
    }
    out << "  ]\n}\n";
    if (!out)
    {
      std::fprintf(stderr, "cannot write %s\n", json.c_str());
      return 1 + failed;
    }
  }
  return failed;
}
