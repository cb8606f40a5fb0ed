"""vtkTetraRayCastMapper through VTK: the offscreen path, VTK's transfer-function and opacity
conventions, statistics, caching, and bad input."""

import math

import numpy as np
import pytest
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPiecewiseFunction, vtkUnstructuredGrid
from vtkmodules.vtkRenderingCore import vtkColorTransferFunction, vtkVolumeProperty

import tetracast
from tetracast import scene, testing


def constant_property(alpha, unit=1.0, rgb=(1.0, 0.5, 0.25)):
    prop = vtkVolumeProperty()
    ctf = vtkColorTransferFunction()
    ctf.AddRGBPoint(0.0, *rgb)
    ctf.AddRGBPoint(10.0, *rgb)
    pwf = vtkPiecewiseFunction()
    pwf.AddPoint(0.0, alpha)
    pwf.AddPoint(10.0, alpha)
    prop.SetColor(ctf)
    prop.SetScalarOpacity(pwf)
    prop.SetScalarOpacityUnitDistance(unit)
    return prop


def render(grid, prop, camera, size=(32, 32), user_matrix=None, **settings):
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    for key, value in settings.items():
        getattr(mapper, "Set" + key)(value)
    vol = scene.make_volume(mapper, prop)
    if user_matrix is not None:
        vol.SetUserMatrix(user_matrix)
    out = vtkImageData()
    obs = testing.ErrorObserver(mapper)
    ok = mapper.RenderToImage(camera, vol, size[0], size[1], out)
    rgba = scene.image_to_numpy(out) if ok else None
    return ok, rgba, mapper, obs


def front_camera(bounds, axis=2):
    """Orthographic camera looking down -axis at the box, filling the view with it."""
    cam = scene.make_camera(bounds, azimuth=0.0, elevation=90.0 if axis == 2 else 0.0,
                            parallel=True, view_up=(0.0, 1.0, 0.0))
    cam.SetParallelScale(0.3 * (bounds[1] - bounds[0]))
    return cam


@pytest.mark.parametrize("convention", ["EXPONENTIAL", "LINEAR"])
def test_beer_lambert_through_a_homogeneous_block(convention):
    grid = testing.kuhn_grid(4, (0, 0, 0), (2.0, 2.0, 2.0), field=lambda x, y, z: 5.0 + 0 * x)
    alpha, unit = 0.3, 0.5
    ok, rgba, mapper, obs = render(
        grid, constant_property(alpha, unit), front_camera(grid.GetBounds()),
        OpacityConvention=getattr(tetracast.vtkTetraRayCastMapper, convention),
        EarlyRayTerminationThreshold=1.0)
    assert ok and not obs.errors
    length = 2.0
    if convention == "EXPONENTIAL":
        expect = 1.0 - (1.0 - alpha) ** (length / unit)
    else:
        expect = 1.0 - math.exp(-alpha * length / unit)
    centre = rgba[12:20, 12:20]
    assert np.allclose(centre[..., 3], expect, atol=1e-5)
    # Premultiplied colour: the emission colour times the accumulated opacity.
    assert np.allclose(centre[..., 0], expect * 1.0, atol=1e-5)
    assert np.allclose(centre[..., 1], expect * 0.5, atol=1e-5)
    assert mapper.GetNumberOfLostRays() == 0


def test_statistics_and_no_lost_rays_on_axis_aligned_kuhn_grid():
    grid = testing.kuhn_grid(8, field=lambda x, y, z: x + y + z)
    prop = scene.make_property((0, 3), "ramp", bounds=grid.GetBounds())
    cam = front_camera(grid.GetBounds())
    cam.SetParallelScale(0.5)  # pixel centres on grid lines: rays through vertices and edges
    ok, rgba, mapper, obs = render(grid, prop, cam, size=(17, 17))
    assert ok and not obs.errors
    assert mapper.GetNumberOfRays() == 17 * 17
    assert mapper.GetNumberOfRaysHit() > 0
    assert mapper.GetNumberOfLostRays() == 0
    assert mapper.GetNumberOfCellSteps() >= mapper.GetNumberOfRaysHit()
    assert mapper.GetNumberOfEntries() >= mapper.GetNumberOfRaysHit()
    assert mapper.GetNumberOfTetrahedra() == 6 * 8 ** 3
    assert mapper.GetPreprocessedMemory() > 0
    assert np.isfinite(rgba).all() and rgba[..., 3].max() <= 1.0


def test_integration_modes_agree_on_smooth_transfer_function():
    grid = testing.kuhn_grid(6, field=lambda x, y, z: np.sin(3 * x) + np.cos(2 * y) + z)
    rng = grid.GetPointData().GetScalars().GetRange()
    prop = scene.make_property(rng, "ramp", bounds=grid.GetBounds())
    cam = scene.make_camera(grid.GetBounds(), 30, 20)
    images = {}
    for mode in ("TRAPEZOID", "STIFF_AWARE", "REFERENCE"):
        ok, rgba, mapper, _ = render(grid, prop, cam, size=(48, 48), EarlyRayTerminationThreshold=1.0,
                                     IntegrationMode=getattr(tetracast.vtkTetraRayCastMapper, mode))
        assert ok
        images[mode] = scene.rgba_to_rgb(rgba)
    ref = images["REFERENCE"]
    rmse = lambda a: math.sqrt(((a - ref) ** 2).mean())
    assert rmse(images["STIFF_AWARE"]) < 1.0 / 255
    assert rmse(images["TRAPEZOID"]) < 4.0 / 255


