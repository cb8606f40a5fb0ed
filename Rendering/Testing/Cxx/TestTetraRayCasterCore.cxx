// SPDX-License-Identifier: BSD-3-Clause
// Tests of the VTK-free ray-caster core (Rendering/Core/TetraRayCaster.h): exact Beer-Lambert,
// thread invariance, rays through vertices/edges/faces of Kuhn grids, non-convex and
// non-conforming meshes, extreme coordinates, stiff transfer functions against the reference,
// maximum intensity, iso-surfaces with smoothed normals, degenerate cells and bad input.
// Every check prints its figures; the exit code is the number of failed checks.
#include "TetraCoreTestUtilities.h"

#include "BoundaryEntry.h"
#include "TetraMeshPrep.h"

#include <chrono>
#include <cmath>
#include <limits>
#include <cstdio>
#include <cstring>
#include <new>
#include <string>
#include <vector>

using namespace tetracast;
using namespace tetracast::test;

namespace
{

int Failures = 0;

void Check(bool ok, const std::string& what)
{
  std::printf("[%s] %s\n", ok ? " ok " : "FAIL", what.c_str());
  std::fflush(stdout);
  Failures += ok ? 0 : 1;
}

std::string Fmt(const char* f, double a, double b = 0.0, double c = 0.0, double d = 0.0)
{
  char buf[512];
  std::snprintf(buf, sizeof(buf), f, a, b, c, d);
  return buf;
}

TransferFunction ConstantTF(double alpha, double unit, OpacityConvention conv)
{
  TransferFunction tf;
  tf.OpacityX = { 0.0, 1.0 };
  tf.OpacityY = { float(alpha), float(alpha) };
  tf.ColorX = { 0.0, 1.0 };
  tf.ColorRGB = { 1.0f, 0.5f, 0.25f, 1.0f, 0.5f, 0.25f };
  tf.UnitDistance = unit;
  tf.Convention = conv;
  return tf;
}

/// Opacity and colour linear in the scalar over [0, 1] (exponential convention).
TransferFunction RampTF(float alpha0, float alpha1, std::vector<float> rgb, double unit)
{
  TransferFunction tf;
  tf.OpacityX = { 0.0, 1.0 };
  tf.OpacityY = { alpha0, alpha1 };
  tf.ColorX = { 0.0, 1.0 };
  tf.ColorRGB = std::move(rgb);
  tf.UnitDistance = unit;
  return tf;
}

bool Render(const PreparedMesh& pm,
  const TransferFunction& tf,
  const RenderSettings& s,
  std::vector<float>& img,
  RenderStats& st)
{
  img.assign(4 * static_cast<std::size_t>(std::max(0, s.Width) * std::max(0, s.Height)), -1.f);
  std::string err;
  const bool ok = RenderImage(pm, tf, s, img.data(), st, err);
  if (!ok)
  {
    std::printf("       render error: %s\n", err.c_str());
  }
  return ok;
}

bool Prepare(PreparedMesh& pm, const Mesh& m, bool grad = false, bool smooth = true)
{
  std::string err;
  const bool ok = pm.Build(m.Input(), grad, smooth, err);
  if (!ok)
  {
    std::printf("       build error: %s\n", err.c_str());
  }
  return ok;
}

bool AllFinite(const std::vector<float>& img)
{
  for (std::size_t i = 0; i < img.size(); ++i)
  {
    if (!std::isfinite(img[i]) || img[i] < 0.f || img[i] > 1.f)
    {
      return false;
    }
  }
  return true;
}

const char* ModeName(IntegrationMode m)
{
  return m == IntegrationMode::Trapezoid
    ? "trapezoid"
    : (m == IntegrationMode::StiffAware ? "stiff" : "reference");
}

/// Max error of a homogeneous-medium image against 1-(1-a)^(L/u) (or 1-exp(-aL/u)) with L from
/// box clipping; boxes may be several (disjoint pieces). Pixels whose ray lies within 1e-9 of
/// a box face plane are skipped when @a skipGrazing (the length there is a matter of rounding).
double BeerLambertError(const RenderSettings& s,
  const std::vector<float>& img,
  double a,
  double unit,
  OpacityConvention conv,
  const std::vector<std::array<double, 6>>& boxes,
  bool skipGrazing,
  int* checked = nullptr)
{
  double err = 0.0;
  int n = 0;
  const double c[3] = { 1.0, 0.5, 0.25 };
  for (int j = 0; j < s.Height; ++j)
  {
    for (int i = 0; i < s.Width; ++i)
    {
      double o[3], d[3], len;
      PixelRay(s, i, j, o, d, len);
      double L = 0.0;
      bool grazing = false;
      for (const auto& b : boxes)
      {
        const double lo[3] = { b[0], b[2], b[4] }, hi[3] = { b[1], b[3], b[5] };
        L += ClipLength(o, d, len, lo, hi);
        for (int k = 0; k < 3; ++k)
        {
          if (std::fabs(d[k]) < 1e-12 &&
            (std::fabs(o[k] - lo[k]) < 1e-9 || std::fabs(o[k] - hi[k]) < 1e-9))
          {
            grazing = true;
          }
        }
      }
      if (skipGrazing && grazing)
      {
        continue;
      }
      const double alpha = conv == OpacityConvention::Exponential
        ? 1.0 - std::pow(1.0 - a, L / unit)
        : 1.0 - std::exp(-a * L / unit);
      const float* px = img.data() + 4 * (j * s.Width + i);
      err = std::max(err, std::fabs(px[3] - alpha));
      for (int k = 0; k < 3; ++k)
      {
        err = std::max(err, std::fabs(px[k] - c[k] * alpha));
      }
      ++n;
    }
  }
  if (checked)
  {
    *checked = n;
  }
  return err;
}

double SmoothField(double x, double y, double z)
{
  return 0.5 + 0.25 * std::sin(3.1 * x + 0.7) * std::cos(2.3 * y - 0.4) + 0.2 * (z - 0.5) +
    0.05 * std::sin(7.0 * x * y);
}

/// A 48x40 oblique view of the unit box, without early termination (exact Beer-Lambert checks).
RenderSettings BlockView()
{
  Camera cam = LookAt({ 2.2, 1.7, 3.1 }, { 0.5, 0.5, 0.5 }, 35.0);
  RenderSettings s;
  SetCamera(cam, 48, 40, s);
  s.EarlyRayTerminationThreshold = 1.0;
  return s;
}

// ---------------------------------------------------------------------------------------------

void TestBeerLambert()
{
  std::printf("== exact Beer-Lambert through a homogeneous block\n");
  const int n[3] = { 4, 4, 4 };
  const double org[3] = { 0.0, 0.0, 0.0 };
  Mesh m = MakeKuhnBox(n, org, 0.25, [](double, double, double) { return 0.5; });
  PreparedMesh pm;
  Check(Prepare(pm, m), "build 4^3 Kuhn block");
  RenderSettings s = BlockView();
  const std::vector<std::array<double, 6>> box = { { 0, 1, 0, 1, 0, 1 } };
  for (OpacityConvention conv : { OpacityConvention::Exponential, OpacityConvention::Linear })
  {
    for (double unit : { 0.2, 0.25e-4 })
    {
      for (IntegrationMode mode :
        { IntegrationMode::Trapezoid, IntegrationMode::StiffAware, IntegrationMode::Reference })
      {
        s.Integration = mode;
        TransferFunction tf = ConstantTF(0.3, unit, conv);
        std::vector<float> img;
        RenderStats st;
        const bool ok = Render(pm, tf, s, img, st);
        const double err = BeerLambertError(s, img, 0.3, unit, conv, box, false);
        Check(ok && err <= 1e-6 && st.LostRays == 0,
          std::string(conv == OpacityConvention::Exponential ? "exponential" : "linear") + " " +
            ModeName(mode) +
            Fmt(" unit %g: max error %.3g (<=1e-6), hit %g rays, lost %g",
              unit,
              err,
              double(st.RaysHit),
              double(st.LostRays)));
      }
    }
  }
  // Early ray termination stops at the threshold: opacity then lies in [threshold, 1].
  s.Integration = IntegrationMode::StiffAware;
  s.EarlyRayTerminationThreshold = 0.5;
  std::vector<float> img;
  RenderStats st;
  TransferFunction tf = ConstantTF(0.3, 0.05, OpacityConvention::Exponential);
  Render(pm, tf, s, img, st);
  double amax = 0.0;
  for (std::size_t p = 0; p < img.size(); p += 4)
  {
    amax = std::max(amax, double(img[p + 3]));
  }
  Check(st.TerminatedRays > 0 && amax >= 0.5 && amax < 0.9,
    Fmt("early termination at 0.5: %g rays terminated, max alpha %.4f",
      double(st.TerminatedRays),
      amax));
}

/// Distance along pixel (i, j)'s ray to the point at window depth @a z: what the core computes
/// from a depth buffer.
double DepthDistance(const RenderSettings& s, int i, int j, double z)
{
  double o[3], d[3], len;
  PixelRay(s, i, j, o, d, len);
  const double x = 2.0 * (i + 0.5) / s.Width - 1.0, y = 2.0 * (j + 0.5) / s.Height - 1.0;
  const double* M = s.InverseViewProjection;
  double v[4];
  for (int r = 0; r < 4; ++r)
  {
    v[r] = M[4 * r] * x + M[4 * r + 1] * y + M[4 * r + 2] * (2.0 * z - 1.0) + M[4 * r + 3];
  }
  double t = 0.0;
  for (int k = 0; k < 3; ++k)
  {
    t += (v[k] / v[3] - o[k]) * d[k];
  }
  return std::max(0.0, t);
}

/// Opaque geometry in the scene: a ray stops at the depth-buffer distance, so the opacity
/// through a homogeneous block is Beer-Lambert over the clipped length only.
void TestDepthBuffer()
{
  std::printf("== depth buffer of opaque geometry stops the rays\n");
  const int n[3] = { 4, 4, 4 };
  const double org[3] = { 0.0, 0.0, 0.0 };
  Mesh m = MakeKuhnBox(n, org, 0.25, [](double, double, double) { return 0.5; });
  PreparedMesh pm;
  Check(Prepare(pm, m), "build 4^3 Kuhn block");
  Camera cam = LookAt({ 2.2, 1.7, 3.1 }, { 0.5, 0.5, 0.5 }, 35.0);
  RenderSettings s;
  const int w = 48, h = 40;
  SetCamera(cam, w, h, s);
  s.EarlyRayTerminationThreshold = 1.0;
  // Distance along a pixel's ray to the point at window depth z: what the core computes.
  auto depthDistance = [&](int i, int j, double z) { return DepthDistance(s, i, j, z); };
  const double lo[3] = { 0, 0, 0 }, hi[3] = { 1, 1, 1 };
  // Opaque geometry in front of the block, inside it at a fraction of the chord growing to the
  // right, or none, interleaved over the pixels. Window depth found by bisection.
  std::vector<float> depth(static_cast<std::size_t>(w) * h, 1.0f);
  for (int j = 0; j < h; ++j)
  {
    for (int i = 0; i < w; ++i)
    {
      const double u = (i + 0.5) / w;
      double o[3], d[3], len, tin = 0.0;
      PixelRay(s, i, j, o, d, len);
      const double chord = ClipLength(o, d, len, lo, hi, &tin);
      const int kind = (i + j) % 3;
      if (chord <= 0.0 || kind == 2)
      {
        continue;
      }
      const double target = kind == 0 ? 0.5 * tin : tin + (0.1 + 0.8 * u) * chord;
      double za = 0.0, zb = 1.0;
      for (int it = 0; it < 60; ++it)
      {
        const double zm = 0.5 * (za + zb);
        (depthDistance(i, j, zm) < target ? za : zb) = zm;
      }
      depth[static_cast<std::size_t>(j) * w + i] = static_cast<float>(0.5 * (za + zb));
    }
  }
  s.Depth = depth.data();
  const double alpha = 0.3, unit = 0.2;
  const double tau = -std::log(1.0 - alpha) / unit;
  for (IntegrationMode mode : { IntegrationMode::Trapezoid, IntegrationMode::StiffAware })
  {
    s.Integration = mode;
    TransferFunction tf = ConstantTF(alpha, unit, OpacityConvention::Exponential);
    std::vector<float> img;
    RenderStats st;
    const bool ok = Render(pm, tf, s, img, st);
    double err = 0.0;
    int cut = 0, hidden = 0;
    for (int j = 0; j < h; ++j)
    {
      for (int i = 0; i < w; ++i)
      {
        double o[3], d[3], len;
        PixelRay(s, i, j, o, d, len);
        const std::size_t px = static_cast<std::size_t>(j) * w + i;
        const double z = depth[px];
        const double tmax = z < 1.0 ? std::min(len, depthDistance(i, j, z)) : len;
        const double full = ClipLength(o, d, len, lo, hi);
        const double part = ClipLength(o, d, tmax, lo, hi);
        cut += (full > 0.0 && part < full - 1e-6) ? 1 : 0;
        hidden += (full > 0.0 && part <= 0.0) ? 1 : 0;
        const double expect = 1.0 - std::exp(-tau * part);
        err = std::max(err, std::fabs(img[4 * px + 3] - expect));
      }
    }
    Check(ok && err <= 1e-6 && cut > 50 && hidden > 20 && st.LostRays == 0,
      std::string(ModeName(mode)) +
        Fmt(": alpha error %.3g (<=1e-6) with %g depth-clipped rays, %g fully hidden, lost %g",
          err,
          cut,
          hidden,
          double(st.LostRays)));
  }
}

/// The hard bound on steps per ray: with a tiny cap every long ray stops there, is counted,
/// and the image stays defined; with the automatic bound no ray reaches it.
void TestStepLimit()
{
  std::printf("== hard step bound per ray\n");
  const int n[3] = { 6, 6, 6 };
  const double org[3] = { 0.0, 0.0, 0.0 };
  Mesh m = MakeKuhnBox(n, org, 1.0 / 6.0, [](double x, double, double) { return x; });
  PreparedMesh pm;
  Check(Prepare(pm, m), "build 6^3 Kuhn block");
  Camera cam = LookAt({ 2.2, 1.7, 3.1 }, { 0.5, 0.5, 0.5 });
  RenderSettings s;
  SetCamera(cam, 40, 40, s);
  s.EarlyRayTerminationThreshold = 1.0;
  TransferFunction tf = ConstantTF(0.3, 0.5, OpacityConvention::Exponential);
  for (IntegrationMode mode : { IntegrationMode::Trapezoid, IntegrationMode::StiffAware })
  {
    s.Integration = mode;
    std::vector<float> full, capped;
    RenderStats st0, st1;
    s.MaxStepsPerRay = 0;
    const bool ok0 = Render(pm, tf, s, full, st0);
    s.MaxStepsPerRay = 5;
    const auto start = std::chrono::steady_clock::now();
    const bool ok1 = Render(pm, tf, s, capped, st1);
    const double secs =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    bool defined = true, lower = true;
    for (std::size_t p = 0; p < capped.size(); ++p)
    {
      defined = defined && std::isfinite(capped[p]) && capped[p] >= 0.0f && capped[p] <= 1.0f;
      if (p % 4 == 3)
      {
        lower = lower && capped[p] <= full[p] + 1e-7f;
      }
    }
    Check(ok0 && ok1 && st0.StepLimitRays == 0 && st1.StepLimitRays > 0 &&
        st1.CellSteps <= 5 * st1.RaysHit && defined && lower && secs < 5.0,
      std::string(ModeName(mode)) +
        Fmt(": cap 5 stops %g of %g hit rays (automatic bound: %g), %g steps, image defined",
          double(st1.StepLimitRays),
          double(st1.RaysHit),
          double(st0.StepLimitRays),
          double(st1.CellSteps)));
  }

  // A camera inside a long bar, looking along it: the boundary query finds the far end, and
  // with a cap of 5 steps neither the backward walk from there nor the greedy walk (1024 cells)
  // reaches the camera. Such a ray cannot be rendered, and must be counted (as cut by the
  // step bound), not left empty.
  const int nb[3] = { 2, 2, 1000 };
  Mesh bar = MakeKuhnBox(nb, org, 0.05, [](double, double, double z) { return z; });
  PreparedMesh pb;
  Check(Prepare(pb, bar), "build a 2 x 2 x 1000 Kuhn bar");
  SetCamera(LookAt({ 0.05, 0.05, 1.0 }, { 0.05, 0.05, 50.0 }, 0.05), 8, 8, s);
  s.Integration = IntegrationMode::Trapezoid;
  for (const int cap : { 0, 5 })
  {
    s.MaxStepsPerRay = cap;
    std::vector<float> img;
    RenderStats st;
    const bool ok = Render(pb, tf, s, img, st);
    std::int64_t empty = 0;
    for (std::size_t p = 3; p < img.size(); p += 4)
    {
      empty += img[p] == 0.0f ? 1 : 0;
    }
    const std::int64_t counted = st.LostRays + st.StepLimitRays;
    Check(ok && (cap == 0 ? empty == 0 && counted == 0 : empty > 0 && counted >= empty),
      Fmt("camera inside a bar, cap %g: %g empty pixels of 64; lost %g, step limit %g",
        double(cap),
        double(empty),
        double(st.LostRays),
        double(st.StepLimitRays)));
  }
}

/// The unit cube as an 8^3 Kuhn block with SmoothField, prepared with (smooth) gradients.
void PrepareSmoothBlock(PreparedMesh& pm)
{
  const int n[3] = { 8, 8, 8 };
  const double org[3] = { 0.0, 0.0, 0.0 };
  Prepare(pm, MakeKuhnBox(n, org, 0.125, SmoothField), true, true);
}

void TestThreads()
{
  std::printf("== identical images for any thread count\n");
  PreparedMesh pm;
  PrepareSmoothBlock(pm);
  Camera cam = LookAt({ -1.5, 2.0, 2.5 }, { 0.5, 0.5, 0.5 });
  RenderSettings s;
  SetCamera(cam, 67, 53, s);
  s.Shade.Enabled = true;
  TransferFunction tf;
  tf.OpacityX = { 0.2, 0.45, 0.55, 0.8 };
  tf.OpacityY = { 0.0, 0.6, 0.1, 0.9 };
  tf.ColorX = { 0.2, 0.5, 0.8 };
  tf.ColorRGB = { 0, 0, 1, 0, 1, 0, 1, 0, 0 };
  tf.UnitDistance = 0.1;
  for (BlendMode blend :
    { BlendMode::Composite, BlendMode::MaximumIntensity, BlendMode::IsoSurface })
  {
    s.Blend = blend;
    s.IsoValues = { 0.4, 0.6 };
    s.IsoOpacities = { 0.5, 1.0 };
    std::vector<float> ref, img;
    RenderStats st0, st;
    s.For = ParallelFor();
    Render(pm, tf, s, ref, st0);
    bool same = true;
    for (int threads : { 1, 2, 3, 8 })
    {
      s.For = ThreadFor(threads);
      Render(pm, tf, s, img, st);
      same = same && std::memcmp(ref.data(), img.data(), ref.size() * sizeof(float)) == 0 &&
        st.CellSteps == st0.CellSteps && st.Entries == st0.Entries;
    }
    Check(same && AllFinite(ref),
      Fmt("blend %g: serial and 1/2/3/8 threads bit-identical (%g cell steps)",
        double(int(blend)),
        double(st0.CellSteps)));
  }
}

/// PreparedMesh stores the cells in the Morton order of their centroids: the images and the
/// walk must not depend on the order of the input's cells, nor on the stored order (against
/// TetMeshInput::KeepCellOrder, which stores a shuffled input as it comes).
void TestCellOrder()
{
  std::printf("== images independent of the order of the cells\n");
  const int n[3] = { 8, 8, 8 };
  const double org[3] = { 0.0, 0.0, 0.0 };
  const Mesh m = MakeKuhnBox(n, org, 0.125, SmoothField);
  const std::size_t nt = m.Tets.size() / 4;
  std::vector<std::size_t> perm(nt);
  for (std::size_t t = 0; t < nt; ++t)
  {
    perm[t] = t;
  }
  std::uint64_t x = 12345;
  for (std::size_t t = nt - 1; t > 0; --t)
  {
    x = x * 6364136223846793005ULL + 1442695040888963407ULL;
    std::swap(perm[t], perm[static_cast<std::size_t>((x >> 33) % (t + 1))]);
  }
  Mesh shuffled = m;
  std::vector<double> cells(nt), shuffledCells(nt);
  for (std::size_t t = 0; t < nt; ++t)
  {
    cells[t] = 0.25 * (m.Scalars[m.Tets[4 * t]] + m.Scalars[m.Tets[4 * t + 1]] +
                        m.Scalars[m.Tets[4 * t + 2]] + m.Scalars[m.Tets[4 * t + 3]]);
  }
  for (std::size_t t = 0; t < nt; ++t)
  {
    std::copy(&m.Tets[4 * perm[t]], &m.Tets[4 * perm[t]] + 4, &shuffled.Tets[4 * t]);
    shuffledCells[t] = cells[perm[t]];
  }
  TransferFunction tf;
  // Transparent below 0.5: about half the cells are empty space.
  tf.OpacityX = { 0.5, 0.6, 0.8 };
  tf.OpacityY = { 0.0, 0.6, 0.9 };
  tf.ColorX = { 0.2, 0.5, 0.8 };
  tf.ColorRGB = { 0, 0, 1, 0, 1, 0, 1, 0, 0 };
  tf.UnitDistance = 0.1;
  for (int pointData = 1; pointData >= 0; --pointData)
  {
    const char* kind = pointData ? "point" : "cell";
    // 0: input order, Morton order stored; 1: shuffled, Morton order stored (the same records);
    // 2: shuffled and stored as it comes.
    TetMeshInput in[3] = { m.Input(), shuffled.Input(), shuffled.Input() };
    in[2].KeepCellOrder = true;
    if (!pointData)
    {
      in[0].CellScalars = cells.data();
      in[1].CellScalars = in[2].CellScalars = shuffledCells.data();
    }
    PreparedMesh pm[3];
    std::string err;
    bool built = true;
    for (int k = 0; k < 3; ++k)
    {
      built = pm[k].Build(in[k], true, true, err) && built;
    }
    Check(built, std::string("build: input order, shuffled, shuffled and kept (") + kind +
        " scalars)");
    // The stored orders: shuffled-kept holds the cells as they came, the others another order.
    const std::vector<std::int32_t>& kept = pm[2].GetImpl()->TetIds;
    const std::vector<std::int32_t>& sorted = pm[1].GetImpl()->TetIds;
    Check(kept.size() == shuffled.Tets.size() &&
        std::equal(kept.begin(), kept.end(), shuffled.Tets.begin()) && sorted != kept &&
        sorted == pm[0].GetImpl()->TetIds,
      "  KeepCellOrder stores the input's order, the default one order for any input order");
    for (int variant = 0; variant < 5; ++variant)
    {
      if (!pointData && variant == 3)
      {
        continue; // iso-surfaces need point scalars
      }
      RenderSettings s;
      SetCamera(LookAt({ -1.5, 2.0, 2.5 }, { 0.5, 0.5, 0.5 }), 61, 47, s);
      s.For = ThreadFor(2);
      s.Shade.Enabled = variant == 1;
      s.Blend = variant == 2 ? BlendMode::MaximumIntensity
                             : (variant == 3 ? BlendMode::IsoSurface : BlendMode::Composite);
      s.IsoValues = { 0.4, 0.6 };
      s.IsoOpacities = { 0.5, 1.0 };
      s.Integration = variant == 4 ? IntegrationMode::Trapezoid : IntegrationMode::StiffAware;
      // Composite: with empty-space skipping (its region is built from the cells) and without.
      const bool skip = s.Blend == BlendMode::Composite && variant != 4;
      ActiveRegion region[3];
      std::vector<float> img[3];
      RenderStats st[3];
      bool ok = true, active = true;
      for (int k = 0; k < 3; ++k)
      {
        RenderSettings sk = s;
        if (skip)
        {
          ok = region[k].Build(pm[k], tf, s, err) && ok;
          active = active && region[k].IsActive() &&
            region[k].GetNumberOfVisibleTets() == region[0].GetNumberOfVisibleTets();
          sk.Skip = &region[k];
        }
        ok = Render(pm[k], tf, sk, img[k], st[k]) && ok;
      }
      if (skip)
      {
        Check(ok && active,
          Fmt("  variant %g: the three skipping regions are active, %g visible cells",
            double(variant), double(region[0].GetNumberOfVisibleTets())));
      }
      bool same = ok && st[0].RaysHit > 0;
      for (int k = 1; k < 3; ++k)
      {
        same = same && std::memcmp(img[0].data(), img[k].data(), img[0].size() * 4) == 0 &&
          st[k].CellSteps == st[0].CellSteps && st[k].Entries == st[0].Entries &&
          st[k].RaysHit == st[0].RaysHit;
      }
      Check(same,
        std::string("  ") + kind +
          Fmt(" scalars, variant %g: input order, shuffled and shuffled-kept give bit-identical "
              "images, %g cell steps and %g entries",
            double(variant), double(st[0].CellSteps), double(st[0].Entries)));
    }
  }
}

void TestImageRefinement()
{
  std::printf("== adaptive image refinement\n");
  PreparedMesh pm;
  PrepareSmoothBlock(pm);
  RenderSettings s;
  // Odd sizes: the lattice ends off the last row and column, whose pixels must be traced.
  SetCamera(LookAt({ -1.5, 2.0, 2.5 }, { 0.5, 0.5, 0.5 }), 97, 75, s);
  const TransferFunction tf = RampTF(0.1f, 0.6f, { 0, 0, 1, 1, 0.5f, 0 }, 0.5);
  const std::int64_t pixels = static_cast<std::int64_t>(s.Width) * s.Height;
  std::vector<float> full, img;
  RenderStats st0, st;
  Render(pm, tf, s, full, st0);
  Check(st0.Rays == pixels && st0.InterpolatedPixels == 0, "tolerance 0: one ray per pixel");

  // Every interpolated pixel lies within the tolerance of its neighbours, and the smooth field
  // keeps the image within the tolerance of the full one; fewer rays where it is smooth (the
  // background included).
  for (double tol : { 1.0 / 255.0, 4.0 / 255.0 })
  {
    s.ImageRefinementTolerance = tol;
    s.For = ParallelFor();
    Render(pm, tf, s, img, st);
    const double diff = MaxDifference(full, img);
    // Interpolated pixels may be interpolated again one level down: the error is not bounded
    // by the tolerance itself, but stays near it on a smooth image.
    const double rms = RmsDifference(full, img);
    Check(st.Rays + st.InterpolatedPixels == pixels && st.InterpolatedPixels > pixels / 3 &&
        st.LostRays == 0 && diff <= 2.0 * tol && rms <= 0.25 * tol && AllFinite(img),
      Fmt("tolerance %.4f: %g of %g pixels interpolated, difference to one ray per pixel max "
          "%.2g",
        tol, double(st.InterpolatedPixels), double(pixels), diff) + Fmt(", RMS %.2g", rms));
    bool same = true;
    for (int threads : { 1, 2, 3 })
    {
      RenderStats stt;
      std::vector<float> other;
      s.For = ThreadFor(threads);
      Render(pm, tf, s, other, stt);
      same = same && std::memcmp(other.data(), img.data(), img.size() * sizeof(float)) == 0 &&
        stt.Rays == st.Rays && stt.InterpolatedPixels == st.InterpolatedPixels;
    }
    Check(same, Fmt("tolerance %.4f: serial and 1/2/3 threads bit-identical", tol));
  }

  // A sharp silhouette: the pixels next to it disagree and are traced, so the mesh's edge is
  // not blurred (huge tolerance aside). Opaque medium, black background.
  {
    TransferFunction opaque = tf;
    opaque.OpacityY = { 1.0, 1.0 };
    opaque.UnitDistance = 0.01;
    s.ImageRefinementTolerance = 0.0;
    s.For = ParallelFor();
    Render(pm, opaque, s, full, st0);
    s.ImageRefinementTolerance = 2.0 / 255.0;
    Render(pm, opaque, s, img, st);
    // Silhouette pixels: alpha differs from a 4-neighbour's in the full image.
    int edge = 0, edgeWrong = 0;
    for (int j = 0; j < s.Height; ++j)
    {
      for (int i = 0; i < s.Width; ++i)
      {
        const std::int64_t p = static_cast<std::int64_t>(j) * s.Width + i;
        bool onEdge = false;
        for (int k = 0; k < 4; ++k)
        {
          const int ii = i + (k == 0) - (k == 1), jj = j + (k == 2) - (k == 3);
          if (ii >= 0 && jj >= 0 && ii < s.Width && jj < s.Height)
          {
            const std::int64_t q = static_cast<std::int64_t>(jj) * s.Width + ii;
            onEdge = onEdge || std::fabs(full[4 * p + 3] - full[4 * q + 3]) > 0.1;
          }
        }
        edge += onEdge ? 1 : 0;
        edgeWrong += std::fabs(full[4 * p + 3] - img[4 * p + 3]) > 2.0 / 255.0 ? 1 : 0;
      }
    }
    // Where the outline turns between two agreeing lattice rays (the box's corners) a pixel or
    // two can be interpolated across it: the method's known limit, bounded here.
    Check(edge > 100 && edgeWrong * 50 <= edge && st.InterpolatedPixels > pixels / 3,
      Fmt("opaque silhouette (%g pixels): %g alpha values off by more than the tolerance, %g "
          "pixels interpolated",
        double(edge), double(edgeWrong), double(st.InterpolatedPixels)));
  }

  // A tolerance of 1 interpolates everything that has all neighbours in the image: rays are
  // cast only on the 4-pixel lattice and next to the image's last row and column.
  {
    s.ImageRefinementTolerance = 1.0;
    Render(pm, tf, s, img, st);
    std::int64_t expected = 0;
    for (int j = 0; j < s.Height; ++j)
    {
      for (int i = 0; i < s.Width; ++i)
      {
        const bool lattice = i % 4 == 0 && j % 4 == 0;
        const int h = (i % 2 == 0 && j % 2 == 0) ? 2 : 1;
        const bool inside = i + h < s.Width && j + h < s.Height;
        expected += lattice || !inside ? 1 : 0;
      }
    }
    Check(st.Rays <= expected && st.Rays > pixels / 20,
      Fmt("tolerance 1: %g rays for %g pixels (at most %g expected)", double(st.Rays),
        double(pixels), double(expected)));
  }

  // Bad values are rejected.
  for (double bad : { -1.0 / 255.0, std::numeric_limits<double>::quiet_NaN(),
         std::numeric_limits<double>::infinity() })
  {
    s.ImageRefinementTolerance = bad;
    std::string err;
    std::vector<float> out(4 * static_cast<std::size_t>(pixels));
    RenderStats sb;
    const bool ok = RenderImage(pm, tf, s, out.data(), sb, err);
    Check(!ok && !err.empty(), "ImageRefinementTolerance " + std::to_string(bad) +
        " rejected: " + err);
  }
}

/// Orthographic camera whose pixel centres lie on the projected vertex lattice of a Kuhn grid
/// with unit spacing, for view direction @a dir (towards the scene) and up vector @a up.
void LatticeCamera(const double dir[3],
  const double up[3],
  double du,
  double dv,
  int w,
  int h,
  const double focal[3],
  RenderSettings& s)
{
  Camera cam;
  cam.Parallel = true;
  for (int k = 0; k < 3; ++k)
  {
    cam.Focal[k] = focal[k];
    cam.Eye[k] = focal[k] - 30.0 * dir[k];
    cam.Up[k] = up[k];
  }
  cam.Near = 1.0;
  cam.Far = 60.0;
  cam.ParallelScale = 0.5 * h * dv;
  SetCamera(cam, w, h, s);
  // Non-square pixels (du != dv): rescale the x row of the projection, i.e. the first column
  // of its inverse.
  const double aspectFix = (du * w) / (dv * h) / (double(w) / h);
  for (int r = 0; r < 4; ++r)
  {
    s.InverseViewProjection[4 * r] *= aspectFix;
  }
}

void TestLatticeRays()
{
  std::printf("== rays exactly through vertices, along edges and within faces (Kuhn grid)\n");
  const int n[3] = { 6, 6, 6 };
  const double org[3] = { 0.0, 0.0, 0.0 };
  Mesh constant = MakeKuhnBox(n, org, 1.0, [](double, double, double) { return 0.5; });
  Mesh linear =
    MakeKuhnBox(n, org, 1.0, [](double x, double y, double z) { return x + 2 * y + 3 * z; });
  PreparedMesh pc, pl;
  Prepare(pc, constant);
  Prepare(pl, linear);
  const std::vector<std::array<double, 6>> box = { { 0, 6, 0, 6, 0, 6 } };
  struct View
  {
    const char* Name;
    double Dir[3], Up[3], Du, Dv;
  };
  const double s2 = std::sqrt(2.0), s3 = std::sqrt(3.0), s6 = std::sqrt(6.0);
  const View views[] = {
    { "axis -z", { 0, 0, -1 }, { 0, 1, 0 }, 1.0, 1.0 },
    { "axis +x", { 1, 0, 0 }, { 0, 0, 1 }, 1.0, 1.0 },
    { "axis -y", { 0, -1, 0 }, { 1, 0, 0 }, 0.5, 0.5 },
    { "face diagonal (1,1,0)", { -1 / s2, -1 / s2, 0 }, { 0, 0, 1 }, 1 / s2, 0.5 },
    { "face diagonal (0,1,-1)", { 0, 1 / s2, -1 / s2 }, { 1, 0, 0 }, 1 / s2, 1.0 },
    { "main diagonal (1,1,1)", { -1 / s3, -1 / s3, -1 / s3 }, { 0, 0, 1 }, 1 / s2, 1 / s6 },
    { "main diagonal (1,-1,1)", { 1 / s3, -1 / s3, 1 / s3 }, { 0, 0, 1 }, 1 / s2, 1 / s6 },
  };
  const double focal[3] = { 3.0, 3.0, 3.0 };
  for (const View& v : views)
  {
    RenderSettings s;
    LatticeCamera(v.Dir, v.Up, v.Du, v.Dv, 31, 29, focal, s);
    s.EarlyRayTerminationThreshold = 1.0;
    for (IntegrationMode mode : { IntegrationMode::Trapezoid, IntegrationMode::StiffAware })
    {
      s.Integration = mode;
      TransferFunction tf = ConstantTF(0.2, 1.5, OpacityConvention::Exponential);
      std::vector<float> img;
      RenderStats st;
      Render(pc, tf, s, img, st);
      int checked = 0;
      const double err =
        BeerLambertError(s, img, 0.2, 1.5, OpacityConvention::Exponential, box, true, &checked);
      Check(st.LostRays == 0 && st.StepLimitRays == 0 && err <= 1e-6,
        std::string(v.Name) + " " + ModeName(mode) +
          Fmt(": constant field max error %.3g over %g rays, lost %g, recovered %g",
            err,
            double(checked),
            double(st.LostRays),
            double(st.RecoveredRays)));
    }
    // Linear field, linear opacity ramp, linear convention: optical depth is L/u times the mean
    // of the end opacities, exactly.
    TransferFunction tf;
    tf.OpacityX = { 0.0, 36.0 };
    tf.OpacityY = { 0.0f, 0.5f };
    tf.UnitDistance = 2.0;
    tf.Convention = OpacityConvention::Linear;
    s.Integration = IntegrationMode::StiffAware;
    std::vector<float> img;
    RenderStats st;
    Render(pl, tf, s, img, st);
    double err = 0.0;
    for (int j = 0; j < s.Height; ++j)
    {
      for (int i = 0; i < s.Width; ++i)
      {
        double o[3], d[3], len, tin = 0.0;
        PixelRay(s, i, j, o, d, len);
        const double lo[3] = { 0, 0, 0 }, hi[3] = { 6, 6, 6 };
        const double L = ClipLength(o, d, len, lo, hi, &tin);
        bool grazing = false;
        for (int k = 0; k < 3; ++k)
        {
          grazing = grazing ||
            (std::fabs(d[k]) < 1e-12 && (std::fabs(o[k]) < 1e-9 || std::fabs(o[k] - 6) < 1e-9));
        }
        if (grazing)
        {
          continue;
        }
        auto f = [&](double t)
        { return (o[0] + t * d[0]) + 2 * (o[1] + t * d[1]) + 3 * (o[2] + t * d[2]); };
        const double a0 = 0.5 * f(tin) / 36.0, a1 = 0.5 * f(tin + L) / 36.0;
        const double alpha = L > 0 ? 1.0 - std::exp(-L / 2.0 * 0.5 * (a0 + a1)) : 0.0;
        err = std::max(err, std::fabs(img[4 * (j * s.Width + i) + 3] - alpha));
      }
    }
    Check(st.LostRays == 0 && err <= 1e-6,
      std::string(v.Name) +
        Fmt(": linear field max error %.3g, %g cell steps, lost %g",
          err,
          double(st.CellSteps),
          double(st.LostRays)));
  }
}
/// Length of the ray segment [0, tmax] inside the box [lo, hi] and every half-space
/// a x + b y + c z + d >= 0 of @a planes (4 values each).
double ClipLengthPlanes(const double o[3],
  const double d[3],
  double tmax,
  const double lo[3],
  const double hi[3],
  const std::vector<double>& planes)
{
  double t0 = 0.0, t1 = tmax;
  for (std::size_t q = 0; q < planes.size(); q += 4)
  {
    const double* c = &planes[q];
    const double num = c[0] * o[0] + c[1] * o[1] + c[2] * o[2] + c[3];
    const double den = c[0] * d[0] + c[1] * d[1] + c[2] * d[2];
    if (den > 0.0)
    {
      t0 = std::max(t0, -num / den);
    }
    else if (den < 0.0)
    {
      t1 = std::min(t1, -num / den);
    }
    else if (num < 0.0)
    {
      return 0.0;
    }
  }
  if (!(t1 > t0))
  {
    return 0.0;
  }
  const double o0[3] = { o[0] + t0 * d[0], o[1] + t0 * d[1], o[2] + t0 * d[2] };
  return ClipLength(o0, d, t1 - t0, lo, hi);
}

/// Clipping planes (RenderSettings::ClipPlanes) cut every ray exactly: through a homogeneous
/// block the opacity is Beer-Lambert over the part of the chord the planes keep, from a camera
/// outside or inside the block, with or without empty-space skipping. Also the case the planes
/// share with opaque geometry seen from inside the mesh: a camera inside the mesh looking at a
/// depth buffer inside it too (before, the walk found no boundary crossing up to the depth and
/// left those rays empty).
void TestClipPlanes()
{
  std::printf("== clipping planes, and opaque geometry seen from inside the mesh\n");
  const int n[3] = { 4, 4, 4 };
  const double org[3] = { 0.0, 0.0, 0.0 };
  Mesh m = MakeKuhnBox(n, org, 0.25, [](double, double, double) { return 0.5; });
  PreparedMesh pm;
  Check(Prepare(pm, m), "build 4^3 Kuhn block");
  const double alpha = 0.3, unit = 0.2;
  const double tau = -std::log(1.0 - alpha) / unit;
  const double lo[3] = { 0, 0, 0 }, hi[3] = { 1, 1, 1 };
  const TransferFunction tf = ConstantTF(alpha, unit, OpacityConvention::Exponential);
  // Max alpha error against Beer-Lambert over the kept chord; counts rays the planes shorten
  // and rays they remove.
  auto check = [&](const RenderSettings& s, const std::vector<float>& img, const double* tmax,
                 int& cut, int& removed)
  {
    double err = 0.0;
    cut = removed = 0;
    for (int j = 0; j < s.Height; ++j)
    {
      for (int i = 0; i < s.Width; ++i)
      {
        double o[3], d[3], len;
        PixelRay(s, i, j, o, d, len);
        const std::size_t px = static_cast<std::size_t>(j) * s.Width + i;
        const double t1 = tmax ? std::min(len, tmax[px]) : len;
        const double full = ClipLength(o, d, t1, lo, hi);
        const double kept = ClipLengthPlanes(o, d, t1, lo, hi, s.ClipPlanes);
        cut += full > 0.0 && kept > 0.0 && kept < full - 1e-6 ? 1 : 0;
        removed += full > 0.0 && kept <= 0.0 ? 1 : 0;
        err = std::max(err, std::fabs(img[4 * px + 3] - (1.0 - std::exp(-tau * kept))));
      }
    }
    return err;
  };
  const Camera outside = LookAt({ 2.2, 1.7, 3.1 }, { 0.5, 0.5, 0.5 }, 35.0);
  Camera inside;
  const double eye[3] = { 0.43, 0.61, 0.37 };
  std::copy(eye, eye + 3, inside.Eye);
  inside.Focal[0] = 2.0;
  inside.Focal[1] = 1.5;
  inside.Focal[2] = -1.0;
  inside.ViewAngle = 100;
  inside.Near = 0.01;
  // Outside: x >= 0.4 and x + y + z <= 2.2. Inside: the half-space beyond a plane 0.2 ahead of
  // the eye (the rays start inside the mesh there) and y >= 0.3.
  double f[3], fl = 0.0;
  for (int k = 0; k < 3; ++k)
  {
    f[k] = inside.Focal[k] - eye[k];
    fl += f[k] * f[k];
  }
  fl = std::sqrt(fl);
  double fd = 0.0;
  for (int k = 0; k < 3; ++k)
  {
    f[k] /= fl;
    fd += f[k] * (eye[k] + 0.2 * f[k]);
  }
  const std::vector<double> outsidePlanes = { 1, 0, 0, -0.4, -1, -1, -1, 2.2 };
  const std::vector<double> insidePlanes = { f[0], f[1], f[2], -fd, 0, 1, 0, -0.3 };
  const struct
  {
    const char* Name;
    const Camera* Cam;
    const std::vector<double>* Planes;
  } cases[] = { { "camera outside, two planes", &outside, &outsidePlanes },
    { "camera inside, rays start on a plane inside the mesh", &inside, &insidePlanes } };
  for (const auto& c : cases)
  {
    RenderSettings s;
    SetCamera(*c.Cam, 48, 40, s);
    s.EarlyRayTerminationThreshold = 1.0;
    s.ClipPlanes = *c.Planes;
    for (IntegrationMode mode : { IntegrationMode::Trapezoid, IntegrationMode::StiffAware })
    {
      s.Integration = mode;
      for (int skip = 0; skip < 2; ++skip)
      {
        ActiveRegion region;
        std::string err;
        s.Skip = nullptr;
        if (skip && !region.Build(pm, tf, s, err))
        {
          Check(false, "region: " + err);
          continue;
        }
        s.Skip = skip ? &region : nullptr;
        std::vector<float> img;
        RenderStats st;
        const bool ok = Render(pm, tf, s, img, st);
        int cut = 0, removed = 0;
        const double e = check(s, img, nullptr, cut, removed);
        Check(ok && e <= 1e-6 && cut > 50 && removed >= 10 && st.LostRays == 0,
          std::string(c.Name) + ", " + ModeName(mode) + (skip ? ", skipping" : "") +
            Fmt(": alpha error %.3g (<=1e-6), %g rays cut, %g removed, lost %g",
              e,
              cut,
              removed,
              double(st.LostRays)));
      }
    }
  }
  {
    // Camera inside the mesh, opaque geometry inside it too: Beer-Lambert up to the depth.
    RenderSettings s;
    const int w = 32, h = 32;
    SetCamera(inside, w, h, s);
    s.EarlyRayTerminationThreshold = 1.0;
    std::vector<float> depth(static_cast<std::size_t>(w) * h);
    std::vector<double> tmax(depth.size());
    for (int j = 0; j < h; ++j)
    {
      for (int i = 0; i < w; ++i)
      {
        // Window depths 0.95 ... 0.995 over the image: 0.2 to 2 units from the eye.
        const std::size_t px = static_cast<std::size_t>(j) * w + i;
        const double z = 0.95 + 0.045 * (i + 0.5) / w;
        depth[px] = static_cast<float>(z);
        tmax[px] = DepthDistance(s, i, j, depth[px]);
      }
    }
    s.Depth = depth.data();
    int inMesh = 0;
    for (int j = 0; j < h; ++j)
    {
      for (int i = 0; i < w; ++i)
      {
        double o[3], d[3], len;
        PixelRay(s, i, j, o, d, len);
        const std::size_t px = static_cast<std::size_t>(j) * w + i;
        inMesh += ClipLength(o, d, len, lo, hi) > tmax[px] + 1e-6 ? 1 : 0;
      }
    }
    for (IntegrationMode mode : { IntegrationMode::Trapezoid, IntegrationMode::StiffAware })
    {
      s.Integration = mode;
      std::vector<float> img;
      RenderStats st;
      const bool ok = Render(pm, tf, s, img, st);
      int cut = 0, removed = 0;
      const double e = check(s, img, tmax.data(), cut, removed);
      Check(ok && e <= 1e-6 && inMesh > 100 && st.LostRays == 0,
        std::string("camera inside, depth buffer inside the mesh, ") + ModeName(mode) +
          Fmt(": alpha error %.3g (<=1e-6), %g of %g rays end inside the mesh, lost %g",
            e,
            inMesh,
            w * h,
            double(st.LostRays)));
    }
  }
  {
    // A plane that keeps nothing of the mesh, and bad planes.
    RenderSettings s;
    SetCamera(outside, 24, 20, s);
    s.ClipPlanes = { 1, 0, 0, -2 };
    std::vector<float> img;
    RenderStats st;
    const bool ok = Render(pm, tf, s, img, st);
    double amax = 0.0;
    for (std::size_t p = 3; p < img.size(); p += 4)
    {
      amax = std::max(amax, double(img[p]));
    }
    Check(ok && st.RaysHit == 0 && amax == 0.0, "a plane beyond the mesh: empty image, no ray hits");
    const std::vector<std::vector<double>> bad = { { 1, 0, 0 }, { 0, 0, 0, 1 },
      { 1, 0, std::numeric_limits<double>::quiet_NaN(), 0 },
      { 1, 0, 0, std::numeric_limits<double>::infinity() } };
    bool refused = true;
    for (const auto& b : bad)
    {
      s.ClipPlanes = b;
      refused = refused && !Render(pm, tf, s, img, st);
    }
    Check(refused, "3 values, a zero normal, NaN, infinity: refused");
    // The scale of a plane's coefficients does not matter, even where their squares would
    // overflow or underflow.
    std::vector<float> unit, big, tiny;
    s.ClipPlanes = { 1, 1, 0, -1.2 };
    const bool ok1 = Render(pm, tf, s, unit, st);
    s.ClipPlanes = { 1e300, 1e300, 0, -1.2e300 };
    const bool ok2 = Render(pm, tf, s, big, st);
    s.ClipPlanes = { 1e-200, 1e-200, 0, -1.2e-200 };
    const bool ok3 = Render(pm, tf, s, tiny, st);
    Check(ok1 && ok2 && ok3 && MaxDifference(unit, big) <= 1e-6 && MaxDifference(unit, tiny) <= 1e-6,
      Fmt("plane coefficients scaled by 1e300 / 1e-200: max difference %.3g / %.3g (<=1e-6)",
        ok2 ? MaxDifference(unit, big) : 1e9,
        ok3 ? MaxDifference(unit, tiny) : 1e9));
  }
  {
    // Planes on the mesh's own boundary (a crop box equal to the bounds): every ray starts or
    // ends exactly on a boundary face; the image is the unclipped one.
    for (const Camera* cam : { &outside, static_cast<const Camera*>(&inside) })
    {
      RenderSettings s;
      SetCamera(*cam, 48, 40, s);
      s.EarlyRayTerminationThreshold = 1.0;
      std::vector<float> plain, boxed;
      RenderStats st0, st1;
      const bool ok0 = Render(pm, tf, s, plain, st0);
      s.ClipPlanes = { 1, 0, 0, 0, -1, 0, 0, 1, 0, 1, 0, 0, 0, -1, 0, 1, 0, 0, 1, 0, 0, 0, -1, 1 };
      const bool ok1 = Render(pm, tf, s, boxed, st1);
      const double e = ok0 && ok1 ? MaxDifference(plain, boxed) : 1e9;
      Check(e <= 1e-6 && st1.LostRays == 0,
        std::string(cam == &outside ? "camera outside" : "camera inside") +
          Fmt(": planes on the mesh's boundary, max difference %.3g to the unclipped image, "
              "lost %g",
            e,
            double(st1.LostRays)));
    }
  }
}


void TestNonConvex()
{
  std::printf("== non-convex, disconnected and non-conforming meshes, camera inside\n");
  const double a = 0.3, unit = 0.5;
  TransferFunction tf = ConstantTF(a, unit, OpacityConvention::Exponential);
  auto one = [](double, double, double) { return 0.5; };
  {
    // Two separated blocks along the view direction.
    const int n1[3] = { 3, 3, 3 }, n2[3] = { 2, 2, 2 };
    const double o1[3] = { 0, 0, 0 }, o2[3] = { 0, 0, 2 };
    Mesh m = MakeKuhnBox(n1, o1, 1.0 / 3.0, one);
    m.Append(MakeKuhnBox(n2, o2, 0.5, one));
    PreparedMesh pm;
    Prepare(pm, m);
    Camera cam;
    cam.Parallel = true;
    cam.Eye[0] = cam.Focal[0] = 0.5;
    cam.Eye[1] = cam.Focal[1] = 0.5;
    cam.Eye[2] = 10;
    cam.Focal[2] = 0;
    cam.ParallelScale = 0.45;
    RenderSettings s;
    SetCamera(cam, 16, 16, s);
    s.EarlyRayTerminationThreshold = 1.0;
    std::vector<float> img;
    RenderStats st;
    Render(pm, tf, s, img, st);
    const double expected = 1.0 - std::pow(1.0 - a, 2.0 / unit);
    double err = 0.0;
    for (std::size_t p = 0; p < img.size(); p += 4)
    {
      err = std::max(err, std::fabs(img[p + 3] - expected));
    }
    Check(err < 1e-6 && st.Entries == 2 * st.Rays && st.RaysHit == st.Rays && st.LostRays == 0,
      Fmt("two blocks along the ray: alpha error %.3g, entries/ray %.3f (2), expected alpha %.6f",
        err,
        double(st.Entries) / st.Rays,
        expected));
  }
  {
    // Omitted cubes (a 3D checkerboard with holes) seen obliquely: every kept cube adds its
    // clipped length.
    const int n[3] = { 4, 4, 4 };
    const double org[3] = { 0, 0, 0 };
    auto keep = [](int i, int j, int k) { return ((i + j + k) % 2 == 0) || (i == 1 && j == 2); };
    Mesh m = MakeKuhnBox(n, org, 0.25, one, keep);
    PreparedMesh pm;
    Prepare(pm, m);
    std::vector<std::array<double, 6>> boxes;
    for (int k = 0; k < 4; ++k)
    {
      for (int j = 0; j < 4; ++j)
      {
        for (int i = 0; i < 4; ++i)
        {
          if (keep(i, j, k))
          {
            boxes.push_back(
              { i * 0.25, (i + 1) * 0.25, j * 0.25, (j + 1) * 0.25, k * 0.25, (k + 1) * 0.25 });
          }
        }
      }
    }
    Camera cam = LookAt({ 2.1, -1.3, 1.9 }, { 0.5, 0.5, 0.5 });
    RenderSettings s;
    SetCamera(cam, 50, 50, s);
    s.EarlyRayTerminationThreshold = 1.0;
    std::vector<float> img;
    RenderStats st;
    Render(pm, tf, s, img, st);
    const double err =
      BeerLambertError(s, img, a, unit, OpacityConvention::Exponential, boxes, false);
    Check(err < 1e-5 && st.LostRays == 0,
      Fmt("checkerboard with omitted cubes: max error %.3g, entries/hit ray %.2f, boundary %g",
        err,
        double(st.Entries) / std::max<double>(1, st.RaysHit),
        double(pm.GetNumberOfBoundaryFaces())));
  }
  {
    // Non-conforming join: 2^3 and 3^3 subdivisions meet at z = 1 with unmatched faces.
    const int n1[3] = { 2, 2, 2 }, n2[3] = { 3, 3, 3 };
    const double o1[3] = { 0, 0, 0 }, o2[3] = { 0, 0, 1 };
    Mesh m = MakeKuhnBox(n1, o1, 0.5, one);
    m.Append(MakeKuhnBox(n2, o2, 1.0 / 3.0, one));
    PreparedMesh pm;
    Prepare(pm, m);
    Camera cam = LookAt({ 0.4, 0.7, 6.0 }, { 0.5, 0.5, 0.0 }, 12);
    RenderSettings s;
    SetCamera(cam, 40, 40, s);
    s.EarlyRayTerminationThreshold = 1.0;
    std::vector<float> img;
    RenderStats st;
    Render(pm, tf, s, img, st);
    const std::vector<std::array<double, 6>> box = { { 0, 1, 0, 1, 0, 2 } };
    const double err =
      BeerLambertError(s, img, a, unit, OpacityConvention::Exponential, box, false);
    Check(err < 1e-5 && st.LostRays == 0,
      Fmt("non-conforming join (boundary + re-entry): max error %.3g, entries/hit ray %.2f",
        err,
        double(st.Entries) / std::max<double>(1, st.RaysHit)));
  }
  {
    // Camera inside the mesh, and exactly on a vertex.
    const int n[3] = { 4, 4, 4 };
    const double org[3] = { 0, 0, 0 };
    Mesh m = MakeKuhnBox(n, org, 0.25, one);
    PreparedMesh pm;
    Prepare(pm, m);
    const std::vector<std::array<double, 6>> box = { { 0, 1, 0, 1, 0, 1 } };
    for (int onVertex = 0; onVertex < 2; ++onVertex)
    {
      Camera cam;
      const double eye[3] = { 0.43, 0.61, 0.37 }, vtx[3] = { 0.5, 0.5, 0.5 };
      std::copy(onVertex ? vtx : eye, (onVertex ? vtx : eye) + 3, cam.Eye);
      cam.Focal[0] = 2.0;
      cam.Focal[1] = 1.5;
      cam.Focal[2] = -1.0;
      cam.ViewAngle = 100;
      cam.Near = onVertex ? 1e-9 : 0.01;
      RenderSettings s;
      SetCamera(cam, 32, 32, s);
      s.EarlyRayTerminationThreshold = 1.0;
      std::vector<float> img;
      RenderStats st;
      Render(pm, tf, s, img, st);
      const double err =
        BeerLambertError(s, img, a, unit, OpacityConvention::Exponential, box, false);
      Check(err < 1e-5 && st.LostRays == 0 && st.RaysHit == st.Rays,
        Fmt(onVertex ? "camera on a vertex: max error %.3g, rays hit %g of %g"
                     : "camera inside a cell: max error %.3g, rays hit %g of %g",
          err,
          double(st.RaysHit),
          double(st.Rays)));
    }
  }
}

/// Renders with and without @a region (built here for @a tf and @a s); returns the largest
/// difference and fills the statistics of both.
double SkipDifference(const PreparedMesh& pm,
  const TransferFunction& tf,
  RenderSettings s,
  ActiveRegion& region,
  RenderStats& full,
  RenderStats& skipped)
{
  std::string err;
  if (!region.Build(pm, tf, s, err))
  {
    std::printf("       region error: %s\n", err.c_str());
    return 1e9;
  }
  std::vector<float> a, b;
  s.Skip = nullptr;
  Render(pm, tf, s, a, full);
  s.Skip = &region;
  Render(pm, tf, s, b, skipped);
  return AllFinite(a) && AllFinite(b) ? MaxDifference(a, b) : 1e9;
}

void TestBoxEntryWalk()
{
  std::printf("== box entry: the walk over the boundary from the previous entry (paper 2.2)\n");
  // From a random start triangle, WalkTo must reach the triangle that a random ray enters, on a
  // 5x4x3 Kuhn box (every boundary triangle on one of the six faces); whatever it returns must
  // pass the hit test. Starts next to the target must always succeed, far starts nearly always
  // within the 64 steps allowed here (it fails over to the hierarchy otherwise).
  const int n[3] = { 5, 4, 3 };
  const double org[3] = { 0.1, -0.2, 0.3 };
  Mesh m = MakeKuhnBox(n, org, 0.25, [](double x, double, double) { return x; });
  PreparedMesh pm;
  Prepare(pm, m);
  const PreparedMesh::Impl& in = *pm.GetImpl();
  const BoundaryBVH& bvh = in.Boundary;
  const double* planes = in.Cells.front().Plane;
  std::uint32_t seed = 7;
  auto rnd = [&seed]()
  {
    seed = seed * 1664525u + 1013904223u;
    return (seed >> 8) / 16777216.0;
  };
  const std::int32_t nt = static_cast<std::int32_t>(bvh.GetNumberOfTriangles());
  int tried = 0, found = 0, wrong = 0, nearFailed = 0;
  for (int r = 0; r < 400; ++r)
  {
    // A ray from outside through a random point of the box (local frame of the mesh).
    double target[3], o[3], d[3];
    for (int k = 0; k < 3; ++k)
    {
      const double lo = in.Bounds[2 * k] - in.Origin[k], hi = in.Bounds[2 * k + 1] - in.Origin[k];
      target[k] = lo + (0.05 + 0.9 * rnd()) * (hi - lo);
      d[k] = rnd() - 0.5;
    }
    const double dl = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
    for (int k = 0; k < 3; ++k)
    {
      d[k] /= dl;
      o[k] = target[k] - 4.0 * d[k];
    }
    BoundaryRay br;
    br.Set(o, d);
    double tRef;
    bool enters;
    const std::int32_t want =
      bvh.Next(br, 0.0, 10.0, nullptr, 0, false, planes, tRef, enters);
    if (want < 0)
    {
      continue;
    }
    const double p[3] = { o[0] + tRef * d[0], o[1] + tRef * d[1], o[2] + tRef * d[2] };
    const double tol = 1e-9;
    for (int near = 0; near < 2; ++near)
    {
      std::int32_t start = static_cast<std::int32_t>(rnd() * nt) % nt;
      if (near)
      {
        // a triangle sharing a vertex with the target
        const BoundaryTriangle& w = bvh.GetTriangle(want);
        for (std::int32_t c = 0; c < nt; ++c)
        {
          const BoundaryTriangle& q = bvh.GetTriangle(c);
          bool shares = false;
          for (int a = 0; a < 3; ++a)
            for (int b = 0; b < 3; ++b)
              shares = shares || q.Ids[a] == w.Ids[b];
          if (shares && c != want)
          {
            start = c;
            break;
          }
        }
      }
      ++tried;
      double t;
      bool e;
      const std::int32_t got =
        bvh.WalkTo(br, start, p, tRef - tol, tRef + tol, planes, 64, t, e);
      if (got < 0)
      {
        nearFailed += near;
        continue;
      }
      ++found;
      double t2;
      bool e2;
      wrong += (bvh.Hit(br, got, tRef - tol, tRef + tol, false, planes, t2, e2) && e2) ? 0 : 1;
    }
  }
  Check(tried > 600 && wrong == 0 && nearFailed == 0 && found >= tried * 95 / 100,
    Fmt("walks reached the entry triangle in %g of %g tries (%g wrong, %g failures from a "
        "neighbouring start)",
      double(found),
      double(tried),
      double(wrong),
      double(nearFailed)));
}

void TestEmptySpaceSkipping()
{
  std::printf("== empty-space skipping: same image, fewer cell steps\n");
  // A radial field with a hollow: opacity only between two shells, so the visible region is
  // non-convex (a thick spherical shell) and rays leave and re-enter it.
  const int n[3] = { 12, 12, 12 };
  const double org[3] = { 0.0, 0.0, 0.0 };
  auto radial = [](double x, double y, double z)
  {
    return std::sqrt((x - 0.5) * (x - 0.5) + (y - 0.45) * (y - 0.45) + (z - 0.55) * (z - 0.55)) +
      0.05 * std::sin(6.0 * x);
  };
  Mesh m = MakeKuhnBox(n, org, 1.0 / 12, radial);
  PreparedMesh pm;
  Prepare(pm, m, true, true);
  TransferFunction tf;
  tf.OpacityX = { 0.0, 0.2, 0.25, 0.35, 0.4, 1.0 };
  tf.OpacityY = { 0.0f, 0.0f, 0.7f, 0.3f, 0.0f, 0.0f };
  tf.ColorX = { 0.0, 0.3, 1.0 };
  tf.ColorRGB = { 0, 0, 1, 1, 1, 0, 1, 0, 0 };
  tf.UnitDistance = 0.05;
  struct Case
  {
    const char* Name;
    Camera Cam;
  };
  Camera inside = LookAt({ 0.5, 0.45, 0.55 }, { 2.0, 1.0, 0.0 }, 90);
  inside.Near = 0.01;
  Camera inShell = LookAt({ 0.5, 0.45, 0.85 }, { 0.5, 3.0, 0.85 }, 90);
  inShell.Up[1] = 0.0;
  inShell.Up[2] = 1.0;
  inShell.Near = 0.01;
  const Case cases[] = { { "oblique", LookAt({ 2.2, -1.4, 1.8 }, { 0.5, 0.5, 0.5 }) },
    { "camera in the invisible core", inside },
    { "camera in the visible shell", inShell } };
  for (const Case& c : cases)
  {
    RenderSettings s;
    SetCamera(c.Cam, 48, 40, s);
    for (int variant = 0; variant < 5; ++variant)
    {
      s.Integration = variant == 1 ? IntegrationMode::Trapezoid : IntegrationMode::StiffAware;
      s.EarlyRayTerminationThreshold = variant == 2 ? 1.0 : 0.99;
      s.Shade.Enabled = variant == 3;
      s.Blend = variant == 4 ? BlendMode::IsoSurface : BlendMode::Composite;
      s.IsoValues = { 0.3 };
      static const char* names[] = { "stiff", "trapezoid", "stiff ERT off", "shaded",
        "iso 0.3" };
      ActiveRegion region;
      RenderStats full, skipped;
      const double diff = SkipDifference(pm, tf, s, region, full, skipped);
      Check(diff <= 1e-6 && skipped.SkippedEmptySpace && skipped.LostRays == 0 &&
          skipped.CellSteps < full.CellSteps &&
          region.GetNumberOfVisibleTets() < pm.GetNumberOfTets(),
        std::string(c.Name) + ", " + names[variant] +
          Fmt(": max difference %.2g, cell steps %g -> %g, visible tets %g",
            diff,
            double(full.CellSteps),
            double(skipped.CellSteps),
            double(region.GetNumberOfVisibleTets())));
    }
  }

  // Lattice-aligned rays through the vertices and edges of a region boundary that lies on
  // lattice planes: x + 2y + 3z = 18 with opacity zero below 18.
  {
    const int n6[3] = { 6, 6, 6 };
    Mesh lin =
      MakeKuhnBox(n6, org, 1.0, [](double x, double y, double z) { return x + 2 * y + 3 * z; });
    PreparedMesh pl;
    Prepare(pl, lin);
    TransferFunction ramp;
    ramp.OpacityX = { 0.0, 18.0, 36.0 };
    ramp.OpacityY = { 0.0f, 0.0f, 0.5f };
    ramp.UnitDistance = 2.0;
    const double s2 = std::sqrt(2.0), s3 = std::sqrt(3.0), s6 = std::sqrt(6.0);
    const double views[][8] = { { 0, 0, -1, 0, 1, 0, 1.0, 1.0 },
      { -1 / s2, -1 / s2, 0, 0, 0, 1, 1 / s2, 0.5 },
      { -1 / s3, -1 / s3, -1 / s3, 0, 0, 1, 1 / s2, 1 / s6 },
      { 1 / s3, -1 / s3, 1 / s3, 0, 0, 1, 1 / s2, 1 / s6 } };
    const double focal[3] = { 3.0, 3.0, 3.0 };
    double worst = 0.0;
    std::int64_t lost = 0, fullSteps = 0, skipSteps = 0;
    for (const auto& v : views)
    {
      RenderSettings s;
      LatticeCamera(v, v + 3, v[6], v[7], 31, 29, focal, s);
      s.EarlyRayTerminationThreshold = 1.0;
      ActiveRegion region;
      RenderStats full, skipped;
      worst = std::max(worst, SkipDifference(pl, ramp, s, region, full, skipped));
      lost += skipped.LostRays + skipped.RecoveredRays;
      fullSteps += full.CellSteps;
      skipSteps += skipped.CellSteps;
    }
    Check(worst <= 1e-6 && lost == 0 && skipSteps < fullSteps,
      Fmt("lattice rays on a region boundary along lattice planes: max difference %.2g, lost or "
          "recovered %g, cell steps %g -> %g",
        worst,
        double(lost),
        double(fullSteps),
        double(skipSteps)));
  }

  // Gaps of invisible cells along the ray: a narrow one (one cube layer, a few cells) is walked
  // through without a boundary query, a wide one (24 layers, far more cells than the walk's
  // budget) is jumped over through the hierarchy. Both give the image without skipping.
  {
    const int nx[3] = { 40, 4, 4 };
    Mesh bar = MakeKuhnBox(nx, org, 1.0 / 40, [](double x, double, double) { return x; });
    PreparedMesh pb;
    Prepare(pb, bar);
    TransferFunction gaps;
    gaps.OpacityX = { 0.0, 0.09, 0.095, 0.13, 0.135, 0.19, 0.195, 0.805, 0.81, 1.0 };
    gaps.OpacityY = { 0.3f, 0.3f, 0.0f, 0.0f, 0.3f, 0.3f, 0.0f, 0.0f, 0.3f, 0.3f };
    gaps.UnitDistance = 0.5;
    RenderSettings s;
    Camera along = LookAt({ -1.0, 0.051, 0.049 }, { 0.5, 0.05, 0.05 }, 2.5);
    along.Up[1] = 0.0;
    along.Up[2] = 1.0;
    SetCamera(along, 24, 20, s);
    s.EarlyRayTerminationThreshold = 1.0;
    ActiveRegion region;
    RenderStats full, skipped;
    const double diff = SkipDifference(pb, gaps, s, region, full, skipped);
    // Each ray meets three visible slabs: entered once from outside, the narrow gap walked
    // through, the wide one re-entered through the hierarchy: two entries per ray.
    Check(diff <= 1e-12 && skipped.RaysHit > 0 && skipped.RaysHit == full.RaysHit &&
        skipped.Entries == 2 * skipped.RaysHit && skipped.LostRays == 0 &&
        skipped.CellSteps < full.CellSteps,
      Fmt("narrow and wide invisible gaps: max difference %.2g, entries %g for %g rays hit "
          "(2 per ray expected), cell steps without skipping %g",
        diff,
        double(skipped.Entries),
        double(skipped.RaysHit),
        double(full.CellSteps)) +
        Fmt(", with %g", double(skipped.CellSteps)));
  }

  // Threads: the skipping image does not depend on the thread count.
  {
    RenderSettings s;
    SetCamera(LookAt({ 2.2, -1.4, 1.8 }, { 0.5, 0.5, 0.5 }), 67, 53, s);
    ActiveRegion region;
    std::string err;
    region.Build(pm, tf, s, err);
    s.Skip = &region;
    std::vector<float> ref, img;
    RenderStats st0, st;
    Render(pm, tf, s, ref, st0);
    bool same = st0.SkippedEmptySpace;
    for (int threads : { 1, 2, 3 })
    {
      s.For = ThreadFor(threads);
      Render(pm, tf, s, img, st);
      same = same && std::memcmp(ref.data(), img.data(), ref.size() * sizeof(float)) == 0 &&
        st.CellSteps == st0.CellSteps && st.Entries == st0.Entries;
    }
    Check(same, "skipping: serial and 1/2/3 threads bit-identical");
  }

  // What the region is built for: a changed opacity function or blend mode is not skipped with
  // a stale region; colour changes keep it; maximum intensity, an all-visible transfer function
  // and meshes with flat cells give an inactive region; an all-invisible one draws nothing.
  {
    RenderSettings s;
    SetCamera(LookAt({ 2.2, -1.4, 1.8 }, { 0.5, 0.5, 0.5 }), 32, 32, s);
    ActiveRegion region;
    std::string err;
    region.Build(pm, tf, s, err);
    s.Skip = &region;
    TransferFunction recolored = tf;
    recolored.ColorRGB[0] = 0.5f;
    TransferFunction reshaped = tf;
    reshaped.OpacityY[1] = 0.2f;
    std::vector<float> img, plain;
    RenderStats st, st2;
    Render(pm, recolored, s, img, st);
    const bool keepsColour = st.SkippedEmptySpace;
    Render(pm, reshaped, s, img, st);
    RenderSettings noSkip = s;
    noSkip.Skip = nullptr;
    Render(pm, reshaped, noSkip, plain, st2);
    const bool staleIgnored = !st.SkippedEmptySpace && MaxDifference(img, plain) == 0.0;
    RenderSettings mip = s;
    mip.Blend = BlendMode::MaximumIntensity;
    Render(pm, tf, mip, img, st);
    const bool otherBlend = !st.SkippedEmptySpace;
    ActiveRegion mipRegion, allVisible, allInvisible, flat;
    mipRegion.Build(pm, tf, mip, err);
    allVisible.Build(pm, ConstantTF(0.3, 1.0, OpacityConvention::Exponential), s, err);
    allInvisible.Build(pm, ConstantTF(0.0, 1.0, OpacityConvention::Exponential), s, err);
    RenderSettings dark = s;
    dark.Skip = &allInvisible;
    Render(pm, ConstantTF(0.0, 1.0, OpacityConvention::Exponential), dark, img, st);
    double amax = 0.0;
    for (float v : img)
    {
      amax = std::max(amax, double(v));
    }
    const bool darkOk = allInvisible.IsActive() && allInvisible.GetNumberOfVisibleTets() == 0 &&
      st.SkippedEmptySpace && amax == 0.0 && st.CellSteps == 0;
    Mesh withFlat = m;
    for (int k = 0; k < 3; ++k)
    {
      withFlat.Points[3 * withFlat.Tets[0] + k] = withFlat.Points[3 * withFlat.Tets[1] + k];
    }
    PreparedMesh pf;
    Prepare(pf, withFlat);
    flat.Build(pf, tf, s, err);
    Check(keepsColour && staleIgnored && otherBlend && !mipRegion.IsActive() &&
        !allVisible.IsActive() && darkOk && pf.GetNumberOfDegenerateTets() > 0 && !flat.IsActive(),
      "region used only for its mesh, opacity and blend mode; inactive for MIP, all-visible "
      "and flat-cell meshes; all-invisible draws nothing");
    TransferFunction bad = tf;
    bad.OpacityY.clear();
    const bool rejected = !region.Build(pm, bad, s, err) && !region.IsActive();
    Check(rejected, "region: bad transfer function rejected: " + err);
  }
}

void TestExtremeCoordinates()
{
  std::printf("== translated by 1e6, scaled by 1e-6 and 1e6\n");
  const int n[3] = { 6, 6, 6 };
  TransferFunction tf;
  tf.OpacityX = { 0.2, 0.5, 0.8 };
  tf.OpacityY = { 0.0f, 0.7f, 0.1f };
  tf.ColorX = { 0.2, 0.8 };
  tf.ColorRGB = { 0, 0.3f, 1, 1, 0.6f, 0 };
  std::vector<float> base;
  struct Variant
  {
    const char* Name;
    double Scale, Shift;
  };
  const Variant variants[] = { { "base", 1.0, 0.0 },
    { "translated 1e6", 1.0, 1e6 },
    { "scaled 1e-6", 1e-6, 0.0 },
    { "scaled 1e6", 1e6, 0.0 },
    { "scaled 1e-6, translated 1e6*scale", 1e-6, 1.0 } };
  for (const Variant& v : variants)
  {
    const double org[3] = { v.Shift, v.Shift, v.Shift };
    Mesh m = MakeKuhnBox(n,
      org,
      v.Scale / 6.0,
      [&](double x, double y, double z) {
        return SmoothField(
          (x - v.Shift) / v.Scale, (y - v.Shift) / v.Scale, (z - v.Shift) / v.Scale);
      });
    PreparedMesh pm;
    Prepare(pm, m);
    Camera cam;
    const double eye[3] = { 2.3, 1.8, -1.7 };
    for (int k = 0; k < 3; ++k)
    {
      cam.Eye[k] = eye[k] * v.Scale + v.Shift;
      cam.Focal[k] = 0.5 * v.Scale + v.Shift;
    }
    cam.Near = 0.5 * v.Scale;
    cam.Far = 10.0 * v.Scale;
    RenderSettings s;
    SetCamera(cam, 48, 48, s);
    tf.UnitDistance = 0.1 * v.Scale;
    std::vector<float> img;
    RenderStats st;
    Render(pm, tf, s, img, st);
    if (v.Scale == 1.0 && v.Shift == 0.0)
    {
      base = img;
      Check(st.RaysHit > 0 && AllFinite(img),
        Fmt("base image: %g rays hit, %g cell steps", double(st.RaysHit), double(st.CellSteps)));
      continue;
    }
    const double diff = MaxDifference(base, img);
    Check(diff <= 1e-5 && st.LostRays == 0,
      std::string(v.Name) +
        Fmt(": max difference to base %.3g (<=1e-5), lost %g", diff, double(st.LostRays)));
  }
}

void TestStiff()
{
  std::printf("== StiffAware and Trapezoid against the Reference, unshaded and shaded\n");
  const int n[3] = { 8, 8, 8 };
  const double org[3] = { 0, 0, 0 };
  Mesh m = MakeKuhnBox(n, org, 0.125, SmoothField);
  PreparedMesh pm;
  Prepare(pm, m, true, true);
  Camera cam = LookAt({ 2.0, -1.2, 2.4 }, { 0.5, 0.5, 0.5 });
  RenderSettings s;
  SetCamera(cam, 64, 64, s);
  s.EarlyRayTerminationThreshold = 1.0;
  struct Case
  {
    const char* Name;
    TransferFunction TF;
    bool TrapezoidMustFail;
  };
  std::vector<Case> cases;
  {
    TransferFunction tf;
    tf.OpacityX = { 0.0, 0.3, 0.7, 1.0 };
    tf.OpacityY = { 0.0f, 0.1f, 0.6f, 0.2f };
    tf.ColorX = { 0.0, 0.5, 1.0 };
    tf.ColorRGB = { 0, 0, 1, 0, 1, 0, 1, 0, 0 };
    tf.UnitDistance = 0.1;
    cases.push_back({ "smooth TF", tf, false });
  }
  {
    TransferFunction tf;
    tf.OpacityX = { 0.0, 0.49, 0.5, 0.51, 1.0 };
    tf.OpacityY = { 0.0f, 0.0f, 0.9f, 0.0f, 0.0f };
    tf.ColorX = { 0.0, 0.49, 0.5, 0.51, 1.0 };
    tf.ColorRGB = { 0, 0, 1, 0, 0, 1, 1, 0.2f, 0, 0, 0, 1, 0, 0, 1 };
    tf.UnitDistance = 0.02;
    cases.push_back({ "spiky TF (spike 0.02 wide)", tf, true });
  }
  {
    TransferFunction tf;
    tf.OpacityX = { 0.0, 0.45, 0.55, 1.0 };
    tf.OpacityY = { 0.0f, 0.0f, 0.8f, 0.8f };
    tf.ColorX = { 0.0, 0.5, 1.0 };
    tf.ColorRGB = { 0, 0, 1, 0, 1, 0, 1, 0, 0 };
    tf.UnitDistance = 0.125e-4; // 1e-4 of a cell: nearly opaque cells
    cases.push_back({ "opaque cells (unit 1e-4 of a cell)", tf, false });
  }
  // Shaded: the stiff-aware fast path lights both face colours at the segment's midpoint,
  // the reference every sub-step at its own.
  for (const bool shaded : { false, true })
  for (OpacityConvention conv : { OpacityConvention::Exponential, OpacityConvention::Linear })
  {
    s.Shade.Enabled = shaded;
    for (Case& c : cases)
    {
      c.TF.Convention = conv;
      std::vector<float> ref, stiff, trap;
      RenderStats st;
      s.Integration = IntegrationMode::Reference;
      Render(pm, c.TF, s, ref, st);
      s.Integration = IntegrationMode::StiffAware;
      Render(pm, c.TF, s, stiff, st);
      const double tStiff = st.Seconds;
      s.Integration = IntegrationMode::Trapezoid;
      Render(pm, c.TF, s, trap, st);
      const double eStiff = RmsDifference(ref, stiff), eTrap = RmsDifference(ref, trap);
      const bool ok = eStiff <= 1.0 / 255.0 && AllFinite(stiff) && AllFinite(ref) &&
        (!c.TrapezoidMustFail || eTrap > 3.0 * eStiff);
      Check(ok,
        std::string(shaded ? "shaded " : "") +
          (conv == OpacityConvention::Exponential ? "exponential " : "linear ") + c.Name +
          Fmt(": RMS vs reference stiff %.2f/255, trapezoid %.2f/255, max stiff %.2f/255 (%.3f s)",
            255 * eStiff,
            255 * eTrap,
            255 * MaxDifference(ref, stiff),
            tStiff));
    }
  }
}

void TestMaximumIntensity()
{
  std::printf("== maximum intensity projection\n");
  const int n[3] = { 5, 5, 5 };
  const double org[3] = { 0, 0, 0 };
  Mesh m = MakeKuhnBox(n, org, 0.2, [](double x, double y, double z) { return x + 2 * y + 3 * z; });
  PreparedMesh pm;
  Prepare(pm, m);
  TransferFunction tf;
  tf.OpacityX = { 0.0, 6.0 };
  tf.OpacityY = { 0.0f, 1.0f };
  tf.ColorX = { 0.0, 6.0 };
  tf.ColorRGB = { 0, 0, 1, 1, 0, 0 };
  Camera cam = LookAt({ 2.5, -1.5, 1.0 }, { 0.5, 0.5, 0.5 });
  RenderSettings s;
  SetCamera(cam, 48, 48, s);
  s.Blend = BlendMode::MaximumIntensity;
  std::vector<float> img;
  RenderStats st;
  Render(pm, tf, s, img, st);
  double err = 0.0;
  int hits = 0;
  for (int j = 0; j < s.Height; ++j)
  {
    for (int i = 0; i < s.Width; ++i)
    {
      double o[3], d[3], len, tin = 0.0;
      PixelRay(s, i, j, o, d, len);
      const double lo[3] = { 0, 0, 0 }, hi[3] = { 1, 1, 1 };
      const double L = ClipLength(o, d, len, lo, hi, &tin);
      double a = 0.0, c[3] = { 0, 0, 0 };
      if (L > 0)
      {
        auto f = [&](double t)
        { return (o[0] + t * d[0]) + 2 * (o[1] + t * d[1]) + 3 * (o[2] + t * d[2]); };
        const double fm = std::max(f(tin), f(tin + L));
        a = fm / 6.0;
        c[0] = a * a;
        c[2] = (1.0 - a) * a;
        ++hits;
      }
      const float* px = img.data() + 4 * (j * s.Width + i);
      err =
        std::max({ err, std::fabs(px[3] - a), std::fabs(px[0] - c[0]), std::fabs(px[2] - c[2]) });
    }
  }
  Check(err <= 1e-5 && hits > 0,
    Fmt("MIP exact on a linear field: max error %.3g over %g rays", err, double(hits)));
}

void TestIsoSphere()
{
  std::printf("== iso-surface of a sampled distance field (sphere)\n");
  const int n[3] = { 16, 16, 16 };
  const double org[3] = { -1, -1, -1 }, h = 0.125, r = 0.6;
  const double ctr[3] = { 0.03, -0.02, 0.01 };
  Mesh m = MakeKuhnBox(n,
    org,
    h,
    [&](double x, double y, double z)
    {
      return std::sqrt(
        (x - ctr[0]) * (x - ctr[0]) + (y - ctr[1]) * (y - ctr[1]) + (z - ctr[2]) * (z - ctr[2]));
    });
  TransferFunction tf;
  tf.OpacityX = { 0.0, 2.0 };
  tf.OpacityY = { 1.0f, 1.0f };
  tf.ColorX = { 0.0, 2.0 };
  tf.ColorRGB = { 1, 1, 1, 1, 1, 1 };
  double angles[2][2];
  for (int smooth = 1; smooth >= 0; --smooth)
  {
    PreparedMesh pm;
    Prepare(pm, m, true, smooth == 1);
    Camera cam;
    cam.Parallel = true;
    cam.Eye[2] = 5.0;
    cam.ParallelScale = 0.8;
    cam.Near = 1.0;
    cam.Far = 10.0;
    RenderSettings s;
    SetCamera(cam, 64, 64, s);
    s.Blend = BlendMode::IsoSurface;
    s.IsoValues = { r };
    s.IsoOpacities = { 1.0 };
    s.Shade.Ambient = 0.0;
    s.Shade.Diffuse = 1.0;
    s.Shade.Specular = 0.0;
    const double dirs[5][3] = { { 1, 0, 0 }, { -1, 0, 0 }, { 0, 1, 0 }, { 0, -1, 0 }, { 0, 0, 1 } };
    std::vector<float> imgs[5];
    std::vector<float> depth(64 * 64);
    RenderStats st;
    for (int l = 0; l < 5; ++l)
    {
      Light light;
      std::copy(dirs[l], dirs[l] + 3, light.Direction);
      s.Shade.Lights = { light };
      s.FirstHitDistance = depth.data();
      Render(pm, tf, s, imgs[l], st);
    }
    double posMax = 0.0, posSum = 0.0, angMax = 0.0, angSum = 0.0;
    int hits = 0;
    for (int j = 0; j < 64; ++j)
    {
      for (int i = 0; i < 64; ++i)
      {
        const std::size_t p = j * 64 + i;
        if (!std::isfinite(depth[p]))
        {
          continue;
        }
        double o[3], d[3], len;
        PixelRay(s, i, j, o, d, len);
        double q[3], nt[3];
        for (int k = 0; k < 3; ++k)
        {
          q[k] = o[k] + depth[p] * d[k] - ctr[k];
        }
        const double rad = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]);
        for (int k = 0; k < 3; ++k)
        {
          nt[k] = q[k] / rad;
        }
        // Diffuse-only renders under +-x, +-y and +z lights give the shading normal.
        double nn[3] = {
          imgs[0][4 * p] - imgs[1][4 * p], imgs[2][4 * p] - imgs[3][4 * p], imgs[4][4 * p]
        };
        const double nl = std::sqrt(nn[0] * nn[0] + nn[1] * nn[1] + nn[2] * nn[2]);
        const double cosang = (nn[0] * nt[0] + nn[1] * nt[1] + nn[2] * nt[2]) / nl;
        // Skip the silhouette, where the true normal is perpendicular to the view and the
        // two-sided flip makes the comparison meaningless.
        if (nt[2] < 0.3)
        {
          continue;
        }
        const double ang =
          std::acos(std::min(1.0, std::max(-1.0, cosang))) * 180.0 / 3.14159265358979;
        const double pe = std::fabs(rad - r) / h;
        posMax = std::max(posMax, pe);
        posSum += pe;
        angMax = std::max(angMax, ang);
        angSum += ang;
        ++hits;
      }
    }
    angles[smooth][0] = angSum / std::max(1, hits);
    angles[smooth][1] = angMax;
    Check(hits > 1000 && posMax < 0.1 && st.LostRays == 0,
      std::string(smooth ? "smooth" : "flat") +
        Fmt(" gradients: %g hits, position error mean %.4f max %.4f cells; normal error mean "
            "%.2f deg",
          double(hits),
          posSum / std::max(1, hits),
          posMax,
          angles[smooth][0]) +
        Fmt(" max %.2f deg", angMax));
  }
  Check(angles[1][0] < 0.35 * angles[0][0],
    Fmt("smoothed normals closer to the true normal: mean %.2f deg vs flat %.2f deg (max %.2f vs "
        "%.2f)",
      angles[1][0],
      angles[0][0],
      angles[1][1],
      angles[0][1]));
}

