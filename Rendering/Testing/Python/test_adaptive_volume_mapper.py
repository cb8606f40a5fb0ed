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


def test_gradient_opacity_is_measured_as_the_image_mappers_measure_it(head):
    prop, cam = head_scene(head)
    lo, hi = head.GetScalarRange()
    mapper = adaptive_mapper(head, target=5000)
    vol = scene.make_volume(mapper, prop)
    out = vtkImageData()
    assert mapper.RenderToImage(cam, vol, 48, 48, out)
    plain = scene.image_to_numpy(out)
    scene.set_gradient_opacity_ramp(prop, 0.3, (lo, hi))
    assert mapper.RenderToImage(cam, vol, 48, 48, out)
    faded = scene.image_to_numpy(out)
    inner = mapper.GetTetraMapper()
    # Per mean voxel spacing, clamped at a quarter of the image's range.
    assert inner.GetGradientOpacitySpacing() == pytest.approx(sum(head.GetSpacing()) / 3.0)
    assert inner.GetGradientOpacityScalarRange() == pytest.approx((lo, hi))
    assert faded[..., 3].sum() < 0.9 * plain[..., 3].sum()  # flat tissue fades


def test_clipping_planes_are_forwarded_to_the_tetra_mapper(head):
    """A plane through the head along the view direction removes half of the image and leaves
    the other half as it was (those rays are not cut); the reduction is not redone."""
    from vtkmodules.vtkCommonDataModel import vtkPlane

    prop, cam = head_scene(head)  # the camera looks along +y from x = the centre's x
    mapper = adaptive_mapper(head, target=5000)
    vol = scene.make_volume(mapper, prop)
    out = vtkImageData()
    assert mapper.RenderToImage(cam, vol, 48, 48, out)
    full = scene.image_to_numpy(out)
    b = head.GetBounds()
    p = vtkPlane()
    p.SetOrigin(0.5 * (b[0] + b[1]), 0.0, 0.0)
    p.SetNormal(1.0, 0.0, 0.0)
    mapper.AddClippingPlane(p)
    assert mapper.RenderToImage(cam, vol, 48, 48, out)
    clipped = scene.image_to_numpy(out)
    assert mapper.GetTetraMapper().GetNumberOfClippingPlanes() == 1
    assert mapper.GetNumberOfReductions() == 1
    shown = [j for j in range(48) if full[:, j, 3].max() > 0.0]
    removed = [j for j in shown if np.all(clipped[:, j] == 0.0)]
    kept = [j for j in shown if np.array_equal(clipped[:, j], full[:, j])]
    # Every column of the head is either removed or unchanged, one half each side.
    assert len(removed) + len(kept) == len(shown), (len(shown), len(removed), len(kept))
    assert len(removed) >= 10 and len(kept) >= 10, (len(removed), len(kept))
    assert max(removed) < min(kept) or max(kept) < min(removed)


def _render_with_matrix(mapper, prop, cam, matrix, size=48):
    vol = scene.make_volume(mapper, prop)
    if matrix is not None:
        vol.SetUserMatrix(matrix)
    out = vtkImageData()
    assert mapper.RenderToImage(cam, vol, size, size, out)
    return scene.image_to_numpy(out)


@pytest.mark.parametrize("transformed", [False, True])
def test_cropping_subvolume_renders_the_box_like_clipping_planes(head, transformed):
    """Cropping (region flags VTK_CROP_SUBVOLUME) keeps the box of the cropping planes, given in
    data coordinates: the same image as a clipping plane at the box's cut (in world
    coordinates), also for a volume with a matrix (scale and translation)."""
    from vtkmodules.vtkCommonDataModel import vtkPlane
    from vtkmodules.vtkCommonMath import vtkMatrix4x4

    b = head.GetBounds()
    xm = 0.4 * b[0] + 0.6 * b[1]
    matrix, world = None, list(b)
    if transformed:
        matrix = vtkMatrix4x4()
        matrix.SetElement(0, 0, 2.0)
        matrix.SetElement(0, 3, 10.0)
        world[0], world[1] = 2.0 * b[0] + 10.0, 2.0 * b[1] + 10.0
    prop = scene.make_property(head.GetScalarRange(), "ct", bounds=world)
    cam = scene.make_camera(world, azimuth=-60, elevation=10, view_up=(0, 0, -1))
    cropped = adaptive_mapper(head, target=5000)
    cropped.CroppingOn()
    cropped.SetCroppingRegionFlagsToSubVolume()
    # Only x is cut; the other planes lie outside the volume.
    cropped.SetCroppingRegionPlanes(xm, b[1] + 5.0, b[2] - 5.0, b[3] + 5.0, b[4] - 5.0, b[5] + 5.0)
    obs = testing.ErrorObserver(cropped)
    a = _render_with_matrix(cropped, prop, cam, matrix)
    clipped = adaptive_mapper(head, target=5000)
    p = vtkPlane()
    p.SetOrigin(2.0 * xm + 10.0 if transformed else xm, 0.0, 0.0)
    p.SetNormal(1.0, 0.0, 0.0)
    clipped.AddClippingPlane(p)
    c = _render_with_matrix(clipped, prop, cam, matrix)
    full = _render_with_matrix(adaptive_mapper(head, target=5000), prop, cam, matrix)
    assert not obs.errors and not obs.warnings
    assert cropped.GetTetraMapper().GetNumberOfClippingPlanes() == 6
    assert np.abs(a - c).max() < 1e-5
    assert np.abs(a - full).max() > 0.2  # the crop removed part of the head


def test_other_cropping_region_flags_warn_and_render_the_whole_volume(head):
    prop, cam = head_scene(head)
    b = head.GetBounds()
    mapper = adaptive_mapper(head, target=5000)
    mapper.CroppingOn()
    mapper.SetCroppingRegionFlagsToCross()
    mapper.SetCroppingRegionPlanes(b[0], 0.5 * (b[0] + b[1]), b[2], b[3], b[4], b[5])
    obs = testing.ErrorObserver(mapper)
    image = _render_with_matrix(mapper, prop, cam, None)
    image = _render_with_matrix(mapper, prop, cam, None)
    full = _render_with_matrix(adaptive_mapper(head, target=5000), prop, cam, None)
    assert sum("VTK_CROP_SUBVOLUME" in w for w in obs.warnings) == 1
    assert np.array_equal(image, full)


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