def test_adaptive_image_refinement_casts_fewer_rays_and_stays_close():
    grid = testing.kuhn_grid(6, field=lambda x, y, z: np.sin(3 * x) + np.cos(2 * y) + z)
    rng = grid.GetPointData().GetScalars().GetRange()
    prop = scene.make_property(rng, "ramp", bounds=grid.GetBounds())
    cam = scene.make_camera(grid.GetBounds(), 30, 20)
    ok, full, mapper, obs = render(grid, prop, cam, size=(64, 48))
    assert ok and not obs.errors
    assert mapper.GetImageRefinementTolerance() == 0.0
    assert mapper.GetNumberOfRays() == 64 * 48 and mapper.GetNumberOfInterpolatedPixels() == 0
    ok, img, mapper, obs = render(grid, prop, cam, size=(64, 48),
                                  ImageRefinementTolerance=2.0 / 255)
    assert ok and not obs.errors
    rays, interp = mapper.GetNumberOfRays(), mapper.GetNumberOfInterpolatedPixels()
    assert rays + interp == 64 * 48 and interp > 64 * 48 // 4
    diff = np.abs(img - full)
    assert math.sqrt((diff ** 2).mean()) < 1.0 / 255 and diff.max() < 8.0 / 255
    mapper.SetImageRefinementTolerance(-1.0)  # clamped like every VTK setting
    assert mapper.GetImageRefinementTolerance() == 0.0


def test_interactive_renders_refine_the_image_and_still_renders_do_not():
    grid = testing.kuhn_grid(6, field=lambda x, y, z: np.sin(3 * x) + np.cos(2 * y) + z)
    rng = grid.GetPointData().GetScalars().GetRange()
    prop = scene.make_property(rng, "ramp", bounds=grid.GetBounds())
    cam = scene.make_camera(grid.GetBounds(), 30, 20)
    size = (96, 80)
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    obs = testing.ErrorObserver(mapper)
    assert mapper.GetInteractiveImageRefinementTolerance() == pytest.approx(16.0 / 255)
    assert mapper.GetInteractiveUpdateRate() == 1.0
    # A still render (a new window's DesiredUpdateRate is 0.0001): one ray per pixel.
    still, _ = scene.render_window(mapper, prop, cam, size)
    assert not mapper.GetLastRenderWasInteractive()
    assert mapper.GetNumberOfRays() == size[0] * size[1]
    assert mapper.GetNumberOfInterpolatedPixels() == 0
    # While the user drags, vtkRenderWindowInteractor raises the rate to 15.
    moving, _ = scene.render_window(mapper, prop, cam, size, update_rate=15.0)
    assert mapper.GetLastRenderWasInteractive()
    rays, interp = mapper.GetNumberOfRays(), mapper.GetNumberOfInterpolatedPixels()
    assert rays + interp == size[0] * size[1] and rays < size[0] * size[1] // 2, (rays, interp)
    diff = np.abs(moving - still)
    assert math.sqrt((diff ** 2).mean()) < 2.0 / 255 and diff.max() > 0.0
    # The offscreen path is never interactive, and a larger still tolerance is kept.
    out = vtkImageData()
    assert mapper.RenderToImage(cam, scene.make_volume(mapper, prop), size[0], size[1], out)
    assert mapper.GetNumberOfInterpolatedPixels() == 0
    mapper.SetImageRefinementTolerance(0.2)
    scene.render_window(mapper, prop, cam, size, update_rate=15.0)
    assert mapper.GetNumberOfRays() <= rays
    mapper.SetImageRefinementTolerance(0.0)
    # Off: interactive renders cast every ray; a rate below InteractiveUpdateRate is still.
    mapper.SetInteractiveImageRefinementTolerance(0.0)
    scene.render_window(mapper, prop, cam, size, update_rate=15.0)
    assert mapper.GetLastRenderWasInteractive()
    assert mapper.GetNumberOfInterpolatedPixels() == 0
    mapper.SetInteractiveImageRefinementTolerance(16.0 / 255)
    mapper.SetInteractiveUpdateRate(20.0)
    scene.render_window(mapper, prop, cam, size, update_rate=15.0)
    assert not mapper.GetLastRenderWasInteractive()
    assert mapper.GetNumberOfInterpolatedPixels() == 0
    mapper.SetInteractiveImageRefinementTolerance(2.0)  # clamped like every VTK setting
    assert mapper.GetInteractiveImageRefinementTolerance() == 1.0
    assert not obs.errors


def test_stiff_aware_handles_a_spike_the_trapezoid_misses():
    grid = testing.kuhn_grid(3, field=lambda x, y, z: 10.0 * z)
    prop = scene.make_property((0, 10), "spike", unit_distance=0.05)
    cam = scene.make_camera(grid.GetBounds(), 10, 60)
    out = {}
    for mode in ("TRAPEZOID", "STIFF_AWARE", "REFERENCE"):
        ok, rgba, _, _ = render(grid, prop, cam, size=(32, 32), EarlyRayTerminationThreshold=1.0,
                                IntegrationMode=getattr(tetracast.vtkTetraRayCastMapper, mode))
        assert ok
        out[mode] = rgba[..., 3]
    err_stiff = np.abs(out["STIFF_AWARE"] - out["REFERENCE"]).max()
    err_trap = np.abs(out["TRAPEZOID"] - out["REFERENCE"]).max()
    assert err_stiff < 0.01
    assert err_trap > 10 * err_stiff


def test_maximum_intensity_is_exact_on_linear_cells():
    grid = testing.kuhn_grid(4, field=lambda x, y, z: 2.0 * z + x)
    pwf = vtkPiecewiseFunction()
    pwf.AddPoint(0.0, 0.0)
    pwf.AddPoint(3.0, 1.0)
    ctf = vtkColorTransferFunction()
    ctf.AddRGBPoint(0.0, 0.0, 0.0, 0.0)
    ctf.AddRGBPoint(3.0, 1.0, 1.0, 1.0)
    prop = vtkVolumeProperty()
    prop.SetColor(ctf)
    prop.SetScalarOpacity(pwf)
    cam = front_camera(grid.GetBounds())  # looking down z: the max is at z = 1
    ok, rgba, _, obs = render(grid, prop, cam, size=(16, 16), BlendMode=1)
    assert ok and not obs.errors
    # pixel centres -> x; the maximum along each ray is 2 + x, mapped linearly to [0, 1].
    b = grid.GetBounds()
    scale = cam.GetParallelScale()
    for i in (4, 8, 12):
        x = 0.5 + (2 * (i + 0.5) / 16 - 1) * scale
        assert rgba[8, i, 0] == pytest.approx((2.0 + x) / 3.0 * (2.0 + x) / 3.0, abs=1e-3)


