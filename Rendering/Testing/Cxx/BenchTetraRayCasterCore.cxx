// SPDX-License-Identifier: BSD-3-Clause
// Benchmark of the VTK-free ray-caster core: a 32^3-cube Kuhn mesh (196,608 tetrahedra) with a
// smooth field, rendered at 500x500 in every mode, serial and threaded. Prints build time,
// memory, time per frame (best of several), cell steps per ray and the RMS error of each
// composite mode against the Reference. Usage: BenchTetraRayCasterCore [cubes] [size] [threads]
#include "TetraCoreTestUtilities.h"

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>

using namespace tetracast;
using namespace tetracast::test;

namespace
{

double Field(double x, double y, double z)
{
  const double r =
    std::sqrt((x - 0.5) * (x - 0.5) + (y - 0.45) * (y - 0.45) + (z - 0.55) * (z - 0.55));
  return 0.5 + 0.3 * std::cos(9.0 * r) * std::exp(-1.5 * r) + 0.1 * std::sin(5.0 * x + 3.0 * y * z);
}

} // namespace

int main(int argc, char** argv)
{
  const int cubes = argc > 1 ? std::atoi(argv[1]) : 32;
  const int size = argc > 2 ? std::atoi(argv[2]) : 500;
  const int threads = argc > 3 ? std::atoi(argv[3]) : 2;
  const int n[3] = { cubes, cubes, cubes };
  const double org[3] = { 0, 0, 0 };
  Mesh mesh = MakeKuhnBox(n, org, 1.0 / cubes, Field);

  TransferFunction tf;
  tf.OpacityX = { 0.0, 0.3, 0.45, 0.6, 0.75, 1.0 };
  tf.OpacityY = { 0.0f, 0.0f, 0.15f, 0.05f, 0.5f, 0.8f };
  tf.ColorX = { 0.0, 0.35, 0.5, 0.65, 1.0 };
  tf.ColorRGB = {
    0.1f, 0.1f, 0.6f, 0.2f, 0.5f, 1.0f, 0.9f, 0.9f, 0.9f, 1.0f, 0.6f, 0.1f, 0.8f, 0.1f, 0.1f
  };
  tf.UnitDistance = 0.05;

  Camera cam;
  cam.Eye[0] = 1.9;
  cam.Eye[1] = -1.1;
  cam.Eye[2] = 1.6;
  cam.Focal[0] = cam.Focal[1] = cam.Focal[2] = 0.5;
  cam.Up[0] = 0;
  cam.Up[1] = 0;
  cam.Up[2] = 1;
  cam.ViewAngle = 40.0;
  RenderSettings base;
  SetCamera(cam, size, size, base);

  for (int smooth = 0; smooth < 2; ++smooth)
  {
    PreparedMesh pm;
    std::string err;
    const auto t0 = std::chrono::steady_clock::now();
    if (!pm.Build(mesh.Input(), smooth == 1, true, err))
    {
      std::printf("build failed: %s\n", err.c_str());
      return 1;
    }
    const double tb = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::printf("mesh: %lld tets, %lld boundary faces, build %.3f s (serial), %.1f MB%s\n",
      static_cast<long long>(pm.GetNumberOfTets()),
      static_cast<long long>(pm.GetNumberOfBoundaryFaces()),
      tb,
      pm.GetMemoryBytes() / 1048576.0,
      smooth ? " with smooth gradients" : "");
  }

  PreparedMesh pm;
  std::string err;
  pm.Build(mesh.Input(), true, true, err, ThreadFor(threads));
  std::vector<float> reference(4 * size * size), img(4 * size * size);

  struct Mode
  {
    const char* Name;
    BlendMode Blend;
    IntegrationMode Integration;
    double Termination;
    bool Shade;
  };
  const Mode modes[] = {
    { "reference (ERT off)", BlendMode::Composite, IntegrationMode::Reference, 1.0, false },
    { "trapezoid (paper)", BlendMode::Composite, IntegrationMode::Trapezoid, 0.99, false },
    { "trapezoid, ERT off", BlendMode::Composite, IntegrationMode::Trapezoid, 1.0, false },
    { "stiff-aware (default)", BlendMode::Composite, IntegrationMode::StiffAware, 0.99, false },
    { "stiff-aware, ERT off", BlendMode::Composite, IntegrationMode::StiffAware, 1.0, false },
    { "stiff-aware shaded", BlendMode::Composite, IntegrationMode::StiffAware, 0.99, true },
    { "maximum intensity", BlendMode::MaximumIntensity, IntegrationMode::StiffAware, 1.0, false },
    { "iso-surfaces 0.4/0.6", BlendMode::IsoSurface, IntegrationMode::StiffAware, 0.99, true },
  };
  std::printf("%dx%d, %d thread(s) (and serial):\n", size, size, threads);
  std::printf("%-24s %10s %10s %10s %10s %12s\n",
    "mode",
    "serial s",
    "threads s",
    "steps/ray",
    "steps/hit",
    "RMS vs ref");
  for (const Mode& m : modes)
  {
    RenderSettings s = base;
    s.Blend = m.Blend;
    s.Integration = m.Integration;
    s.EarlyRayTerminationThreshold = m.Termination;
    s.Shade.Enabled = m.Shade;
    s.IsoValues = { 0.4, 0.6 };
    s.IsoOpacities = { 0.4, 1.0 };
    const bool ref = m.Integration == IntegrationMode::Reference;
    const int repeats = ref ? 1 : 3;
    double best[2] = { 1e30, 1e30 };
    RenderStats st;
    for (int par = 0; par < 2; ++par)
    {
      s.For = par ? ThreadFor(threads) : ParallelFor();
      for (int r = 0; r < repeats; ++r)
      {
        if (!RenderImage(pm, tf, s, ref ? reference.data() : img.data(), st, err))
        {
          std::printf("render failed: %s\n", err.c_str());
          return 1;
        }
        best[par] = std::min(best[par], st.Seconds);
      }
    }
    std::string rms = "-";
    if (m.Blend == BlendMode::Composite && !ref && !m.Shade)
    {
      char buf[64];
      std::snprintf(buf, sizeof(buf), "%.3f/255", 255.0 * RmsDifference(reference, img));
      rms = buf;
    }
    std::printf("%-24s %10.4f %10.4f %10.1f %10.1f %12s   lost %lld recovered %lld\n",
      m.Name,
      best[0],
      best[1],
      double(st.CellSteps) / st.Rays,
      double(st.CellSteps) / std::max<std::int64_t>(1, st.RaysHit),
      rms.c_str(),
      static_cast<long long>(st.LostRays),
      static_cast<long long>(st.RecoveredRays));
  }
  return 0;
}
