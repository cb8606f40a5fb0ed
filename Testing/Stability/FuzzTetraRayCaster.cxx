// SPDX-License-Identifier: BSD-3-Clause
/**
 * @file FuzzTetraRayCaster.cxx
 * @brief libFuzzer target: preprocessing (PreparedMesh::Build) and traversal (RenderImage) of
 * random small tetrahedral meshes.
 *
 * The bytes decode into a mode byte, then either a random Kuhn grid (conforming; vertices
 * jittered within a fraction of the cell so orientation is kept) or free points and tets
 * (anything: inverted, degenerate, duplicated, disconnected), point scalars (including NaN/Inf
 * when asked), a transfer function, blend/integration modes and a camera. Asserts: no crash
 * (ASan/UBSan), every pixel finite with alpha in [0,1] and premultiplied colour <= alpha,
 * bounded work (StepLimitRays counted, never a hang), and LostRays == 0 on conforming meshes.
 * Mode bit 16 star-splits random Kuhn cells at barycentric points with exact zeros or 1e-12
 * coordinates (flat cells, caps, needles: still conforming); bit 32 makes the field constant
 * and the transfer function one node, so every non-grazing pixel must equal Beer-Lambert
 * through the box exactly (the stability suite's R2-R4 class of bugs).
 */
#include "TetraRayCaster.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