def hexahedral_wavelet(n):
    """vtkRTAnalyticSource's wavelet on (n+1)^3 points as hexahedra of an unstructured grid (a
    copy the caller may change)."""
    from vtkmodules.vtkFiltersCore import vtkThreshold
    from vtkmodules.vtkImagingCore import vtkRTAnalyticSource

    src = vtkRTAnalyticSource()
    src.SetWholeExtent(0, n, 0, n, 0, n)
    thr = vtkThreshold()
    thr.SetInputConnection(src.GetOutputPort())
    thr.SetLowerThreshold(-1e9)
    thr.Update()
    grid = vtkUnstructuredGrid()
    grid.DeepCopy(thr.GetOutput())
    return grid


def test_non_tetrahedral_cells_are_tetrahedralized_with_a_warning():
    grid = hexahedral_wavelet(7)
    prop = scene.make_property(grid.GetPointData().GetScalars().GetRange(), "ramp",
                               bounds=grid.GetBounds())
    ok, rgba, mapper, obs = render(grid, prop, scene.make_camera(grid.GetBounds()))
    assert ok
    assert any("tetrahedraliz" in w for w in obs.warnings)
    assert mapper.GetNumberOfTetrahedra() >= 5 * grid.GetNumberOfCells()
    assert rgba[..., 3].max() > 0


def test_gradient_opacity_scales_the_extinction_as_the_image_mappers_measure_it():
    # f = 2x on [0, 2]^3: gradient magnitude 2 per world unit, scalar range [0, 4], so the
    # magnitude is clamped at 1 (a quarter of the range), as VTK's image mappers clamp it.
    grid = testing.kuhn_grid(4, (0, 0, 0), (2.0, 2.0, 2.0), field=lambda x, y, z: 2.0 * x)
    cam = front_camera(grid.GetBounds())  # every ray crosses the block's thickness 2
    alpha, unit = 0.3, 0.5
    ok, plain, _, obs = render(grid, constant_property(alpha, unit), cam)
    assert ok and not obs.warnings
    prop = constant_property(alpha, unit)
    scene.set_gradient_opacity(prop, (0.0, 1.0), (100.0, 1.0))
    ok, same, _, obs = render(grid, prop, cam)
    assert ok and not obs.warnings and np.array_equal(same, plain)  # 1 everywhere: no change
    scene.set_gradient_opacity(prop, (0.0, 0.0), (2.0, 1.0))
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    assert mapper.GetGradientOpacitySpacing() == 1.0
    vol = scene.make_volume(mapper, prop)
    obs = testing.ErrorObserver(mapper)
    # Factor of the ramp at min(2 * spacing, 1): spacing 0.25 -> 0.25, 1 -> clamped 0.5.
    for spacing, factor in ((0.25, 0.25), (1.0, 0.5), (0.1, 0.1)):
        mapper.SetGradientOpacitySpacing(spacing)
        out = vtkImageData()
        assert mapper.RenderToImage(cam, vol, 32, 32, out)
        rgba = scene.image_to_numpy(out)
        expected = 1.0 - (1.0 - alpha) ** (factor * 2.0 / unit)
        assert np.abs(rgba[..., 3] - expected).max() < 1e-5, (spacing, rgba[..., 3].max())
        assert np.abs(rgba[..., 0] - expected).max() < 1e-5
    # The clamp at a quarter of a given scalar range: (0, 2) clamps the magnitude 2 at 0.5.
    assert mapper.GetGradientOpacityScalarRange() == (0.0, 0.0)  # the scalars' own
    mapper.SetGradientOpacitySpacing(1.0)
    mapper.SetGradientOpacityScalarRange(0.0, 2.0)
    out = vtkImageData()
    assert mapper.RenderToImage(cam, vol, 32, 32, out)
    expected = 1.0 - (1.0 - alpha) ** (0.25 * 2.0 / unit)
    assert np.abs(scene.image_to_numpy(out)[..., 3] - expected).max() < 1e-5
    prop.SetDisableGradientOpacity(1)
    out = vtkImageData()
    assert mapper.RenderToImage(cam, vol, 32, 32, out)
    assert np.array_equal(scene.image_to_numpy(out), plain)
    assert not obs.warnings and not obs.errors


def test_cache_is_reused_and_rebuilt_on_change():
    grid = testing.kuhn_grid(6, field=lambda x, y, z: x)
    prop = scene.make_property((0, 1), "ramp", bounds=grid.GetBounds())
    cam = scene.make_camera(grid.GetBounds())
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    vol = scene.make_volume(mapper, prop)
    out = vtkImageData()
    assert mapper.RenderToImage(cam, vol, 16, 16, out)
    first = mapper.GetPreprocessingTime()
    assert first > 0
    mem_plain = mapper.GetPreprocessedMemory()
    prop.ShadeOn()  # gradients needed now: more memory
    assert mapper.RenderToImage(cam, vol, 16, 16, out)
    assert mapper.GetPreprocessedMemory() > mem_plain
    prop.ShadeOff()  # and freed again
    assert mapper.RenderToImage(cam, vol, 16, 16, out)
    assert mapper.GetPreprocessedMemory() == mem_plain


@pytest.mark.parametrize("case", ["empty", "no_scalars", "multicomponent", "cell_scalars_iso",
                                  "cell_scalars_wrong_count", "bad_size"])
