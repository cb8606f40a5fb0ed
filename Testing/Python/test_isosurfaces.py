"""Iso-surfaces found exactly in each linear cell and shaded with smoothed (volume-weighted
vertex) or flat gradients: geometric accuracy on an analytic field and regression images of
real data in a real render window."""

import math
import os

import numpy as np
import pytest
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPiecewiseFunction
from vtkmodules.vtkRenderingCore import vtkColorTransferFunction, vtkVolumeProperty

import tetracast
from tetracast import data, scene, testing

DATA = data.data_directory()
BASELINES = os.path.join(os.environ.get("TETRACAST_SOURCE_DIR", ""), "Testing", "Data",
                         "Baseline")
TOLERANCE = 2.0


def iso_property(values, opacities, colors):
    prop = vtkVolumeProperty()
    ctf = vtkColorTransferFunction()
    pwf = vtkPiecewiseFunction()
    for v, a, c in zip(values, opacities, colors):
        ctf.AddRGBPoint(v, *c)
        pwf.AddPoint(v, a)
    prop.SetColor(ctf)
    prop.SetScalarOpacity(pwf)
    for k, v in enumerate(values):
        prop.GetIsoSurfaceValues().SetValue(k, v)
    prop.SetAmbient(0.15)
    prop.SetDiffuse(0.85)
    prop.SetSpecular(0.25)
    prop.SetSpecularPower(30.0)
    return prop


def iso_mapper(grid, smooth=True):
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    mapper.SetBlendModeToIsoSurface()
    mapper.SetSmoothGradients(smooth)
    return mapper


def test_sphere_silhouette_matches_the_analytic_radius():
    # Distance to the centre, sampled on a Kuhn grid: the iso-surface 0.6 is a sphere whose
    # orthographic silhouette is a disc of radius 0.6.
    grid = testing.kuhn_grid(16, (-1, -1, -1), (1, 1, 1),
                             field=lambda x, y, z: np.sqrt(x * x + y * y + z * z))
    prop = iso_property([0.6], [1.0], [(1.0, 1.0, 1.0)])
    cam = scene.make_camera(grid.GetBounds(), azimuth=20, elevation=30, parallel=True)
    cam.SetParallelScale(1.0)
    n = 201
    rgb, _ = scene.render_tetracast(iso_mapper(grid), prop, cam, (n, n))
    hit = rgb.sum(axis=2) > 0
    # pixel centres in world units (parallel scale 1 -> the view spans [-1, 1])
    c = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    yy, xx = np.meshgrid(c, c, indexing="ij")
    r = np.sqrt(xx * xx + yy * yy)
    cell = 2.0 / 16
    assert hit[r < 0.6 - 0.25 * cell].all()
    assert not hit[r > 0.6 + 0.25 * cell].any()


def test_smooth_normals_shade_continuously_flat_ones_do_not():
    grid = testing.kuhn_grid(12, (-1, -1, -1), (1, 1, 1),
                             field=lambda x, y, z: np.sqrt(x * x + y * y + z * z))
    prop = iso_property([0.7], [1.0], [(1.0, 1.0, 1.0)])
    cam = scene.make_camera(grid.GetBounds(), azimuth=20, elevation=30, parallel=True)
    cam.SetParallelScale(1.0)
    smooth, _ = scene.render_tetracast(iso_mapper(grid, True), prop, cam, (160, 160))
    flat, _ = scene.render_tetracast(iso_mapper(grid, False), prop, cam, (160, 160))
    # Jumps between neighbouring pixels inside the disc: flat shading has facets.
    def roughness(img):
        g = img.sum(axis=2)
        inside = (g[1:, 1:] > 0) & (g[:-1, 1:] > 0) & (g[1:, :-1] > 0)
        d = np.abs(np.diff(g, axis=0))[:, 1:] + np.abs(np.diff(g, axis=1))[1:, :]
        return np.percentile(d[inside], 99)
    assert roughness(smooth) < 0.5 * roughness(flat)


def test_iso_values_outside_the_range_draw_nothing_without_error():
    grid = testing.kuhn_grid(4, field=lambda x, y, z: x)
    prop = iso_property([5.0, -3.0], [1.0, 1.0], [(1, 0, 0), (0, 1, 0)])
    mapper = iso_mapper(grid)
    obs = testing.ErrorObserver(mapper)
    rgb, _ = scene.render_tetracast(mapper, prop, scene.make_camera(grid.GetBounds()), (32, 32))
    assert not obs.errors
    assert rgb.max() == 0.0


def test_gradients_are_stored_only_for_iso_surfaces_and_shading():
    grid = testing.kuhn_grid(6, field=lambda x, y, z: x + y)
    prop = iso_property([1.0], [1.0], [(1, 1, 1)])
    cam = scene.make_camera(grid.GetBounds())
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    vol = scene.make_volume(mapper, prop)
    out = vtkImageData()
    assert mapper.RenderToImage(cam, vol, 16, 16, out)
    plain = mapper.GetPreprocessedMemory()
    mapper.SetBlendModeToIsoSurface()
    assert mapper.RenderToImage(cam, vol, 16, 16, out)
    assert mapper.GetPreprocessedMemory() > plain
    mapper.SetBlendModeToComposite()
    assert mapper.RenderToImage(cam, vol, 16, 16, out)
    assert mapper.GetPreprocessedMemory() == plain


@pytest.fixture(scope="module")
def head():
    """The CT head reduced to 60k tetrahedra, stored (Testing/Data/make_reduced_headsq.py): an
    iso-surface's facets move with any change of the reduction, and these images test the ray
    caster."""
    grid = data.load(os.path.join(DATA, "headsq_reduced_60k.vtu"))
    assert abs(grid.GetNumberOfCells() - 60000) < 100
    return grid


def test_ct_head_skin_and_bone_smooth_and_flat(head):
    """Skin (translucent) and bone (opaque): smooth shading left, flat right."""
    prop = iso_property([700.0, 1200.0], [0.35, 1.0], [(0.95, 0.7, 0.55), (1.0, 1.0, 0.92)])
    cam = scene.make_camera(head.GetBounds(), azimuth=-60, elevation=10, view_up=(0, 0, -1))
    images = []
    for smooth in (True, False):
        rgb, _ = scene.render_window(iso_mapper(head, smooth), prop, cam, (240, 240))
        images.append(rgb)
    plate = np.concatenate(images, axis=1)
    assert plate.max() > 0.5
    testing.assert_image_matches(plate, os.path.join(BASELINES, "headsq_iso_smooth_flat.png"),
                                 TOLERANCE)


def test_combustion_chamber_iso_surfaces(head):
    grid = data.load("combustion")
    lo, hi = grid.GetPointData().GetScalars().GetRange()
    values = [lo + 0.45 * (hi - lo), lo + 0.7 * (hi - lo)]
    prop = iso_property(values, [0.4, 1.0], [(0.3, 0.5, 1.0), (1.0, 0.6, 0.2)])
    cam = scene.make_camera(grid.GetBounds(), azimuth=-60, elevation=30, zoom=1.1)
    images = []
    for smooth in (True, False):
        rgb, _ = scene.render_window(iso_mapper(grid, smooth), prop, cam, (240, 240))
        images.append(rgb)
    plate = np.concatenate(images, axis=1)
    testing.assert_image_matches(plate, os.path.join(BASELINES, "combustion_iso_smooth_flat.png"),
                                 TOLERANCE)
