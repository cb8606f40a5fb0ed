"""Results do not depend on the number of threads (vtkSMPTools): the reduced mesh and the
rendered image are bit-identical with 1, 2 and 3 threads."""

import numpy as np
import pytest
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonCore import vtkSMPTools

import tetracast
from tetracast import data, scene, testing


@pytest.fixture(autouse=True)
def restore_threads():
    yield
    vtkSMPTools.Initialize(0)  # back to the default


def reduce_with(threads, image):
    vtkSMPTools.Initialize(threads)
    assert vtkSMPTools.GetEstimatedNumberOfThreads() == threads
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputData(image)
    red.SetTargetNumberOfTetrahedra(30000)
    red.Update()
    grid = red.GetOutput()
    pts, tets = testing.grid_arrays(grid)
    vals = numpy_support.vtk_to_numpy(grid.GetPointData().GetScalars()).copy()
    return grid, pts.copy(), tets.copy(), vals


def test_reduction_is_identical_for_any_thread_count():
    image = data.load("ironProt")
    _, p1, t1, v1 = reduce_with(1, image)
    for n in (2, 3):
        _, pn, tn, vn = reduce_with(n, image)
        assert np.array_equal(p1, pn) and np.array_equal(t1, tn) and np.array_equal(v1, vn), n


@pytest.mark.parametrize("blend", ["composite", "mip", "iso"])
def test_images_are_identical_for_any_thread_count(blend):
    image = data.load("ironProt")
    grid, _, _, _ = reduce_with(2, image)
    rng = image.GetScalarRange()
    prop = scene.make_property(rng, "ramp", bounds=grid.GetBounds(), shade=(blend == "composite"))
    prop.GetIsoSurfaceValues().SetValue(0, 0.4 * rng[1])
    cam = scene.make_camera(grid.GetBounds(), azimuth=25, elevation=35)
    images = []
    for n in (1, 2, 3):
        vtkSMPTools.Initialize(n)
        mapper = tetracast.vtkTetraRayCastMapper()
        mapper.SetInputData(grid)
        if blend == "mip":
            mapper.SetBlendModeToMaximumIntensity()
        elif blend == "iso":
            mapper.SetBlendModeToIsoSurface()
        rgb, _ = scene.render_tetracast(mapper, prop, cam, (96, 96))
        images.append((rgb, mapper.GetNumberOfCellSteps()))
    assert images[0][0].max() > 0
    for rgb, steps in images[1:]:
        assert np.array_equal(rgb, images[0][0])
        assert steps == images[0][1]