void TestIsoAndShadingExtras()
{
  std::printf("== several transparent iso-surfaces, out-of-range values, zero gradients\n");
  const int n[3] = { 6, 6, 6 };
  const double org[3] = { 0, 0, 0 };
  Mesh m = MakeKuhnBox(n, org, 1.0 / 6.0, [](double, double, double z) { return z; });
  PreparedMesh pm;
  Prepare(pm, m, true, true);
  TransferFunction tf = ConstantTF(0.5, 1.0, OpacityConvention::Exponential);
  Camera cam;
  cam.Parallel = true;
  cam.Eye[0] = cam.Focal[0] = 0.5;
  cam.Eye[1] = cam.Focal[1] = 0.5;
  cam.Eye[2] = 5.0;
  cam.Focal[2] = 0.0;
  cam.ParallelScale = 0.4;
  RenderSettings s;
  SetCamera(cam, 8, 8, s);
  s.Blend = BlendMode::IsoSurface;
  s.IsoValues = { 0.25, 0.5, 0.75 };
  s.IsoOpacities = { 0.5, 0.5, 0.5 };
  s.Shade.Ambient = 0.0;
  s.Shade.Diffuse = 1.0;
  s.Shade.Specular = 0.0;
  std::vector<float> img;
  RenderStats st;
  Render(pm, tf, s, img, st);
  // Three surfaces of opacity 0.5 facing the headlight: alpha 1 - 0.5^3, colour c * alpha.
  double err = std::fabs(img[3] - 0.875) + std::fabs(img[0] - 0.875) + std::fabs(img[1] - 0.4375);
  Check(err < 1e-5,
    Fmt("three iso-surfaces of opacity 0.5: alpha %.6f (0.875), red %.6f", img[3], img[0]));
  s.IsoValues = { 5.0, -3.0 };
  s.IsoOpacities = {};
  Render(pm, tf, s, img, st);
  double amax = 0;
  for (std::size_t p = 0; p < img.size(); p += 4)
  {
    amax = std::max(amax, double(img[p + 3]));
  }
  Check(amax == 0.0 && AllFinite(img), "iso values outside the data range draw nothing");
  // Zero gradient everywhere with shading on: no NaN.
  Mesh flat = MakeKuhnBox(n, org, 1.0 / 6.0, [](double, double, double) { return 0.5; });
  PreparedMesh pf;
  Prepare(pf, flat, true, true);
  s.Blend = BlendMode::Composite;
  s.Shade.Enabled = true;
  Render(pf, tf, s, img, st);
  Check(AllFinite(img) && img[3] > 0.0f,
    Fmt("shaded DVR of a constant field (zero gradients): finite, alpha %.4f", img[3]));
}

