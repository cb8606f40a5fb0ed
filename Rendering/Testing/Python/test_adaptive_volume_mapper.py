"""vtkAdaptiveVolumeMapper: the image-data front end (reduce, cache, ray cast) as a drop-in for
vtkSmartVolumeMapper: regression image in a real render window, same image as the explicit
reduction + vtkTetraRayCastMapper pipeline, reduction cache, forwarded settings, bad input."""

import os

import numpy as np
import pytest
from vtkmodules.vtkCommonDataModel import vtkImageData
from vtkmodules.vtkRenderingVolume import vtkVolumeMapper

import tetracast
from tetracast import data, scene, testing

BASELINES = os.path.join(os.environ.get("TETRACAST_SOURCE_DIR", ""), "Testing", "Data",
                         "Baseline")
TOLERANCE = 2.0  # RMSE in 8-bit levels
TARGET = 30000
SIZE = (240, 240)


@pytest.fixture(scope="module")
def head():
    return data.load("headsq")


def head_scene(img):
    prop = scene.make_property(img.GetScalarRange(), "ct", bounds=img.GetBounds())
    cam = scene.make_camera(img.GetBounds(), azimuth=-90, elevation=10, view_up=(0, 0, -1))
    return prop, cam


def adaptive_mapper(img, target=TARGET):
    mapper = tetracast.vtkAdaptiveVolumeMapper()
    mapper.SetInputData(img)
    mapper.SetTargetNumberOfTetrahedra(target)
    return mapper


def explicit_render(img, prop, cam):
    """The pipeline vtkAdaptiveVolumeMapper stands for: reduction, then vtkTetraRayCastMapper."""
    reduction = tetracast.vtkAdaptiveTetrahedralReduction()
    reduction.SetInputData(img)
    reduction.SetTargetNumberOfTetrahedra(TARGET)
    explicit = tetracast.vtkTetraRayCastMapper()
    explicit.SetInputConnection(reduction.GetOutputPort())
    rgb, _ = scene.render_window(explicit, prop, cam, SIZE)
    return rgb


def test_regression_image_in_a_render_window(head):
    prop, cam = head_scene(head)
    mapper = adaptive_mapper(head)
    obs = testing.ErrorObserver(mapper)
    rgb, _ = scene.render_window(mapper, prop, cam, SIZE)
    assert not obs.errors
    assert mapper.GetNumberOfReductions() == 1
    cells = mapper.GetReduction().GetOutput().GetNumberOfCells()
    assert 0.9 * TARGET <= cells <= 1.05 * TARGET, cells
    assert mapper.GetTetraMapper().GetNumberOfLostRays() == 0
    testing.assert_image_matches(rgb, os.path.join(BASELINES, "adaptive_volume_mapper_headsq.png"),
                                 TOLERANCE)


def test_same_image_as_the_explicit_reduction_and_ray_cast_pipeline(head):
    prop, cam = head_scene(head)
    rgb, _ = scene.render_window(adaptive_mapper(head), prop, cam, SIZE)
    expected = explicit_render(head, prop, cam)
    assert np.abs(rgb - expected).max() <= 1.0 / 255.0 + 1e-9


def test_bounds_are_the_input_image_bounds_like_any_volume_mapper(head):
    mapper = adaptive_mapper(head)
    assert isinstance(mapper, vtkVolumeMapper)
    assert np.allclose(mapper.GetBounds(), head.GetBounds())