def test_bad_input_gives_a_clear_error_not_a_crash(case):
    grid = testing.kuhn_grid(2, field=lambda x, y, z: x)
    size = (8, 8)
    if case == "empty":
        grid = vtkUnstructuredGrid()
    elif case == "no_scalars":
        grid.GetPointData().RemoveArray("scalars")
    elif case == "multicomponent":
        arr = numpy_support.numpy_to_vtk(np.ones((grid.GetNumberOfPoints(), 3)), deep=1)
        arr.SetName("v")
        grid.GetPointData().SetScalars(arr)
    elif case.startswith("cell_scalars"):
        grid.GetPointData().RemoveArray("scalars")
        n = grid.GetNumberOfCells() + (0 if case == "cell_scalars_iso" else -3)
        arr = numpy_support.numpy_to_vtk(np.ones(n), deep=1)
        arr.SetName("c")
        grid.GetCellData().SetScalars(arr)
    else:
        size = (0, 8)
    prop = constant_property(0.5)
    settings = {}
    if case == "cell_scalars_iso":
        settings["BlendMode"] = 5  # vtkVolumeMapper::ISOSURFACE_BLEND: needs point scalars
        prop.GetIsoSurfaceValues().SetValue(0, 0.5)
    ok, _, _, obs = render(grid, prop, scene.make_camera((0, 1, 0, 1, 0, 1)), size=size,
                           **settings)
    assert not ok
    assert obs.errors and len(obs.errors[0]) > 10


def test_nan_scalars_are_transparent_and_finite():
    grid = testing.kuhn_grid(4, field=lambda x, y, z: np.where(x < 0.5, np.nan, 5.0))
    ok, rgba, mapper, _ = render(grid, constant_property(0.5), front_camera(grid.GetBounds()))
    assert ok
    assert np.isfinite(rgba).all()
    assert mapper.GetNumberOfLostRays() == 0


def _shell_scene():
    """A radial field whose transfer function is zero except between two shells."""
    grid = testing.kuhn_grid(10, field=lambda x, y, z: np.sqrt(
        (x - 0.5) ** 2 + (y - 0.45) ** 2 + (z - 0.55) ** 2))
    prop = vtkVolumeProperty()
    pwf = vtkPiecewiseFunction()
    for x, a in ((0.0, 0.0), (0.2, 0.0), (0.25, 0.8), (0.35, 0.3), (0.4, 0.0), (1.0, 0.0)):
        pwf.AddPoint(x, a)
    ctf = vtkColorTransferFunction()
    ctf.AddRGBPoint(0.0, 0.0, 0.0, 1.0)
    ctf.AddRGBPoint(1.0, 1.0, 0.5, 0.0)
    prop.SetColor(ctf)
    prop.SetScalarOpacity(pwf)
    prop.SetScalarOpacityUnitDistance(0.05)
    return grid, prop, pwf


@pytest.mark.parametrize("mode", ["composite", "trapezoid", "shaded", "iso"])
def test_empty_space_skipping_gives_the_same_image_with_fewer_steps(mode):
    grid, prop, _ = _shell_scene()
    cam = scene.make_camera(grid.GetBounds(), azimuth=35.0, elevation=25.0)
    settings = {}
    if mode == "trapezoid":
        settings["IntegrationMode"] = tetracast.vtkTetraRayCastMapper.TRAPEZOID
    if mode == "shaded":
        prop.ShadeOn()
    if mode == "iso":
        settings["BlendMode"] = 5  # vtkVolumeMapper::ISOSURFACE_BLEND
        prop.GetIsoSurfaceValues().SetValue(0, 0.3)
    ok0, plain, m0, _ = render(grid, prop, cam, (48, 48), SkipEmptySpace=False, **settings)
    ok1, skipped, m1, obs = render(grid, prop, cam, (48, 48), **settings)
    assert ok0 and ok1 and not obs.errors
    assert m1.GetSkipEmptySpace() and m1.GetLastRenderSkippedEmptySpace()
    assert not m0.GetLastRenderSkippedEmptySpace()
    assert 0 < m1.GetNumberOfVisibleTetrahedra() < m1.GetNumberOfTetrahedra()
    assert m0.GetNumberOfVisibleTetrahedra() == m0.GetNumberOfTetrahedra()
    assert m1.GetNumberOfCellSteps() < 0.8 * m0.GetNumberOfCellSteps()
    assert m1.GetNumberOfLostRays() == 0 and m1.GetNumberOfRecoveredRays() == 0
    assert np.abs(plain).max() > 0.05
    np.testing.assert_allclose(skipped, plain, atol=1e-6, rtol=0)


def test_empty_space_structure_follows_the_opacity_function():
    grid, prop, pwf = _shell_scene()
    cam = scene.make_camera(grid.GetBounds(), azimuth=35.0, elevation=25.0)
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    vol = scene.make_volume(mapper, prop)
    out = vtkImageData()
    assert mapper.RenderToImage(cam, vol, 24, 24, out)
    visible = mapper.GetNumberOfVisibleTetrahedra()
    memory = mapper.GetPreprocessedMemory()
    pre = mapper.GetPreprocessingTime()
    assert mapper.RenderToImage(cam, vol, 24, 24, out)  # cached: nothing rebuilt
    assert mapper.GetPreprocessingTime() == pre
    pwf.AddPoint(0.6, 0.5)  # more of the mesh becomes visible: rebuilt, same as no skipping
    assert mapper.RenderToImage(cam, vol, 24, 24, out)
    assert mapper.GetNumberOfVisibleTetrahedra() > visible
    memory = mapper.GetPreprocessedMemory()
    skipped = scene.image_to_numpy(out)
    ok, plain, _, _ = render(grid, prop, cam, (24, 24), SkipEmptySpace=False)
    np.testing.assert_allclose(skipped, plain, atol=1e-6, rtol=0)
    mapper.SetBlendModeToMaximumIntensity()  # every cell can hold the maximum: no skipping
    assert mapper.RenderToImage(cam, vol, 24, 24, out)
    assert not mapper.GetLastRenderSkippedEmptySpace()
    assert mapper.GetNumberOfVisibleTetrahedra() == mapper.GetNumberOfTetrahedra()
    # Only what the rendering needs is kept: MIP and skipping off drop the vertex lists and the
    # visible region, composite with skipping holds them again.
    assert 0 < mapper.GetPreprocessedMemory() < memory
    mapper.SetBlendModeToComposite()
    mapper.SetSkipEmptySpace(False)
    assert mapper.RenderToImage(cam, vol, 24, 24, out)
    assert not mapper.GetLastRenderSkippedEmptySpace()
    assert mapper.GetPreprocessedMemory() < memory
    mapper.SetSkipEmptySpace(True)
    assert mapper.RenderToImage(cam, vol, 24, 24, out)
    assert mapper.GetLastRenderSkippedEmptySpace()
    assert mapper.GetPreprocessedMemory() == memory


