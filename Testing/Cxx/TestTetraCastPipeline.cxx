// SPDX-License-Identifier: BSD-3-Clause
// The README's C++ example as a test: reduce the bundled CT head and ray cast it in a real
// render window; checks the reduction's size and error, that rays hit and none was lost, and
// that the window shows the volume.
#include "vtkAdaptiveTetrahedralReduction.h"
#include "vtkTetraRayCastMapper.h"

#include "vtkCamera.h"
#include "vtkColorTransferFunction.h"
#include "vtkImageData.h"
#include "vtkNew.h"
#include "vtkNrrdReader.h"
#include "vtkPiecewiseFunction.h"
#include "vtkRenderWindow.h"
#include "vtkRenderer.h"
#include "vtkUnsignedCharArray.h"
#include "vtkUnstructuredGrid.h"
#include "vtkVolume.h"
#include "vtkVolumeProperty.h"

#include <cstdio>
#include <string>

int main(int argc, char* argv[])
{
  if (argc < 2)
  {
    std::fprintf(stderr, "usage: %s DATA_DIR\n", argv[0]);
    return 2;
  }
  vtkNew<vtkNrrdReader> reader;
  reader->SetFileName((std::string(argv[1]) + "/headsq/quarter.nhdr").c_str());

  // --- the README example ---
  vtkNew<vtkAdaptiveTetrahedralReduction> reduce;
  reduce->SetInputConnection(reader->GetOutputPort());
  reduce->SetTargetNumberOfTetrahedra(50000);
  vtkNew<vtkTetraRayCastMapper> mapper;
  mapper->SetInputConnection(reduce->GetOutputPort());
  vtkNew<vtkVolume> volume;
  volume->SetMapper(mapper);
  // --- end of the example ---

  vtkNew<vtkColorTransferFunction> color;
  color->AddRGBPoint(0, 0, 0, 0);
  color->AddRGBPoint(1200, 0.9, 0.5, 0.3);
  color->AddRGBPoint(3926, 1, 1, 1);
  vtkNew<vtkPiecewiseFunction> opacity;
  opacity->AddPoint(0, 0);
  opacity->AddPoint(800, 0);
  opacity->AddPoint(1200, 0.3);
  opacity->AddPoint(3926, 0.9);
  vtkNew<vtkVolumeProperty> property;
  property->SetColor(color);
  property->SetScalarOpacity(opacity);
  property->SetScalarOpacityUnitDistance(2.0);
  volume->SetProperty(property);

  vtkNew<vtkRenderer> renderer;
  renderer->AddVolume(volume);
  vtkNew<vtkRenderWindow> window;
  window->SetOffScreenRendering(1);
  window->SetSize(200, 200);
  window->AddRenderer(renderer);
  renderer->ResetCamera();
  renderer->GetActiveCamera()->Elevation(-80);
  renderer->ResetCamera();
  window->Render();

  int failures = 0;
  auto check = [&](bool ok, const char* what)
  {
    std::printf("%s: %s\n", ok ? "ok  " : "FAIL", what);
    failures += ok ? 0 : 1;
  };
  const vtkIdType tets = reduce->GetOutput()->GetNumberOfCells();
  std::printf("%lld tetrahedra, relative RMS error %.4f, %lld rays, %lld hit, %lld lost, "
              "%.3f s\n",
    static_cast<long long>(tets), reduce->GetRelativeRMSError(),
    static_cast<long long>(mapper->GetNumberOfRays()),
    static_cast<long long>(mapper->GetNumberOfRaysHit()),
    static_cast<long long>(mapper->GetNumberOfLostRays()), mapper->GetTimeToDraw());
  check(tets > 45000 && tets <= 52500, "about 50,000 tetrahedra");
  check(reduce->GetRelativeRMSError() < reduce->GetSamplingRelativeRMSError(),
    "the L2 fit beats vertex sampling");
  check(mapper->GetNumberOfRays() == 200 * 200, "one ray per pixel");
  check(mapper->GetNumberOfRaysHit() > 1000, "rays hit the volume");
  check(mapper->GetNumberOfLostRays() == 0, "no lost rays");

  vtkNew<vtkUnsignedCharArray> pixels;
  window->GetRGBACharPixelData(0, 0, 199, 199, 0, pixels);
  int lit = 0;
  for (vtkIdType p = 0; p < pixels->GetNumberOfTuples(); ++p)
  {
    lit += pixels->GetValue(4 * p) > 20 ? 1 : 0;
  }
  std::printf("%d lit pixels\n", lit);
  check(lit > 1000, "the window shows the volume");
  return failures == 0 ? 0 : 1;
}
