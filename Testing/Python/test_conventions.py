"""VTK's conventions, checked against VTK's own mappers on the same data and property:
with the default (exponential) opacity convention, TetraCast on the tetrahedralized volume
looks like vtkFixedPointVolumeRayCastMapper on the volume; with the linear convention it looks
like vtkProjectedTetrahedraMapper on the same tetrahedra."""

import numpy as np
import pytest
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonDataModel import vtkImageData
from vtkmodules.vtkFiltersGeneral import vtkDataSetTriangleFilter
from vtkmodules.vtkRenderingVolume import (vtkFixedPointVolumeRayCastMapper,
                                           vtkProjectedTetrahedraMapper)

import tetracast
from tetracast import scene


@pytest.fixture(scope="module")
def blobs():
    n = 24
    ax = np.linspace(-1, 1, n)
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    f = (np.exp(-((x - 0.2) ** 2 + y ** 2 + (z + 0.1) ** 2) / 0.25)
         + 0.6 * np.exp(-((x + 0.4) ** 2 + (y - 0.3) ** 2 + z ** 2) / 0.1))
    img = vtkImageData()
    img.SetDimensions(n, n, n)
    h = 2.0 / (n - 1)
    img.SetSpacing(h, h, h)
    img.SetOrigin(-1, -1, -1)
    arr = numpy_support.numpy_to_vtk(f.ravel(), deep=1)
    arr.SetName("f")
    img.GetPointData().SetScalars(arr)
    tri = vtkDataSetTriangleFilter()
    tri.SetInputData(img)
    tri.TetrahedraOnlyOn()
    tri.Update()
    # A thin medium (unit distance half the box) so the two opacity conventions differ.
    prop = scene.make_property((0.0, 1.2), "ramp", unit_distance=1.0)
    cam = scene.make_camera(img.GetBounds(), azimuth=33, elevation=27)
    return img, tri.GetOutput(), prop, cam


def rmse255(a, b):
    return 255.0 * np.sqrt(((a - b) ** 2).mean())


def fixed_point_image(img, prop, cam):
    """vtkFixedPointVolumeRayCastMapper's image of @a img, sampled finely (20 per voxel)."""
    fixed = vtkFixedPointVolumeRayCastMapper()
    fixed.SetInputData(img)
    fixed.SetAutoAdjustSampleDistances(0)
    fixed.SetSampleDistance(0.05 * img.GetSpacing()[0])
    return scene.render_window(fixed, prop, cam, (160, 160))[0]


def test_exponential_convention_matches_vtk_image_ray_caster(blobs):
    img, grid, prop, cam = blobs
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    mapper.SetEarlyRayTerminationThreshold(1.0)
    ours, _ = scene.render_window(mapper, prop, cam, (160, 160))
    theirs = fixed_point_image(img, prop, cam)
    assert theirs.max() > 0.2
    # Trilinear (VTK) and piecewise-linear (tetrahedra) interpolation of the same samples
    # differ a little; measured here: 0.52/255.
    assert rmse255(ours, theirs) < 1.5


def test_linear_convention_matches_projected_tetrahedra(blobs):
    _, grid, prop, cam = blobs
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    mapper.SetOpacityConventionToLinear()
    mapper.SetEarlyRayTerminationThreshold(1.0)
    ours, _ = scene.render_window(mapper, prop, cam, (160, 160))
    pt = vtkProjectedTetrahedraMapper()
    pt.SetInputData(grid)
    theirs, _ = scene.render_window(pt, prop, cam, (160, 160))
    assert theirs.max() > 0.2
    # Projected tetrahedra approximate each cell's integral (8-bit blending): measured 0.44/255.
    assert rmse255(ours, theirs) < 1.5
    # ...and the exponential convention is visibly different, so the check can fail.
    mapper.SetOpacityConventionToExponential()
    exp, _ = scene.render_window(mapper, prop, cam, (160, 160))
    assert rmse255(exp, theirs) > 2 * rmse255(ours, theirs)


def test_gradient_opacity_matches_vtk_image_ray_caster(blobs):
    img, grid, _, cam = blobs
    prop = scene.make_property((0.0, 1.2), "ramp", unit_distance=1.0)
    scene.set_gradient_opacity(prop, (0.0, 0.0), (0.3, 1.0))
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    mapper.SetEarlyRayTerminationThreshold(1.0)
    mapper.SetGradientOpacitySpacing(sum(img.GetSpacing()) / 3.0)  # the image mappers' voxel
    ours, _ = scene.render_window(mapper, prop, cam, (160, 160))
    theirs = fixed_point_image(img, prop, cam)
    prop.SetDisableGradientOpacity(1)
    without, _ = scene.render_window(mapper, prop, cam, (160, 160))
    assert theirs.max() > 0.1
    # Per-cell gradients of the tetrahedra against central differences on the voxels,
    # interpolated: they differ a little (measured 0.58/255). The gradient opacity itself
    # changes the image far more (5.94/255), so the check can fail.
    err, change = rmse255(ours, theirs), rmse255(without, theirs)
    print("gradient opacity: %.2f/255 from VTK's image ray caster, %.2f/255 without it"
          % (err, change))
    assert err < 2.0 and change > 4 * err