void TestDegenerate()
{
  std::printf("== degenerate cells, inverted cells, NaN scalars, bad input\n");
  const int n[3] = { 6, 6, 6 };
  const double org[3] = { 0, 0, 0 };
  TransferFunction tf = ConstantTF(0.2, 0.5, OpacityConvention::Exponential);
  const double s2 = std::sqrt(2.0), s3 = std::sqrt(3.0), s6 = std::sqrt(6.0);
  for (double gap : { 0.0, 1e-12 })
  {
    // Layer k = 3 collapsed onto k = 2 (zero-volume cells, or slivers of relative volume 1e-12),
    // seen along the axis and the diagonal through the lattice.
    Mesh m = MakeKuhnBox(n, org, 1.0, [](double, double, double) { return 0.5; });
    for (std::size_t p = 0; p < m.Points.size(); p += 3)
    {
      if (m.Points[p + 2] == 3.0)
      {
        m.Points[p + 2] = 2.0 + gap;
      }
      else if (m.Points[p + 2] > 3.0)
      {
        m.Points[p + 2] -= 1.0;
      }
    }
    PreparedMesh pm;
    Prepare(pm, m);
    const std::vector<std::array<double, 6>> box = { { 0, 6, 0, 6, 0, 5 } };
    const double dirs[2][3] = { { 0, 0, -1 }, { -1 / s3, -1 / s3, -1 / s3 } };
    const double ups[2][3] = { { 0, 1, 0 }, { 0, 0, 1 } };
    const double du[2] = { 1.0, 1 / s2 }, dv[2] = { 1.0, 1 / s6 };
    const double focal[3] = { 3, 3, 2 };
    for (int v = 0; v < 2; ++v)
    {
      RenderSettings s;
      LatticeCamera(dirs[v], ups[v], du[v], dv[v], 31, 29, focal, s);
      s.EarlyRayTerminationThreshold = 1.0;
      std::vector<float> img;
      RenderStats st;
      Render(pm, tf, s, img, st);
      int checked = 0;
      const double err =
        BeerLambertError(s, img, 0.2, 0.5, OpacityConvention::Exponential, box, true, &checked);
      Check(err < 1e-6 && st.LostRays == 0 && st.StepLimitRays == 0,
        Fmt(gap == 0.0 ? "zero-volume layer (%g degenerate tets), view %g: max error %.3g, "
                         "recovered %g"
                       : "sliver layer (%g degenerate tets), view %g: max error %.3g, recovered %g",
          double(pm.GetNumberOfDegenerateTets()),
          double(v),
          err,
          double(st.RecoveredRays)));
    }
  }
  {
    // Inverted orientation of every other cell: same image.
    Mesh m = MakeKuhnBox(n, org, 1.0 / 6.0, SmoothField);
    PreparedMesh pa, pb;
    Prepare(pa, m);
    Mesh inv = m;
    for (std::size_t t = 0; t < inv.Tets.size(); t += 8)
    {
      std::swap(inv.Tets[t + 1], inv.Tets[t + 2]);
    }
    Prepare(pb, inv);
    Camera cam = LookAt({ 2.0, 1.5, 2.5 }, { 0.5, 0.5, 0.5 });
    RenderSettings s;
    SetCamera(cam, 40, 40, s);
    TransferFunction t2 = ConstantTF(0.2, 0.1, OpacityConvention::Exponential);
    t2.OpacityX = { 0.3, 0.7 };
    t2.OpacityY = { 0.0f, 0.8f };
    std::vector<float> a, b;
    RenderStats st;
    Render(pa, t2, s, a, st);
    Render(pb, t2, s, b, st);
    Check(MaxDifference(a, b) < 1e-6 && st.LostRays == 0,
      Fmt("inverted cells: max difference %.3g", MaxDifference(a, b)));

    // NaN and Inf scalars: those cells are transparent, no NaN pixels.
    Mesh bad = m;
    for (std::size_t p = 0; p < bad.Scalars.size(); p += 7)
    {
      bad.Scalars[p] =
        p % 2 ? std::numeric_limits<double>::quiet_NaN() : std::numeric_limits<double>::infinity();
    }
    PreparedMesh pn;
    const bool built = Prepare(pn, bad, true, true);
    for (BlendMode blend :
      { BlendMode::Composite, BlendMode::MaximumIntensity, BlendMode::IsoSurface })
    {
      s.Blend = blend;
      s.IsoValues = { 0.5 };
      s.Shade.Enabled = true;
      const bool ok = Render(pn, t2, s, a, st);
      Check(built && ok && AllFinite(a),
        Fmt("NaN/Inf scalars, blend %g: finite image in [0,1]", double(int(blend))));
    }
  }
  {
    // A single tetrahedron, seen from everywhere on a sphere of directions.
    Mesh m;
    m.Points = { 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1 };
    m.Tets = { 0, 1, 2, 3 };
    m.Scalars = { 0.5, 0.5, 0.5, 0.5 };
    PreparedMesh pm;
    Check(
      Prepare(pm, m) && pm.GetNumberOfBoundaryFaces() == 4, "single tetrahedron: 4 boundary faces");
    RenderSettings s;
    Camera cam;
    cam.Eye[0] = 3;
    cam.Eye[1] = 2;
    cam.Eye[2] = 1;
    cam.Focal[0] = cam.Focal[1] = cam.Focal[2] = 0.25;
    SetCamera(cam, 32, 32, s);
    std::vector<float> img;
    RenderStats st;
    Render(pm, tf, s, img, st);
    Check(st.RaysHit > 0 && st.Entries == st.RaysHit && AllFinite(img),
      Fmt("single tetrahedron: %g rays hit, one entry each", double(st.RaysHit)));
  }
  {
    std::string err;
    PreparedMesh pm;
    Mesh empty;
    {
      const bool r = !pm.Build(empty.Input(), false, false, err);
      Check(r, "empty mesh rejected: " + err);
    }
    Mesh m;
    m.Points = { 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1 };
    m.Tets = { 0, 1, 2, 7 };
    m.Scalars = { 0, 0, 0, 0 };
    {
      const bool r = !pm.Build(m.Input(), false, false, err);
      Check(r, "point id out of range rejected: " + err);
    }
    m.Tets = { 0, 1, 2, 3 };
    m.Points[4] = std::numeric_limits<double>::quiet_NaN();
    {
      const bool r = !pm.Build(m.Input(), false, false, err);
      Check(r, "NaN point rejected: " + err);
    }
    m.Points[4] = 0.0;
    m.Points = { 0, 0, 0, 1, 0, 0, 2, 0, 0, 3, 0, 0 };
    Check(pm.Build(m.Input(), false, false, err) && pm.GetNumberOfDegenerateTets() == 1,
      "flat (collinear) tetrahedron kept as degenerate");
    TransferFunction t1 = ConstantTF(0.5, 1.0, OpacityConvention::Exponential);
    RenderSettings s;
    Camera cam;
    SetCamera(cam, 8, 8, s);
    std::vector<float> img(8 * 8 * 4);
    RenderStats st;
    Check(RenderImage(pm, t1, s, img.data(), st, err) && AllFinite(img),
      "rendering a mesh of one flat tetrahedron: defined (empty) result");
    PreparedMesh unbuilt;
    {
      const bool r = !RenderImage(unbuilt, t1, s, img.data(), st, err);
      Check(r, "unbuilt mesh rejected: " + err);
    }
    m.Points = { 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1 };
    pm.Build(m.Input(), false, false, err);
    RenderSettings bad = s;
    bad.Width = 0;
    {
      const bool r = !RenderImage(pm, t1, bad, img.data(), st, err);
      Check(r, "zero width rejected: " + err);
    }
    bad = s;
    bad.Height = -3;
    {
      const bool r = !RenderImage(pm, t1, bad, img.data(), st, err);
      Check(r, "negative height rejected: " + err);
    }
    bad = s;
    bad.InverseViewProjection[5] = std::numeric_limits<double>::quiet_NaN();
    {
      const bool r = !RenderImage(pm, t1, bad, img.data(), st, err);
      Check(r, "NaN matrix rejected: " + err);
    }
    bad = s;
    std::fill(bad.InverseViewProjection, bad.InverseViewProjection + 16, 0.0);
    Check(RenderImage(pm, t1, bad, img.data(), st, err) && AllFinite(img),
      "singular (zero) matrix: defined empty image");
    TransferFunction t0;
    {
      const bool r = !RenderImage(pm, t0, s, img.data(), st, err);
      Check(r, "empty opacity function rejected: " + err);
    }
    t0 = t1;
    t0.UnitDistance = 0.0;
    {
      const bool r = !RenderImage(pm, t0, s, img.data(), st, err);
      Check(r, "zero unit distance rejected: " + err);
    }
    t0 = t1;
    t0.OpacityX = { 1.0, 0.0 };
    {
      const bool r = !RenderImage(pm, t0, s, img.data(), st, err);
      Check(r, "unsorted nodes rejected: " + err);
    }
    bad = s;
    bad.Blend = BlendMode::IsoSurface;
    bad.IsoValues = { 0.1, 0.2 };
    bad.IsoOpacities = { 1.0 };
    {
      const bool r = !RenderImage(pm, t1, bad, img.data(), st, err);
      Check(r, "iso opacity count mismatch rejected: " + err);
    }
  }
}

} // namespace