namespace
{

struct Reader
{
  const std::uint8_t* P;
  std::size_t N;
  std::size_t I = 0;
  std::uint8_t Byte() { return this->I < this->N ? this->P[this->I++] : 0; }
  double Unit() // [0,1]
  {
    const std::uint16_t v = static_cast<std::uint16_t>(this->Byte() | (this->Byte() << 8));
    return v / 65535.0;
  }
  double Range(double lo, double hi) { return lo + (hi - lo) * this->Unit(); }
  double Raw() // any double, NaN/Inf included
  {
    double d = 0.0;
    std::uint8_t b[8];
    for (auto& x : b)
    {
      x = this->Byte();
    }
    std::memcpy(&d, b, 8);
    return d;
  }
};

void Fail(const char* what)
{
  std::fprintf(stderr, "FuzzTetraRayCaster invariant violated: %s\n", what);
  std::abort();
}

/// Premultiplied RGBA: alpha in [0,1], colour finite, non-negative and at most alpha.
void CheckPixels(const std::vector<float>& img)
{
  for (std::size_t p = 0; p < img.size(); p += 4)
  {
    const float a = img[p + 3];
    if (!(std::isfinite(a) && a >= 0.f && a <= 1.f))
      Fail("alpha not finite or outside [0,1]");
    for (int k = 0; k < 3; ++k)
    {
      if (!(std::isfinite(img[p + k]) && img[p + k] >= 0.f && img[p + k] <= a + 1e-5f))
        Fail("colour not finite, negative or above alpha");
    }
  }
}

} // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size)
{
  using namespace tetracast;
  Reader r{ data, size };
  const std::uint8_t mode = r.Byte();
  const bool conforming = (mode & 1) == 0;
  const bool specials = (mode & 2) != 0;
  std::vector<double> pts, sc;
  std::vector<std::int64_t> tets;
  int n[3] = { 0, 0, 0 };
  double scale = 1.0, offset = 0.0;
  if (conforming)
  {
    // Kuhn grid of up to 3x3x3 cubes, vertices jittered by < 1/5 of the cell (keeps every
    // tetrahedron positively oriented and the mesh conforming), optional scale/offset.
    for (int& v : n)
    {
      v = 1 + r.Byte() % 3;
    }
    scale = std::pow(10.0, r.Range(-6, 6));
    offset = (r.Byte() & 1) ? std::pow(10.0, r.Range(0, 7)) : 0.0;
    for (int k = 0; k <= n[2]; ++k)
      for (int j = 0; j <= n[1]; ++j)
        for (int i = 0; i <= n[0]; ++i)
        {
          const bool interior = i > 0 && j > 0 && k > 0 && i < n[0] && j < n[1] && k < n[2];
          const double jit = interior ? 0.2 : 0.0;
          pts.push_back(offset + scale * (i + r.Range(-jit, jit)));
          pts.push_back(offset + scale * (j + r.Range(-jit, jit)));
          pts.push_back(offset + scale * (k + r.Range(-jit, jit)));
        }
    auto id = [&](int i, int j, int k)
    { return static_cast<std::int64_t>(i + (n[0] + 1) * (j + (n[1] + 1) * k)); };
    static const int perms[6][3] = { { 0, 1, 2 }, { 0, 2, 1 }, { 1, 0, 2 }, { 1, 2, 0 },
      { 2, 0, 1 }, { 2, 1, 0 } };
    for (int k = 0; k < n[2]; ++k)
      for (int j = 0; j < n[1]; ++j)
        for (int i = 0; i < n[0]; ++i)
          for (const auto& p : perms)
          {
            int c[3] = { i, j, k };
            tets.push_back(id(c[0], c[1], c[2]));
            for (int s = 0; s < 3; ++s)
            {
              ++c[p[s]];
              tets.push_back(id(c[0], c[1], c[2]));
            }
          }
    if (mode & 16)
    {
      // Star splits (1 -> 4) keep the mesh conforming; degenerate barycentric points give flat
      // cells (exact zeros) and slivers (1e-12).
      const std::size_t nt0 = tets.size() / 4;
      for (std::size_t t = 0; t < nt0; ++t)
      {
        if ((r.Byte() & 3) != 0)
        {
          continue;
        }
        double bc[4], sum = 0.0;
        for (double& v : bc)
        {
          const std::uint8_t q = r.Byte() % 4;
          v = q == 0 ? 0.0 : (q == 1 ? 1e-12 : r.Range(0.01, 1.0));
          sum += v;
        }
        if (!(sum > 0.0))
        {
          bc[0] = sum = 1.0;
        }
        const std::int64_t v[4] = { tets[4 * t], tets[4 * t + 1], tets[4 * t + 2],
          tets[4 * t + 3] };
        const std::int64_t id = static_cast<std::int64_t>(pts.size() / 3);
        for (int k = 0; k < 3; ++k)
        {
          double x = 0.0;
          for (int q = 0; q < 4; ++q)
          {
            x += bc[q] / sum * pts[3 * v[q] + k];
          }
          pts.push_back(x);
        }
        for (int q = 0; q < 4; ++q)
        {
          std::int64_t w[4] = { v[0], v[1], v[2], v[3] };
          w[q] = id;
          if (q == 0)
          {
            std::copy(w, w + 4, &tets[4 * t]);
          }
          else
          {
            tets.insert(tets.end(), w, w + 4);
          }
        }
      }
    }
  }
  else
  {
    const int np = 4 + r.Byte() % 12;
    const int nt = 1 + r.Byte() % 16;
    const int grid = 1 + r.Byte() % 4; // coordinates on a small lattice: coincidences galore
    for (int p = 0; p < 3 * np; ++p)
    {
      pts.push_back((r.Byte() & 0x80) ? r.Range(-1, 1) : double(r.Byte() % (grid + 1)) / grid);
    }
    for (int t = 0; t < 4 * nt; ++t)
    {
      tets.push_back(r.Byte() % np);
    }
  }
  const std::size_t np = pts.size() / 3;
  for (std::size_t p = 0; p < np; ++p)
  {
    const std::uint8_t b = r.Byte();
    sc.push_back(specials && b < 24 ? r.Raw() : r.Range(-1, 2));
  }
  // Exact mode: constant field, one opacity node, composite without early termination, and a
  // box whose coordinates keep ~1e-9 relative precision of a cell.
  const bool exact = conforming && (mode & 32) != 0 && offset <= 1e3 * scale;
  if (exact)
  {
    std::fill(sc.begin(), sc.end(), 0.5);
  }
  // Cell scalars (constant per cell) instead of point scalars.
  std::vector<double> cs;
  if (mode & 64)
  {
    for (std::size_t t = 0; t < tets.size() / 4; ++t)
    {
      const std::uint8_t b = r.Byte();
      cs.push_back(exact ? 0.5 : (specials && b < 24 ? r.Raw() : r.Range(-1, 2)));
    }
  }
  TetMeshInput in;
  in.NumberOfPoints = static_cast<std::int64_t>(np);
  in.Points = pts.data();
  in.NumberOfTets = static_cast<std::int64_t>(tets.size() / 4);
  in.Tets = tets.data();
  in.Scalars = sc.data();
  in.CellScalars = cs.empty() ? nullptr : cs.data();
  const bool grad = (mode & 4) != 0;
  PreparedMesh pm;
  std::string err;
  if (!pm.Build(in, grad, (mode & 8) != 0, err))
  {
    if (err.empty())
      Fail("Build failed without a message");
    return 0;
  }

  TransferFunction tf;
  const int nodes = 1 + r.Byte() % 5;
  double x = r.Range(-1.5, 0.5);
  for (int k = 0; k < nodes; ++k)
  {
    tf.OpacityX.push_back(x);
    tf.OpacityY.push_back(static_cast<float>((r.Byte() & 3) == 0 ? 1.0 : r.Unit()));
    x += (r.Byte() & 7) == 0 ? 0.0 : r.Range(1e-9, 1.0);
  }
  tf.ColorX = { -1.0, 2.0 };
  tf.ColorRGB = { float(r.Unit()), float(r.Unit()), float(r.Unit()), float(r.Unit()),
    float(r.Unit()), float(r.Unit()) };
  tf.UnitDistance = std::pow(10.0, r.Range(-7, 2));
  tf.Convention = (r.Byte() & 1) ? OpacityConvention::Linear : OpacityConvention::Exponential;
  if ((r.Byte() & 3) == 0)
  {
    // Gradient opacity: any nodes (steps included), scale and clamp.
    double g = r.Range(0.0, 2.0);
    for (int k = 1 + r.Byte() % 4; k > 0; --k)
    {
      tf.GradientOpacityX.push_back(g);
      tf.GradientOpacityY.push_back(static_cast<float>(r.Range(-0.5, 1.5)));
      g += (r.Byte() & 7) == 0 ? 0.0 : r.Range(1e-9, 3.0);
    }
    tf.GradientOpacityScale = std::pow(10.0, r.Range(-6, 6));
    if (r.Byte() & 1)
    {
      tf.GradientOpacityMaxMagnitude = std::pow(10.0, r.Range(-6, 6));
    }
  }

  if (exact)
  {
    tf.OpacityX = { 0.0 };
    tf.OpacityY = { static_cast<float>(r.Range(0.05, 0.9)) };
    tf.UnitDistance = scale * r.Range(0.3, 3.0);
    tf.Convention = OpacityConvention::Exponential;
    tf.GradientOpacityX.clear();
    tf.GradientOpacityY.clear();
  }
  RenderSettings s;
  s.Width = 1 + r.Byte() % 8;
  s.Height = 1 + r.Byte() % 8;
  s.Blend = static_cast<BlendMode>(r.Byte() % 3);
  s.Integration = static_cast<IntegrationMode>(r.Byte() % 3);
  s.EarlyRayTerminationThreshold = r.Range(0.5, 1.0);
  s.Shade.Enabled = grad && (r.Byte() & 1);
  if (exact)
  {
    s.Blend = BlendMode::Composite;
    s.EarlyRayTerminationThreshold = 1.0;
    s.Shade.Enabled = false;
  }
  if (s.Blend == BlendMode::IsoSurface)
  {
    s.IsoValues = { r.Range(-1, 2) };
    s.IsoOpacities = { r.Unit() };
  }
  // Orthographic camera around the mesh bounds, any direction.
  double b[6];
  pm.GetBounds(b);
  const double c[3] = { 0.5 * (b[0] + b[1]), 0.5 * (b[2] + b[3]), 0.5 * (b[4] + b[5]) };
  const double ext = std::max({ b[1] - b[0], b[3] - b[2], b[5] - b[4], 1e-300 });
  double d[3] = { r.Range(-1, 1), r.Range(-1, 1), r.Range(-1, 1) };
  if (r.Byte() & 1)
  {
    // axis-aligned or diagonal: rays along edges and through vertices
    for (double& v : d)
      v = std::round(v);
  }
  double dl = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
  if (!(dl > 0))
  {
    d[2] = -1;
    dl = 1;
  }
  for (double& v : d)
    v /= dl;
  // u, v perpendicular to d
  double u[3] = { 1, 0, 0 };
  if (std::fabs(d[0]) > 0.9)
  {
    u[0] = 0;
    u[1] = 1;
  }
  double w[3] = { d[1] * u[2] - d[2] * u[1], d[2] * u[0] - d[0] * u[2], d[0] * u[1] - d[1] * u[0] };
  double wl = std::sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
  for (double& v : w)
    v /= wl;
  const double v2[3] = { w[1] * d[2] - w[2] * d[1], w[2] * d[0] - w[0] * d[2],
    w[0] * d[1] - w[1] * d[0] };
  const double half = ext * r.Range(0.3, 1.2);
  // NDC -> world: x -> half * w, y -> half * v2, z -> depth along d over [-2ext, 2ext]
  for (int k = 0; k < 3; ++k)
  {
    s.InverseViewProjection[4 * k + 0] = half * w[k];
    s.InverseViewProjection[4 * k + 1] = half * v2[k];
    s.InverseViewProjection[4 * k + 2] = 2.0 * ext * d[k];
    s.InverseViewProjection[4 * k + 3] = c[k] + ext * r.Range(-0.2, 0.2) * (k == 0);
  }
  s.InverseViewProjection[15] = 1.0;
  // Clipping planes through the mesh's box (one or two in a quarter of the inputs; normals
  // often along axes or diagonals): rays then start or end inside the mesh, on faces, edges
  // and vertices of lattice meshes. The exact case checks the kept lengths (below).
  if ((r.Byte() & 3) == 0)
  {
    const int planes = 1 + (r.Byte() & 1);
    for (int q = 0; q < planes; ++q)
    {
      double n[3] = { r.Range(-1, 1), r.Range(-1, 1), r.Range(-1, 1) };
      if (r.Byte() & 1)
      {
        for (double& v : n)
          v = std::round(v);
      }
      if (n[0] == 0.0 && n[1] == 0.0 && n[2] == 0.0)
        n[0] = 1.0;
      const double p[3] = { b[0] + r.Unit() * (b[1] - b[0]), b[2] + r.Unit() * (b[3] - b[2]),
        b[4] + r.Unit() * (b[5] - b[4]) };
      s.ClipPlanes.insert(
        s.ClipPlanes.end(), { n[0], n[1], n[2], -(n[0] * p[0] + n[1] * p[1] + n[2] * p[2]) });
    }
  }

  std::vector<float> img(4 * static_cast<std::size_t>(s.Width) * s.Height, -1.0f);
  RenderStats st;
  if (!RenderImage(pm, tf, s, img.data(), st, err))
  {
    if (err.empty())
      Fail("RenderImage failed without a message");
    return 0;
  }
  CheckPixels(img);
  if (st.Rays != static_cast<std::int64_t>(s.Width) * s.Height)
    Fail("ray count");
  // Adaptive image refinement on the same scene (a larger image, so that the lattice has
  // interior pixels): the image stays valid and every pixel is either a ray or interpolated.
  {
    RenderSettings refined = s;
    refined.Width = 5 + r.Byte() % 12;
    refined.Height = 5 + r.Byte() % 12;
    refined.ImageRefinementTolerance = (r.Byte() & 1) ? r.Range(0.0, 0.05) : r.Range(0.0, 1.0);
    std::vector<float> rimg(4 * static_cast<std::size_t>(refined.Width) * refined.Height, -1.0f);
    RenderStats rst;
    std::string rerr;
    if (!RenderImage(pm, tf, refined, rimg.data(), rst, rerr))
      Fail("refined render failed where the plain one worked");
    CheckPixels(rimg);
    if (rst.Rays + rst.InterpolatedPixels !=
      static_cast<std::int64_t>(refined.Width) * refined.Height)
      Fail("refined: rays + interpolated pixels != pixels");
  }
  if (conforming && st.LostRays != 0 && std::getenv("FUZZ_ALLOW_LOST") == nullptr)
    Fail("lost rays on a conforming mesh");
  // Empty-space skipping must not change the image: the same render (stiff-aware instead of
  // trapezoid, whose result depends on how a ray is split into segments) with and without an
  // ActiveRegion built for this transfer function and blend mode. Compared strictly on
  // conforming meshes without no-data cells: a ray lying exactly in a face between a no-data
  // cell and a cell with data may be integrated in either (found by this check: a diagonal
  // ray in such a face, 0 through the no-data cell, 0.99 through the other; both valid).
  {
    TransferFunction opaque;
    opaque.OpacityX = { 0.0 };
    opaque.OpacityY = { 1.0f };
    RenderSettings composite = s;
    composite.Blend = BlendMode::Composite;
    ActiveRegion noData;
    std::string perr;
    const bool hasNoData = noData.Build(pm, opaque, composite, perr) && noData.IsActive();
    ActiveRegion region;
    std::string rerr;
    if (!region.Build(pm, tf, s, rerr))
      Fail("ActiveRegion::Build rejected a transfer function RenderImage accepted");
    if (region.IsActive())
    {
      RenderSettings plainS = s;
      if (plainS.Integration == IntegrationMode::Trapezoid)
        plainS.Integration = IntegrationMode::StiffAware;
      RenderSettings skipS = plainS;
      skipS.Skip = &region;
      std::vector<float> a(img.size()), b(img.size());
      RenderStats sa, sb;
      if (!RenderImage(pm, tf, plainS, a.data(), sa, rerr) ||
        !RenderImage(pm, tf, skipS, b.data(), sb, rerr) || !sb.SkippedEmptySpace)
        Fail("render with empty-space skipping failed");
      double diff = 0.0;
      for (std::size_t p = 0; p < a.size(); ++p)
      {
        if (!std::isfinite(b[p]) || b[p] < 0.f || b[p] > 1.f)
          Fail("skipping: output not finite or outside [0,1]");
        diff = std::max(diff, static_cast<double>(std::fabs(a[p] - b[p])));
      }
      if (conforming && !hasNoData && (diff > 1e-5 || sb.LostRays > sa.LostRays))
      {
        std::fprintf(stderr, "skipping changed the image by %.3g (lost %lld vs %lld)\n", diff,
          static_cast<long long>(sb.LostRays), static_cast<long long>(sa.LostRays));
        Fail("empty-space skipping changed the image of a conforming mesh");
      }
    }
  }
  if (exact)
  {
    // Beer-Lambert through the box [offset, offset + scale * n] along each pixel's ray (the
    // renderer's own pixel-to-ray mapping); rays within rounding of a box face plane and
    // parallel to it ("grazing") may have any length between 0 and the chord.
    const double* M = s.InverseViewProjection;
    double lo[3], hi[3], diag2 = 0.0;
    for (int k = 0; k < 3; ++k)
    {
      lo[k] = offset;
      hi[k] = offset + scale * n[k];
      diag2 += (hi[k] - lo[k]) * (hi[k] - lo[k]);
    }
    const double alpha = std::min<double>(tf.OpacityY[0], 1.0 - 1e-9);
    for (int j = 0; j < s.Height; ++j)
      for (int i = 0; i < s.Width; ++i)
      {
        const double xn = 2.0 * (i + 0.5) / s.Width - 1.0, yn = 2.0 * (j + 0.5) / s.Height - 1.0;
        double pn[3], pf[3];
        for (int k = 0; k < 3; ++k)
        {
          pn[k] = M[4 * k] * xn + M[4 * k + 1] * yn - M[4 * k + 2] + M[4 * k + 3];
          pf[k] = M[4 * k] * xn + M[4 * k + 1] * yn + M[4 * k + 2] + M[4 * k + 3];
        }
        double t0 = 0.0, t1 = 1.0;
        bool grazing = false;
        for (int k = 0; k < 3; ++k)
        {
          const double dk = pf[k] - pn[k];
          const double tolk = 1e-9 * std::sqrt(diag2) + 1e-12 * std::fabs(offset);
          if (std::fabs(dk) < 1e-6 * std::sqrt(diag2))
          {
            grazing = grazing || std::fabs(pn[k] - lo[k]) <= tolk + std::fabs(dk) ||
              std::fabs(pn[k] - hi[k]) <= tolk + std::fabs(dk);
          }
          if (dk == 0.0)
          {
            if (pn[k] < lo[k] || pn[k] > hi[k])
              t1 = -1.0;
            continue;
          }
          double a = (lo[k] - pn[k]) / dk, b2 = (hi[k] - pn[k]) / dk;
          if (a > b2)
            std::swap(a, b2);
          t0 = std::max(t0, a);
          t1 = std::min(t1, b2);
        }
        // The clipping planes cut [t0, t1] the same way; a ray within rounding of a plane and
        // parallel to it grazes it.
        for (std::size_t q = 0; q < s.ClipPlanes.size(); q += 4)
        {
          const double* c = &s.ClipPlanes[q];
          const double cn = std::sqrt(c[0] * c[0] + c[1] * c[1] + c[2] * c[2]);
          const double num = (c[0] * pn[0] + c[1] * pn[1] + c[2] * pn[2] + c[3]) / cn;
          const double den =
            (c[0] * (pf[0] - pn[0]) + c[1] * (pf[1] - pn[1]) + c[2] * (pf[2] - pn[2])) / cn;
          const double tol = 1e-9 * std::sqrt(diag2) + 1e-12 * std::fabs(offset);
          if (std::fabs(den) < 1e-6 * std::sqrt(diag2))
          {
            grazing = grazing || std::fabs(num) <= tol + std::fabs(den);
          }
          if (den > 0.0)
            t0 = std::max(t0, -num / den);
          else if (den < 0.0)
            t1 = std::min(t1, -num / den);
          else if (num < 0.0)
            t1 = -1.0;
        }
        double len = 0.0;
        if (t1 > t0)
        {
          const double dd[3] = { pf[0] - pn[0], pf[1] - pn[1], pf[2] - pn[2] };
          len = (t1 - t0) * std::sqrt(dd[0] * dd[0] + dd[1] * dd[1] + dd[2] * dd[2]);
        }
        const double want = -std::expm1(std::log1p(-alpha) * len / tf.UnitDistance);
        const double got = img[4 * (static_cast<std::size_t>(j) * s.Width + i) + 3];
        const double full = -std::expm1(std::log1p(-alpha) * std::sqrt(diag2) / tf.UnitDistance);
        if (grazing ? (got > full + 1e-5) : std::fabs(got - want) > 1e-5)
        {
          std::fprintf(stderr, "pixel %d %d: alpha %.9g, Beer-Lambert %.9g (length %.9g)\n", i, j,
            got, want, len);
          Fail("constant field through a conforming box differs from Beer-Lambert");
        }
      }
  }
  return 0;
}