@pytest.mark.parametrize("mode", ["composite", "shaded", "stiff", "reference", "iso", "mip"])
def test_volume_matrix_renders_like_the_transformed_grid(mode):
    """A vtkVolume's position, rotation and (non-uniform) scale give the image of the grid
    transformed by the same matrix: optical depth over ScalarOpacityUnitDistance and shading
    are measured in world coordinates, as by VTK's other mappers."""
    from vtkmodules.vtkCommonTransforms import vtkTransform
    from vtkmodules.vtkFiltersGeneral import vtkTransformFilter

    grid = testing.kuhn_grid(6, field=lambda x, y, z: np.sin(3 * x) + np.cos(2 * y) + z)
    rng = grid.GetPointData().GetScalars().GetRange()
    prop = scene.make_property(rng, "ramp", unit_distance=0.1)
    prop.SetShade(mode in ("shaded", "iso"))
    prop.SetSpecular(0.5)
    if mode == "iso":
        prop.GetIsoSurfaceValues().SetValue(0, 0.5 * (rng[0] + rng[1]))
    from vtkmodules.vtkRenderingVolume import vtkVolumeMapper

    settings = {"EarlyRayTerminationThreshold": 1.0,
                "IntegrationMode": tetracast.vtkTetraRayCastMapper.REFERENCE if mode == "reference"
                else tetracast.vtkTetraRayCastMapper.STIFF_AWARE if mode == "stiff"
                else tetracast.vtkTetraRayCastMapper.TRAPEZOID,
                "BlendMode": vtkVolumeMapper.ISOSURFACE_BLEND if mode == "iso"
                else vtkVolumeMapper.MAXIMUM_INTENSITY_BLEND if mode == "mip"
                else vtkVolumeMapper.COMPOSITE_BLEND}
    moved = scene.make_volume(None, prop)
    moved.SetPosition(0.5, -0.25, 0.3)
    moved.RotateZ(30.0)
    moved.RotateX(-20.0)
    moved.SetScale(1.6, 1.0, 0.6)
    xf = vtkTransform()
    xf.SetMatrix(moved.GetMatrix())
    tf = vtkTransformFilter()
    tf.SetInputData(grid)
    tf.SetTransform(xf)
    tf.Update()
    world = tf.GetOutput()
    cam = scene.make_camera(world.GetBounds(), 30, 20)
    images = []
    for g, matrix in ((grid, moved.GetMatrix()), (world, None)):
        ok, rgba, mapper, _ = render(g, prop, cam, (48, 48), user_matrix=matrix, **settings)
        assert ok and mapper.GetNumberOfLostRays() == 0
        images.append(rgba)
    assert images[1][..., 3].max() > 0.2
    diff = np.abs(images[0] - images[1])
    # Same field and geometry up to the rounding of the transformed points.
    assert diff.max() < 2e-3, (mode, diff.max())


def test_mixed_cells_render_the_selected_array_even_unnamed():
    """Non-tetrahedral input is tetrahedralized; the array chosen with SelectScalarArray (by
    index: these arrays have no names) is the one rendered, not the active scalars."""
    from vtkmodules.vtkFiltersGeneral import vtkDataSetTriangleFilter

    grid = hexahedral_wavelet(5)
    pd = grid.GetPointData()
    while pd.GetNumberOfArrays():
        pd.RemoveArray(0)
    pts = numpy_support.vtk_to_numpy(grid.GetPoints().GetData())
    for column in (0, 1):
        arr = numpy_support.numpy_to_vtk(np.ascontiguousarray(pts[:, column] / 5.0), deep=1)
        pd.AddArray(arr)
    pd.SetActiveScalars(None)
    pd.SetScalars(pd.GetArray(0))
    tri = vtkDataSetTriangleFilter()
    tri.SetInputData(grid)
    tri.TetrahedraOnlyOn()
    tri.Update()
    prop = scene.make_property((0, 1), "ramp", bounds=grid.GetBounds())
    cam = scene.make_camera(grid.GetBounds(), 30, 20)
    images = []
    for g in (grid, tri.GetOutput()):
        mapper = tetracast.vtkTetraRayCastMapper()
        mapper.SetInputData(g)
        mapper.SetScalarModeToUsePointFieldData()
        mapper.SelectScalarArray(1)
        vol = scene.make_volume(mapper, prop)
        out = vtkImageData()
        assert mapper.RenderToImage(cam, vol, 32, 32, out)
        images.append(scene.image_to_numpy(out))
    assert images[1][..., 3].max() > 0.1
    assert np.abs(images[0] - images[1]).max() < 1e-6


def plane(origin, normal):
    from vtkmodules.vtkCommonDataModel import vtkPlane

    p = vtkPlane()
    p.SetOrigin(*origin)
    p.SetNormal(*normal)
    return p