/// Cell scalars (TetMeshInput::CellScalars): the image equals that of a mesh whose every cell has
/// its own four vertices carrying its value (piecewise constant as point data, walked through
/// re-entries); shading needs the gradients; iso-surfaces are refused.
void TestCellScalars()
{
  std::printf("== cell scalars (constant per cell)\n");
  const int n[3] = { 4, 4, 4 };
  const double org[3] = { 0.0, 0.0, 0.0 };
  Mesh m = MakeKuhnBox(n, org, 0.25, [](double, double, double) { return 0.0; });
  const std::size_t nt = m.Tets.size() / 4;
  std::vector<double> cells(nt);
  Mesh split;
  for (std::size_t t = 0; t < nt; ++t)
  {
    double c[3] = { 0.0, 0.0, 0.0 };
    for (int v = 0; v < 4; ++v)
    {
      for (int k = 0; k < 3; ++k)
      {
        c[k] += 0.25 * m.Points[3 * m.Tets[4 * t + v] + k];
      }
    }
    cells[t] = 0.1 + 0.6 * c[0] + (c[2] > 0.5 ? 0.25 : 0.0);
    for (int v = 0; v < 4; ++v)
    {
      for (int k = 0; k < 3; ++k)
      {
        split.Points.push_back(m.Points[3 * m.Tets[4 * t + v] + k]);
      }
      split.Tets.push_back(static_cast<std::int64_t>(4 * t + v));
      split.Scalars.push_back(cells[t]);
    }
  }
  TetMeshInput in = m.Input();
  in.Scalars = nullptr;
  in.CellScalars = cells.data();
  PreparedMesh pc, ps, pg;
  std::string err;
  Check(pc.Build(in, false, false, err) && pc.HasCellScalars(), "build with cell scalars");
  Check(Prepare(ps, split), "build the split mesh (point scalars, constant per cell)");
  const TransferFunction tf = RampTF(0.05f, 0.9f, { 0.0f, 0.2f, 1.0f, 1.0f, 0.8f, 0.0f }, 0.3);
  RenderSettings s;
  SetCamera(LookAt({ 2.1, 1.6, 2.9 }, { 0.5, 0.5, 0.5 }, 35.0), 40, 36, s);
  s.EarlyRayTerminationThreshold = 1.0;
  for (int b = 0; b < 4; ++b)
  {
    s.Blend = b == 3 ? BlendMode::MaximumIntensity : BlendMode::Composite;
    s.Integration = b == 1 ? IntegrationMode::StiffAware
      : b == 2             ? IntegrationMode::Reference
                           : IntegrationMode::Trapezoid;
    std::vector<float> a, c;
    RenderStats sa, sc;
    const bool ok = Render(pc, tf, s, c, sc) && Render(ps, tf, s, a, sa);
    const double d = MaxDifference(a, c);
    Check(ok && d <= 2e-6 && sc.LostRays == 0 && AllFinite(c),
      std::string(b == 3 ? "maximum intensity" : ModeName(s.Integration)) +
        Fmt(": cell scalars vs split mesh max difference %.3g (<=2e-6), %g entries vs %g",
          d,
          double(sc.Entries),
          double(sa.Entries)));
  }
  s.Blend = BlendMode::Composite;
  s.Integration = IntegrationMode::StiffAware;
  s.Shade.Enabled = true;
  std::vector<float> img, flat;
  RenderStats st;
  Check(!Render(pc, tf, s, img, st), "shading cell scalars without gradients is refused");
  for (bool smooth : { false, true })
  {
    Check(pg.Build(in, true, smooth, err), "build with cell scalars and gradients");
    RenderSettings u = s;
    u.Shade.Enabled = false;
    const bool ok = Render(pg, tf, s, img, st) && Render(pg, tf, u, flat, st);
    Check(ok && AllFinite(img) && MaxDifference(img, flat) > 0.02,
      std::string(smooth ? "smooth" : "flat") +
        Fmt(" gradients of the vertex means: shaded differs from unshaded by %.3f",
          MaxDifference(img, flat)));
  }
  s.Shade.Enabled = false;
  s.Blend = BlendMode::IsoSurface;
  s.IsoValues = { 0.5 };
  Check(!Render(pc, tf, s, img, st), "iso-surfaces of cell scalars are refused");
}