def test_reduction_is_cached_across_renders_and_rerun_on_change(head):
    img = vtkImageData()
    img.DeepCopy(head)
    prop, cam = head_scene(img)
    mapper = adaptive_mapper(img, target=5000)
    vol = scene.make_volume(mapper, prop)
    out = vtkImageData()
    assert mapper.RenderToImage(cam, vol, 48, 48, out)
    grid_time = mapper.GetReduction().GetOutput().GetMTime()
    assert mapper.GetNumberOfReductions() == 1

    # Camera, transfer function and render settings: the cached grid is reused.
    cam.Azimuth(40.0)
    prop.GetScalarOpacity().AddPoint(img.GetScalarRange()[1] * 0.9, 0.3)
    mapper.SetEarlyRayTerminationThreshold(0.9)
    mapper.SetBlendModeToMaximumIntensity()
    assert mapper.RenderToImage(cam, vol, 48, 48, out)
    assert mapper.GetNumberOfReductions() == 1
    assert mapper.GetReduction().GetOutput().GetMTime() == grid_time

    # A new target or a modified image: reduced again, once.
    mapper.SetTargetNumberOfTetrahedra(8000)
    assert mapper.RenderToImage(cam, vol, 48, 48, out)
    assert mapper.RenderToImage(cam, vol, 48, 48, out)
    assert mapper.GetNumberOfReductions() == 2
    img.Modified()
    assert mapper.RenderToImage(cam, vol, 48, 48, out)
    assert mapper.GetNumberOfReductions() == 3


def test_render_settings_are_forwarded_to_the_tetra_mapper(head):
    prop, cam = head_scene(head)
    lo, hi = head.GetScalarRange()
    prop.GetIsoSurfaceValues().SetValue(0, lo + 0.5 * (hi - lo))
    mapper = adaptive_mapper(head, target=5000)
    mapper.SetBlendModeToIsoSurface()
    mapper.SetEarlyRayTerminationThreshold(0.8)
    mapper.SetIntegrationMode(0)
    mapper.SetSmoothGradients(False)
    mapper.SetImageSampleDistance(2.0)
    out = vtkImageData()
    assert mapper.RenderToImage(cam, scene.make_volume(mapper, prop), 48, 48, out)
    inner = mapper.GetTetraMapper()
    assert inner.GetBlendMode() == 5  # vtkVolumeMapper::ISOSURFACE_BLEND
    assert inner.GetEarlyRayTerminationThreshold() == pytest.approx(0.8)
    assert inner.GetIntegrationMode() == 0
    assert not inner.GetSmoothGradients()
    assert inner.GetImageSampleDistance() == pytest.approx(2.0)
    alpha = scene.image_to_numpy(out)[..., 3]
    assert alpha.max() > 0.5  # the iso-surface of the skull is hit


def _empty():
    return vtkImageData()


def _flat():
    img = vtkImageData()
    img.SetDimensions(8, 8, 1)
    img.AllocateScalars(10, 1)  # VTK_FLOAT
    return img


def _no_scalars():
    img = vtkImageData()
    img.SetDimensions(4, 4, 4)
    return img


@pytest.mark.parametrize("make, message", [(_empty, "empty"),
                                           (_flat, "two samples"),
                                           (_no_scalars, "no scalars")])
def test_bad_input_gives_a_clear_error_not_a_crash(make, message):
    img = make()
    mapper = tetracast.vtkAdaptiveVolumeMapper()
    mapper.SetInputData(img)
    obs = testing.ErrorObserver(mapper)
    prop = scene.make_property((0.0, 1.0), "ramp")
    cam = scene.make_camera((0, 1, 0, 1, 0, 1))
    rgb, _ = scene.render_window(mapper, prop, cam, (32, 32))
    assert obs.errors and message in obs.errors[0], obs.errors
    assert rgb.max() == 0.0  # nothing drawn over the black background
    assert mapper.GetNumberOfReductions() == 0


def test_cell_scalars_of_the_image_are_reduced_at_the_cell_centres(head):
    """An image whose scalars are cell data: reduced as samples at the cell centres (the filter's
    rule), the same picture as reducing those samples explicitly."""
    from vtkmodules.vtkFiltersCore import vtkPointDataToCellData

    p2c = vtkPointDataToCellData()
    p2c.SetInputData(head)
    p2c.PassPointDataOff()
    p2c.Update()
    cells = p2c.GetOutput()
    prop, cam = head_scene(head)
    mapper = adaptive_mapper(cells)
    obs = testing.ErrorObserver(mapper)
    rgb, _ = scene.render_window(mapper, prop, cam, SIZE)
    assert not obs.errors and mapper.GetNumberOfReductions() == 1
    expected = explicit_render(cells, prop, cam)
    assert rgb.max() > 0.3
    assert np.abs(rgb - expected).max() <= 1.0 / 255.0 + 1e-9