def test_clipping_planes_cut_the_rays_exactly():
    """Clipping planes keep the side their normals point to; each ray is cut exactly, so a
    homogeneous block gives Beer-Lambert over the kept length."""
    grid = testing.kuhn_grid(4, (0, 0, 0), (2.0, 2.0, 2.0), field=lambda x, y, z: 5.0 + 0 * x)
    alpha, unit = 0.3, 0.5
    prop = constant_property(alpha, unit)
    cam = front_camera(grid.GetBounds())  # looks down -z; image columns along x
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    mapper.SetEarlyRayTerminationThreshold(1.0)
    obs = testing.ErrorObserver(mapper)
    vol = scene.make_volume(mapper, prop)
    out = vtkImageData()

    def image():
        assert mapper.RenderToImage(cam, vol, 32, 32, out)
        return scene.image_to_numpy(out)

    full = image()
    mapper.AddClippingPlane(plane((0, 0, 0.5), (0, 0, 1)))  # keeps z >= 0.5
    mapper.AddClippingPlane(plane((1, 0, 0), (1, 0, 0)))  # keeps x >= 1
    clipped = image()
    assert not obs.errors and not obs.warnings
    # Pixel centres x = 0.4 + (i + 0.5) 1.2 / 32: columns 0-15 lie at x < 1, the rest beyond.
    assert np.all(clipped[:, :16, 3] == 0.0)
    expect = 1.0 - (1.0 - alpha) ** (1.5 / unit)
    assert np.allclose(clipped[:, 16:, 3], expect, atol=1e-5)
    assert np.allclose(full[..., 3], 1.0 - (1.0 - alpha) ** (2.0 / unit), atol=1e-5)
    assert mapper.GetNumberOfLostRays() == 0
    mapper.RemoveAllClippingPlanes()
    assert np.array_equal(image(), full)


def test_clipping_planes_in_world_coordinates_of_a_transformed_volume():
    """Planes are given in world coordinates: with a vtkVolume matrix (here a translation and
    a stretch along z) they cut the transformed block, and the kept length counts in world
    units."""
    from vtkmodules.vtkCommonMath import vtkMatrix4x4

    grid = testing.kuhn_grid(4, (0, 0, 0), (2.0, 2.0, 2.0), field=lambda x, y, z: 5.0 + 0 * x)
    alpha, unit = 0.3, 0.5
    m = vtkMatrix4x4()
    m.SetElement(0, 3, 5.0)  # x + 5
    m.SetElement(2, 2, 2.0)  # z * 2: world block [5, 7] x [0, 2] x [0, 4]
    cam = front_camera((5.0, 7.0, 0.0, 2.0, 0.0, 4.0))
    ok, rgba, mapper, obs = render(
        grid, constant_property(alpha, unit), cam, user_matrix=m, EarlyRayTerminationThreshold=1.0)
    assert ok and not obs.errors
    assert np.allclose(rgba[12:20, 12:20, 3], 1.0 - (1.0 - alpha) ** (4.0 / unit), atol=1e-5)
    mapper.AddClippingPlane(plane((0, 0, 1.0), (0, 0, 1)))  # world z >= 1: 3 of the 4 units
    mapper.AddClippingPlane(plane((6.0, 0, 0), (-1, 0, 0)))  # world x <= 6
    vol = scene.make_volume(mapper, constant_property(alpha, unit))
    vol.SetUserMatrix(m)
    out = vtkImageData()
    assert mapper.RenderToImage(cam, vol, 32, 32, out)
    rgba = scene.image_to_numpy(out)
    # Pixel centres x = 5.4 + (i + 0.5) 1.2 / 32: columns 16 and on lie beyond x = 6.
    assert np.allclose(rgba[:, :16, 3], 1.0 - (1.0 - alpha) ** (3.0 / unit), atol=1e-5)
    assert np.all(rgba[:, 16:, 3] == 0.0)


def two_node_property(x0, rgb0, alpha0, x1, rgb1, alpha1, unit=1.0):
    """Colour and opacity linear between two scalar values."""
    prop = vtkVolumeProperty()
    ctf = vtkColorTransferFunction()
    ctf.AddRGBPoint(x0, *rgb0)
    ctf.AddRGBPoint(x1, *rgb1)
    pwf = vtkPiecewiseFunction()
    pwf.AddPoint(x0, alpha0)
    pwf.AddPoint(x1, alpha1)
    prop.SetColor(ctf)
    prop.SetScalarOpacity(pwf)
    prop.SetScalarOpacityUnitDistance(unit)
    return prop


def _cell_scalar_grid(n, value):
    """kuhn_grid(n) whose scalars are cell data: @a value of each tetrahedron's centroid."""
    grid = testing.kuhn_grid(n)
    pts, tets = testing.grid_arrays(grid)
    c = pts[tets].mean(axis=1)
    grid.GetPointData().RemoveArray("scalars")
    arr = numpy_support.numpy_to_vtk(value(c[:, 0], c[:, 1], c[:, 2]).astype(np.float64),
                                     deep=1)
    arr.SetName("cells")
    grid.GetCellData().SetScalars(arr)
    return grid


@pytest.mark.parametrize("mode", ["stiff", "trapezoid", "reference"])
def test_cell_scalars_are_rendered_constant_per_cell(mode):
    """Cell data, as VTK's projected tetrahedra mapper takes it: each cell has its own value, so
    a ray through two layers of different opacity and colour is exactly two homogeneous
    segments composited front to back (no interpolation across the faces between them)."""
    grid = _cell_scalar_grid(4, lambda x, y, z: np.where(z > 0.5, 2.0, 8.0))
    prop = two_node_property(2.0, (1.0, 0.0, 0.0), 0.2, 8.0, (0.0, 0.0, 1.0), 0.9, unit=0.5)
    settings = {"EarlyRayTerminationThreshold": 1.0}
    settings["IntegrationMode"] = getattr(tetracast.vtkTetraRayCastMapper, mode.upper()
                                          if mode != "stiff" else "STIFF_AWARE")
    ok, rgba, mapper, obs = render(grid, prop, front_camera(grid.GetBounds()), size=(16, 16),
                                   **settings)
    assert ok and not obs.errors and not obs.warnings
    assert mapper.GetNumberOfLostRays() == 0
    # The camera looks down -z: the z > 0.5 layer (value 2: red, alpha 0.2 per 0.5) is in front.
    a_front = 1.0 - (1.0 - 0.2) ** (0.5 / 0.5)
    a_back = 1.0 - (1.0 - 0.9) ** (0.5 / 0.5)
    alpha = 1.0 - (1.0 - a_front) * (1.0 - a_back)
    red, blue = a_front, (1.0 - a_front) * a_back
    centre = rgba[4:12, 4:12]
    np.testing.assert_allclose(centre[..., 3], alpha, atol=1e-5)
    np.testing.assert_allclose(centre[..., 0], red, atol=1e-5)
    np.testing.assert_allclose(centre[..., 2], blue, atol=1e-5)
    np.testing.assert_allclose(centre[..., 1], 0.0, atol=1e-6)
    # The same values as point data (averaged to the vertices) blend the layers: not this image.
    from vtkmodules.vtkFiltersCore import vtkCellDataToPointData
    c2p = vtkCellDataToPointData()
    c2p.SetInputData(grid)
    c2p.Update()
    ok, averaged, _, _ = render(c2p.GetOutput(), prop, front_camera(grid.GetBounds()),
                                size=(16, 16), **settings)
    assert ok and np.abs(averaged[4:12, 4:12] - centre).max() > 0.02