/// Gradient opacity: a cell's extinction times the factor of its (constant) gradient, exact in
/// every integration mode. Two half-blocks with slopes 0.2 and 0.6 along x (the kink on a mesh
/// plane) have the factors 0.25 and 0.75 of the ramp 0 -> 1 over [0, 0.8]: the opacity of a ray
/// is 1 - (1 - a)^((0.25 L1 + 0.75 L2) / u) (exponential) or 1 - exp(-a (0.25 L1 + 0.75 L2) / u).
void TestGradientOpacity()
{
  std::printf("== gradient opacity\n");
  const int n[3] = { 4, 4, 4 };
  const double org[3] = { 0.0, 0.0, 0.0 };
  Mesh m = MakeKuhnBox(n, org, 0.25,
    [](double x, double, double) { return x < 0.5 ? 0.1 + 0.2 * x : 0.2 + 0.6 * (x - 0.5); });
  PreparedMesh pm;
  Check(Prepare(pm, m), "build 4^3 Kuhn block with two slopes");
  RenderSettings s = BlockView();
  const double a = 0.3, unit = 0.2;
  auto expected = [&](int i, int j, OpacityConvention conv, double g1, double g2)
  {
    double o[3], d[3], len;
    PixelRay(s, i, j, o, d, len);
    const double lo1[3] = { 0, 0, 0 }, hi1[3] = { 0.5, 1, 1 };
    const double lo2[3] = { 0.5, 0, 0 }, hi2[3] = { 1, 1, 1 };
    const double L = g1 * ClipLength(o, d, len, lo1, hi1) + g2 * ClipLength(o, d, len, lo2, hi2);
    return conv == OpacityConvention::Exponential ? 1.0 - std::pow(1.0 - a, L / unit)
                                                  : 1.0 - std::exp(-a * L / unit);
  };
  auto maxError = [&](const std::vector<float>& img, OpacityConvention conv, double g1, double g2)
  {
    double err = 0.0;
    const double c[3] = { 1.0, 0.5, 0.25 };
    for (int j = 0; j < s.Height; ++j)
    {
      for (int i = 0; i < s.Width; ++i)
      {
        const double alpha = expected(i, j, conv, g1, g2);
        const float* px = img.data() + 4 * (j * s.Width + i);
        err = std::max(err, std::fabs(px[3] - alpha));
        for (int k = 0; k < 3; ++k)
        {
          err = std::max(err, std::fabs(px[k] - c[k] * alpha));
        }
      }
    }
    return err;
  };
  for (OpacityConvention conv : { OpacityConvention::Exponential, OpacityConvention::Linear })
  {
    for (IntegrationMode mode :
      { IntegrationMode::Trapezoid, IntegrationMode::StiffAware, IntegrationMode::Reference })
    {
      s.Integration = mode;
      TransferFunction tf = ConstantTF(a, unit, conv);
      tf.GradientOpacityX = { 0.0, 0.8 };
      tf.GradientOpacityY = { 0.0f, 1.0f };
      std::vector<float> img;
      RenderStats st;
      bool ok = Render(pm, tf, s, img, st);
      const double err = ok ? maxError(img, conv, 0.25, 0.75) : 1.0;
      // The scale and the clamp: G = min(4 |grad f|, 0.8) gives 1 on the steep half and on the
      // other (0.8 / 0.8), min(2 |grad f|, 0.8) gives 0.5 and 1.
      tf.GradientOpacityScale = 4.0;
      tf.GradientOpacityMaxMagnitude = 0.8;
      std::vector<float> img2;
      ok = Render(pm, tf, s, img2, st) && ok;
      const double err2 = ok ? maxError(img2, conv, 1.0, 1.0) : 1.0;
      tf.GradientOpacityScale = 2.0;
      std::vector<float> img3;
      ok = Render(pm, tf, s, img3, st) && ok;
      const double err3 = ok ? maxError(img3, conv, 0.5, 1.0) : 1.0;
      Check(ok && err <= 1e-6 && err2 <= 1e-6 && err3 <= 1e-6,
        std::string(conv == OpacityConvention::Exponential ? "exponential " : "linear ") +
          ModeName(mode) +
          Fmt(": factors 0.25/0.75 max error %.3g, clamped 1/1 %.3g, scale 2 (0.5/1) %.3g "
              "(<=1e-6)",
            err, err2, err3));
    }
  }
  // A factor of 1 everywhere, and MaximumIntensity, render the image without gradient opacity
  // bit for bit; a factor of 0 everywhere renders nothing.
  s.Integration = IntegrationMode::StiffAware;
  TransferFunction plain = ConstantTF(a, unit, OpacityConvention::Exponential);
  TransferFunction ones = plain, zeros = plain, ramp = plain;
  ones.GradientOpacityX = { 0.0, 0.1 }; // 1 from 0.1 on: every cell (slopes 0.2, 0.6)
  ones.GradientOpacityY = { 0.0f, 1.0f };
  zeros.GradientOpacityX = { 0.5 };
  zeros.GradientOpacityY = { 0.0f };
  ramp.GradientOpacityX = { 0.0, 0.8 };
  ramp.GradientOpacityY = { 0.0f, 1.0f };
  std::vector<float> i0, i1, i2;
  RenderStats st;
  bool ok = Render(pm, plain, s, i0, st) && Render(pm, ones, s, i1, st) &&
    Render(pm, zeros, s, i2, st);
  double amax = 0.0;
  for (std::size_t p = 3; p < i2.size(); p += 4)
  {
    amax = std::max(amax, double(i2[p]));
  }
  Check(ok && i0 == i1 && amax == 0.0,
    Fmt("factor 1: identical image (%g); factor 0: max alpha %g", double(i0 == i1), amax));
  s.Blend = BlendMode::MaximumIntensity;
  ok = Render(pm, plain, s, i0, st) && Render(pm, ramp, s, i1, st);
  Check(ok && i0 == i1, "maximum intensity ignores gradient opacity");
  s.Blend = BlendMode::Composite;
  // MeshToWorld: gradients are measured in the mesh's coordinates, as VTK's image mappers
  // ignore the vtkVolume's matrix. Doubling every length keeps the factors 0.25 / 0.75 and
  // doubles the depth per ray parameter: the image of the factors 0.5 / 1.5.
  {
    RenderSettings sw = s;
    for (int k : { 0, 4, 8 })
    {
      sw.MeshToWorld[k] = 2.0;
    }
    std::vector<float> iw;
    ok = Render(pm, ramp, sw, iw, st);
    const double err = ok ? maxError(iw, OpacityConvention::Exponential, 0.5, 1.5) : 1.0;
    Check(ok && err <= 1e-6, Fmt("MeshToWorld 2x: max error %.3g (<=1e-6)", err));
  }
  // Without clamping the function is 0 beyond its last node: the steep half (0.6 > 0.4) vanishes.
  {
    TransferFunction open = plain;
    open.GradientOpacityX = { 0.0, 0.4 };
    open.GradientOpacityY = { 1.0f, 1.0f };
    open.ClampGradientOpacity = false;
    std::vector<float> img;
    ok = Render(pm, open, s, img, st);
    const double err = ok ? maxError(img, OpacityConvention::Exponential, 1.0, 0.0) : 1.0;
    Check(ok && err <= 1e-6, Fmt("no clamping beyond the last node: max error %.3g", err));
  }
  // A transfer function with nodes inside the cells' ranges (the stiff-aware pieces and their
  // cached end values) and shading: stiff-aware and trapezoid against the reference.
  {
    PreparedMesh pg;
    Check(Prepare(pg, m, true), "build the two-slope block with gradients");
    TransferFunction nodes = RampTF(0.05f, 0.9f, { 0.2f, 0.3f, 0.9f, 1.0f, 0.8f, 0.1f }, 0.1);
    nodes.OpacityX = { 0.0, 0.15, 0.25, 0.32, 1.0 };
    nodes.OpacityY = { 0.0f, 0.6f, 0.1f, 0.9f, 0.3f };
    nodes.GradientOpacityX = { 0.0, 0.8 };
    nodes.GradientOpacityY = { 0.0f, 1.0f };
    for (bool shaded : { false, true })
    {
      RenderSettings sh = s;
      sh.Shade.Enabled = shaded;
      std::vector<float> ref, stiff, trap, none;
      sh.Integration = IntegrationMode::Reference;
      ok = Render(pg, nodes, sh, ref, st);
      sh.Integration = IntegrationMode::StiffAware;
      ok = Render(pg, nodes, sh, stiff, st) && ok;
      sh.Integration = IntegrationMode::Trapezoid;
      ok = Render(pg, nodes, sh, trap, st) && ok;
      TransferFunction plainNodes = nodes;
      plainNodes.GradientOpacityX.clear();
      plainNodes.GradientOpacityY.clear();
      sh.Integration = IntegrationMode::StiffAware;
      ok = Render(pg, plainNodes, sh, none, st) && ok;
      const double ds = MaxDifference(stiff, ref), dt = RmsDifference(trap, ref);
      const double dn = MaxDifference(none, ref);
      Check(ok && ds <= 2e-4 && dt <= 0.02 && dn > 0.05,
        std::string(shaded ? "shaded" : "unshaded") +
          Fmt(" ramp with nodes: stiff-aware max %.3g (<=2e-4), trapezoid RMS %.3g (<=0.02) "
              "from the reference; without gradient opacity %.3g away",
            ds, dt, dn));
    }
  }
  // Empty-space skipping: cells with factor 0 are invisible (the flat half: 0 below 0.3), the
  // image is the unskipped one, and the region follows the gradient opacity and MeshToWorld.
  {
    TransferFunction cut = plain;
    cut.GradientOpacityX = { 0.3, 0.4 };
    cut.GradientOpacityY = { 0.0f, 1.0f };
    ActiveRegion region;
    RenderStats full, skipped;
    const double diff = SkipDifference(pm, cut, s, region, full, skipped);
    std::vector<float> img;
    s.Skip = &region;
    ok = Render(pm, cut, s, img, st);
    const double err = ok ? maxError(img, OpacityConvention::Exponential, 0.0, 1.0) : 1.0;
    const bool half = 2 * region.GetNumberOfVisibleTets() == pm.GetNumberOfTets();
    TransferFunction scaled = cut;
    scaled.GradientOpacityScale = 2.0;
    const bool stale = !region.Matches(pm, ramp, s) && !region.Matches(pm, scaled, s);
    RenderSettings sw = s;
    sw.MeshToWorld[0] = 2.0; // gradients in the mesh's coordinates: the region still holds
    const bool kept = region.Matches(pm, cut, sw) && region.Matches(pm, cut, s);
    s.Skip = nullptr;
    Check(diff == 0.0 && skipped.SkippedEmptySpace && half && err <= 1e-6 && stale && kept,
      Fmt("skipping factor-0 cells: difference %g, visible half (%g), max error %.3g; region "
          "stale for another gradient opacity, kept for another MeshToWorld (%g)",
        diff, double(half), err, double(stale && kept)));
  }
  // Bad gradient opacity functions are refused.
  const std::pair<const char*, std::function<void(TransferFunction&)>> bad[] = {
    { "NaN value", [](TransferFunction& t) { t.GradientOpacityY[0] = NAN; } },
    { "unsorted nodes", [](TransferFunction& t) { t.GradientOpacityX = { 0.8, 0.0 }; } },
    { "count mismatch", [](TransferFunction& t) { t.GradientOpacityY.push_back(1.0f); } },
    { "zero scale", [](TransferFunction& t) { t.GradientOpacityScale = 0.0; } },
    { "infinite scale",
      [](TransferFunction& t)
      { t.GradientOpacityScale = std::numeric_limits<double>::infinity(); } },
    { "NaN clamp", [](TransferFunction& t) { t.GradientOpacityMaxMagnitude = NAN; } },
  };
  for (const auto& b : bad)
  {
    TransferFunction t = ramp;
    b.second(t);
    std::vector<float> img(4 * s.Width * s.Height);
    std::string err;
    const bool r = RenderImage(pm, t, s, img.data(), st, err);
    Check(!r && err.find("radient") != std::string::npos,
      std::string("refused: ") + b.first + " (" + err + ")");
  }
}

/// Memory running out inside a parallel loop (the mapper's vtkSMPTools adapter hands a
/// worker's exception to the calling thread): Build and RenderImage return false with a
/// message, nothing is thrown, and a failed Build leaves an empty mesh.
void TestOutOfMemory()
{
  std::printf("== out of memory inside a parallel loop\n");
  const int n[3] = { 4, 4, 4 };
  const double org[3] = { 0.0, 0.0, 0.0 };
  Mesh m = MakeKuhnBox(n, org, 0.25, [](double x, double, double) { return x; });
  const ParallelFor oom = [](std::int64_t, std::int64_t,
                            const std::function<void(std::int64_t, std::int64_t)>&)
  { throw std::bad_alloc(); };
  PreparedMesh pm;
  std::string err;
  bool threw = false, ok = true;
  try
  {
    ok = pm.Build(m.Input(), false, false, err, oom);
  }
  catch (...)
  {
    threw = true;
  }
  Check(!threw && !ok && err.find("out of memory") != std::string::npos &&
      pm.GetNumberOfTets() == 0,
    "Build: " + err);
  Check(Prepare(pm, m), "build the 4^3 block serially");
  RenderSettings s;
  SetCamera(LookAt({ 2.2, 1.7, 3.1 }, { 0.5, 0.5, 0.5 }), 16, 16, s);
  s.For = oom;
  std::vector<float> img(4 * 16 * 16);
  RenderStats st;
  threw = false;
  ok = true;
  try
  {
    ok = RenderImage(pm, ConstantTF(0.3, 0.5, OpacityConvention::Exponential), s, img.data(),
      st, err);
  }
  catch (...)
  {
    threw = true;
  }
  Check(!threw && !ok && err.find("out of memory") != std::string::npos, "RenderImage: " + err);
}