def test_cell_scalars_maximum_intensity_and_shading():
    grid = _cell_scalar_grid(6, lambda x, y, z: 1.0 + 2.0 * x + np.where(z > 0.5, 1.0, 0.0))
    prop = two_node_property(0.0, (0.0, 0.0, 0.0), 1.0, 4.0, (1.0, 1.0, 1.0), 1.0)
    cam = front_camera(grid.GetBounds())
    ok, mip, mapper, obs = render(grid, prop, cam, size=(24, 24), BlendMode=1)
    assert ok and not obs.errors
    # Along each ray (down z) the maximum is the z > 0.5 cell's value, constant per column of
    # cells: 2 + 2 x_c at the cell centroids; grey = value / 4 (premultiplied by alpha 1).
    grid_values = numpy_support.vtk_to_numpy(grid.GetCellData().GetScalars())
    pts, tets = testing.grid_arrays(grid)
    upper = pts[tets].mean(axis=1)[:, 2] > 0.5
    levels = np.unique(np.round(mip[..., 0] * 4.0, 5))
    assert len(levels) >= 4
    assert set(levels) <= set(np.round(grid_values[upper], 5))
    # Shading: gradients of the vertex means (the data rises along x and z), finite, and not
    # the unshaded image.
    prop.ShadeOn()
    prop.SetAmbient(0.2)
    prop.SetDiffuse(0.8)
    ok, shaded, _, obs = render(grid, prop, scene.make_camera(grid.GetBounds(), azimuth=30.0,
                                                               elevation=20.0), size=(24, 24))
    assert ok and not obs.errors and np.isfinite(shaded).all()
    prop.ShadeOff()
    ok, flat, _, _ = render(grid, prop, scene.make_camera(grid.GetBounds(), azimuth=30.0,
                                                           elevation=20.0), size=(24, 24))
    assert ok and np.abs(shaded - flat).max() > 0.05


def test_gradient_opacity_on_cell_scalars_takes_the_value_at_zero_and_warns():
    grid = _cell_scalar_grid(4, lambda x, y, z: 1.0 + 2.0 * x)
    cam = front_camera(grid.GetBounds())
    prop = constant_property(0.3, 0.5)
    ok, plain, _, obs = render(grid, prop, cam)
    assert ok and not obs.warnings
    scene.set_gradient_opacity(prop, (0.0, 0.5), (1.0, 1.0))  # 0.5 at gradient 0, 1 beyond 1
    ok, rgba, _, obs = render(grid, prop, cam)
    assert ok and sum("cell scalars" in w for w in obs.warnings) == 1
    # Every cell's extinction halved: 1 - (1 - a)^(L / (2 u)) with L = 1 (the box) and u = 0.5.
    expected = 1.0 - 0.7 ** 1.0
    assert np.abs(rgba[..., 3][plain[..., 3] > 0] - expected).max() < 1e-5


def test_cell_scalars_of_non_tetrahedral_cells():
    """Hexahedra with cell data are tetrahedralized (with the usual warning); every tetrahedron
    takes its hexahedron's value: the same image as tetrahedralizing them beforehand."""
    from vtkmodules.vtkFiltersCore import vtkPointDataToCellData
    from vtkmodules.vtkFiltersGeneral import vtkDataSetTriangleFilter

    p2c = vtkPointDataToCellData()
    p2c.SetInputData(hexahedral_wavelet(7))
    p2c.PassPointDataOff()
    p2c.Update()
    hexes = p2c.GetOutput()
    assert hexes.GetCellData().GetScalars() is not None
    rng = hexes.GetCellData().GetScalars().GetRange()
    prop = scene.make_property(rng, "ramp", bounds=hexes.GetBounds())
    cam = scene.make_camera(hexes.GetBounds())
    ok, direct, mapper, obs = render(hexes, prop, cam, size=(24, 24))
    assert ok and not obs.errors
    assert any("tetrahedraliz" in w for w in obs.warnings)
    tri = vtkDataSetTriangleFilter()
    tri.SetInputData(hexes)
    tri.TetrahedraOnlyOn()
    tri.Update()
    ok, before, _, _ = render(tri.GetOutput(), prop, cam, size=(24, 24))
    assert ok and direct[..., 3].max() > 0.05
    np.testing.assert_allclose(direct, before, atol=1e-6, rtol=0)


def test_field_data_scalars_are_point_or_cell_values_by_their_count():
    grid = _cell_scalar_grid(3, lambda x, y, z: 1.0 + x + 2.0 * z)
    cell_values = numpy_support.vtk_to_numpy(grid.GetCellData().GetScalars())
    prop = scene.make_property((1.0, 4.0), "ramp", bounds=grid.GetBounds())
    cam = scene.make_camera(grid.GetBounds())
    ok, as_cells, _, _ = render(grid, prop, cam, size=(24, 24))
    assert ok
    field = numpy_support.numpy_to_vtk(cell_values.copy(), deep=1)
    field.SetName("f")
    grid.GetFieldData().AddArray(field)
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    mapper.SetScalarMode(5)  # VTK_SCALAR_MODE_USE_FIELD_DATA
    mapper.SelectScalarArray("f")
    vol = scene.make_volume(mapper, prop)
    out = vtkImageData()
    obs = testing.ErrorObserver(mapper)
    assert mapper.RenderToImage(cam, vol, 24, 24, out) and not obs.errors
    np.testing.assert_allclose(scene.image_to_numpy(out), as_cells, atol=1e-6, rtol=0)
    bad = numpy_support.numpy_to_vtk(np.ones(7), deep=1)
    bad.SetName("g")
    grid.GetFieldData().AddArray(bad)
    mapper.SelectScalarArray("g")
    assert not mapper.RenderToImage(cam, vol, 24, 24, out)
    assert obs.errors and "neither one per point" in obs.errors[-1]


def test_one_mapper_switched_between_point_and_cell_scalars():
    """The cache follows the selected association: point -> cell -> point on one mapper gives the
    images of fresh mappers, also with shading toggled in between."""
    grid = testing.kuhn_grid(5, field=lambda x, y, z: np.sin(3 * x) + z)
    pts, tets = testing.grid_arrays(grid)
    point_values = numpy_support.vtk_to_numpy(grid.GetPointData().GetScalars())
    arr = numpy_support.numpy_to_vtk(point_values[tets].mean(axis=1), deep=1)
    arr.SetName("cells")
    grid.GetCellData().AddArray(arr)
    rng = (point_values.min(), point_values.max())
    prop = scene.make_property(rng, "ramp", bounds=grid.GetBounds())
    cam = scene.make_camera(grid.GetBounds(), azimuth=20.0, elevation=15.0)
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    vol = scene.make_volume(mapper, prop)
    out = vtkImageData()

    def fresh(mode, name):
        m = tetracast.vtkTetraRayCastMapper()
        m.SetInputData(grid)
        m.SetScalarMode(mode)
        m.SelectScalarArray(name)
        o = vtkImageData()
        assert m.RenderToImage(cam, scene.make_volume(m, prop), 24, 24, o)
        return scene.image_to_numpy(o)

    for mode, name, shade in ((3, "scalars", 0), (4, "cells", 0), (4, "cells", 1),
                              (3, "scalars", 1), (3, "scalars", 0)):
        prop.SetShade(shade)
        mapper.SetScalarMode(mode)  # 3: point field data, 4: cell field data
        mapper.SelectScalarArray(name)
        assert mapper.RenderToImage(cam, vol, 24, 24, out)
        np.testing.assert_array_equal(scene.image_to_numpy(out), fresh(mode, name))
    assert np.abs(fresh(3, "scalars") - fresh(4, "cells")).max() > 0.01


def test_non_tetrahedral_grid_is_tetrahedralized_once_per_geometry():
    """Hexahedra with time-varying scalars: new values are mapped through the kept
    tetrahedralization (no new "tetrahedralizing" warning), the image is a fresh mapper's; a
    change of the points tetrahedralizes again."""
    grid = hexahedral_wavelet(6)
    values = numpy_support.vtk_to_numpy(grid.GetPointData().GetScalars())
    rng = (values.min() - 50.0, values.max() + 50.0)
    prop = scene.make_property(rng, "ramp", bounds=grid.GetBounds())
    cam = scene.make_camera(grid.GetBounds())
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    vol = scene.make_volume(mapper, prop)
    obs = testing.ErrorObserver(mapper)
    out = vtkImageData()
    assert mapper.RenderToImage(cam, vol, 24, 24, out)
    first = scene.image_to_numpy(out)
    warnings = len(obs.warnings)
    assert warnings == 1 and "tetrahedraliz" in obs.warnings[0]
    values += 40.0 * np.sin(np.arange(len(values)))  # a new time step, same geometry
    grid.GetPointData().GetScalars().Modified()
    assert mapper.RenderToImage(cam, vol, 24, 24, out)
    assert len(obs.warnings) == warnings  # not tetrahedralized again
    second = scene.image_to_numpy(out)
    ok, fresh, _, _ = render(grid, prop, cam, size=(24, 24))
    assert ok and np.abs(second - first).max() > 0.01
    np.testing.assert_array_equal(second, fresh)
    grid.GetPoints().SetPoint(0, -1.0, -1.0, -1.0)  # the geometry changes
    grid.GetPoints().Modified()
    assert mapper.RenderToImage(cam, vol, 24, 24, out)
    assert len(obs.warnings) == warnings + 1
    ok, fresh, _, _ = render(grid, prop, cam, size=(24, 24))
    np.testing.assert_array_equal(scene.image_to_numpy(out), fresh)


@pytest.mark.parametrize("backend", ["TBB", "STDThread"])
def test_out_of_memory_is_an_error_not_an_abort(backend):
    # Preprocessing 384k tetrahedra needs ~100 MB; 30 MB more than the process has cannot do.
    code, out = testing.run_with_memory_limit("""
from vtkmodules.vtkCommonDataModel import vtkImageData
grid = testing.kuhn_grid(40, (0, 0, 0), (1.0, 1.0, 1.0), field=lambda x, y, z: x + y)
prop = scene.make_property((0.0, 2.0), "ramp", bounds=grid.GetBounds())
mapper = tetracast.vtkTetraRayCastMapper()
mapper.SetInputData(grid)
vol = scene.make_volume(mapper, prop)
obs = testing.ErrorObserver(mapper)
limit_memory()
ok = mapper.RenderToImage(scene.make_camera(grid.GetBounds()), vol, 64, 64, vtkImageData())
print("ok", ok)
print("errors", obs.errors)
""", 30, backend)
    if "backend unavailable" in out:
        pytest.skip("vtkSMPTools has no %s backend here" % backend)
    assert code == 0, out[-2000:]
    assert "ok False" in out and "out of memory" in out, out[-2000:]