int main()
{
  const std::pair<const char*, void (*)()> tests[] = { { "BeerLambert", TestBeerLambert },
    { "DepthBuffer", TestDepthBuffer },
    { "ClipPlanes", TestClipPlanes },
    { "StepLimit", TestStepLimit },
    { "Threads", TestThreads },
    { "CellOrder", TestCellOrder },
    { "ImageRefinement", TestImageRefinement },
    { "LatticeRays", TestLatticeRays },
    { "NonConvex", TestNonConvex },
    { "BoxEntryWalk", TestBoxEntryWalk },
    { "EmptySpaceSkipping", TestEmptySpaceSkipping },
    { "ExtremeCoordinates", TestExtremeCoordinates },
    { "Stiff", TestStiff },
    { "MaximumIntensity", TestMaximumIntensity },
    { "IsoSphere", TestIsoSphere },
    { "IsoAndShadingExtras", TestIsoAndShadingExtras },
    { "Degenerate", TestDegenerate },
    { "CellScalars", TestCellScalars }, { "GradientOpacity", TestGradientOpacity },
    { "OutOfMemory", TestOutOfMemory } };
  for (const auto& t : tests)
  {
    const auto start = std::chrono::steady_clock::now();
    t.second();
    std::printf("   (%s: %.2f s)\n",
      t.first,
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  }
  std::printf("%d failure(s)\n", Failures);
  return Failures;
}
