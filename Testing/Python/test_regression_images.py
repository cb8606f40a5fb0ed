"""Regression images: TetraCast scenes rendered in a real vtkRenderWindow (under Xvfb),
compared with committed baselines (Testing/Data/Baseline) at an explicit tolerance. On failure
the actual and difference images are written to $TETRACAST_TEST_OUTPUT."""

import os

import pytest

import tetracast
from tetracast import data, scene, testing

BASELINES = os.path.join(os.environ.get("TETRACAST_SOURCE_DIR", ""), "Testing", "Data",
                         "Baseline")
TOLERANCE = 2.0  # RMSE in 8-bit levels


def baseline(name):
    return os.path.join(BASELINES, name + ".png")


@pytest.fixture(scope="module")
def combustion():
    return data.load("combustion")


@pytest.fixture(scope="module")
def head_reduced():
    """The CT head and its reduction to 60k tetrahedra, stored (Testing/Data/
    make_reduced_headsq.py): these images test the ray caster, and a fresh reduction would move
    them with any change of the reduction."""
    img = data.load("headsq")
    grid = data.load(os.path.join(data.data_directory(), "headsq_reduced_60k.vtu"))
    assert abs(grid.GetNumberOfCells() - 60000) < 100
    return img, grid


def test_combustion_chamber_composite(combustion):
    rng = combustion.GetPointData().GetScalars().GetRange()
    prop = scene.make_property(rng, "ramp", bounds=combustion.GetBounds())
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(combustion)
    cam = scene.make_camera(combustion.GetBounds(), azimuth=-60, elevation=30, zoom=1.1)
    rgb, _ = scene.render_window(mapper, prop, cam, (300, 300))
    assert mapper.GetNumberOfLostRays() == 0
    assert rgb.max() > 0.2  # something is drawn
    testing.assert_image_matches(rgb, baseline("combustion_composite"), TOLERANCE)


def test_combustion_chamber_cell_data(combustion):
    """The chamber's values averaged per cell (vtkPointDataToCellData), rendered constant per
    cell; VTK's projected tetrahedra mapper, which renders cell data the same way, draws nearly
    the same picture."""
    from vtkmodules.vtkFiltersCore import vtkPointDataToCellData
    from vtkmodules.vtkRenderingVolume import vtkProjectedTetrahedraMapper

    p2c = vtkPointDataToCellData()
    p2c.SetInputData(combustion)
    p2c.PassPointDataOff()
    p2c.Update()
    cells = p2c.GetOutput()
    rng = combustion.GetPointData().GetScalars().GetRange()
    prop = scene.make_property(rng, "ramp", bounds=combustion.GetBounds())
    cam = scene.make_camera(combustion.GetBounds(), azimuth=-60, elevation=30, zoom=1.1)
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(cells)
    mapper.SetOpacityConventionToLinear()  # the projected tetrahedra mapper's convention
    obs = testing.ErrorObserver(mapper)
    rgb, _ = scene.render_window(mapper, prop, cam, (300, 300))
    assert not obs.errors and mapper.GetNumberOfLostRays() == 0
    assert rgb.max() > 0.2
    testing.assert_image_matches(rgb, baseline("combustion_cells_composite"), TOLERANCE)
    pt = vtkProjectedTetrahedraMapper()
    pt.SetInputData(cells)
    theirs, _ = scene.render_window(pt, prop, cam, (300, 300), repeats=2)
    rmse = 255.0 * float(((rgb - theirs) ** 2).mean() ** 0.5)
    print("TetraCast vs projected tetrahedra on cell data: RMSE %.2f/255" % rmse)
    assert rmse < 6.0, rmse


def test_combustion_chamber_rays_through_folded_cells(combustion):
    """The tetrahedralized combustion chamber has folded cells: faces that two tetrahedra
    share on the same side, so they are boundary faces inside the mesh. From this view six rays
    left the mesh through one and skipped 13 units of chamber (dark holes of 0.02-0.26 amid
    0.77, uncounted); they are now located again and counted as recovered. Skipping empty
    space reaches those cells another way, so the two images must agree."""
    rng = combustion.GetPointData().GetScalars().GetRange()
    prop = scene.make_property(rng, "ramp", bounds=combustion.GetBounds())
    cam = scene.make_camera(combustion.GetBounds(), azimuth=40, elevation=25)
    images, recovered = [], []
    for skip in (False, True):
        mapper = tetracast.vtkTetraRayCastMapper()
        mapper.SetInputData(combustion)
        mapper.SetSkipEmptySpace(skip)
        rgb, _ = scene.render_tetracast(mapper, prop, cam, (400, 400))
        assert mapper.GetNumberOfLostRays() == 0
        # the folded faces are detected and reported (with a warning when the mesh is built)
        assert mapper.GetNumberOfUnmatchedFaces() > 0
        images.append(rgb)
        recovered.append(mapper.GetNumberOfRecoveredRays())
    assert recovered[0] >= 6
    assert abs(images[0] - images[1]).max() < 1e-5


def test_valid_meshes_report_no_unmatched_faces(head_reduced):
    _, grid = head_reduced
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    prop = scene.make_property(grid.GetPointData().GetScalars().GetRange(), "ramp",
                               bounds=grid.GetBounds())
    cam = scene.make_camera(grid.GetBounds())
    scene.render_tetracast(mapper, prop, cam, (40, 40))
    assert mapper.GetNumberOfTetrahedra() == grid.GetNumberOfCells()
    assert mapper.GetNumberOfUnmatchedFaces() == 0


def test_skipping_walks_through_invisible_cells_it_only_touches():
    """brainsmall, 5 tetrahedra per voxel, seen straight down with the camera over the volume's
    diagonal: the rays of the image diagonal lie in the plane x = y of voxel diagonals and pass
    through edges where an invisible cell touches visible ones. Skipping used to leave the
    walk at such a touch, and no boundary face followed: pixel (340, 340) came out 0.03
    instead of 0.67. A column of the volume around that ray reproduces it."""
    from vtkmodules.vtkFiltersGeneral import vtkDataSetTriangleFilter
    from vtkmodules.vtkImagingCore import vtkExtractVOI

    img = data.load("brainsmall")
    voi = vtkExtractVOI()
    voi.SetInputData(img)
    voi.SetVOI(80, 96, 80, 96, 0, 83)
    tets = vtkDataSetTriangleFilter()
    tets.SetInputConnection(voi.GetOutputPort())
    tets.Update()
    grid = tets.GetOutput()
    prop = scene.make_property(img.GetScalarRange(), "ramp", bounds=img.GetBounds())
    cam = scene.make_camera(img.GetBounds(), azimuth=0.0, elevation=90.0, view_up=(0, 1, 0),
                            zoom=1.5)
    images = []
    for skip in (False, True):
        mapper = tetracast.vtkTetraRayCastMapper()
        mapper.SetInputData(grid)
        mapper.SetSkipEmptySpace(skip)
        rgb, _ = scene.render_tetracast(mapper, prop, cam, (500, 500))
        assert mapper.GetNumberOfLostRays() == 0
        assert mapper.GetLastRenderSkippedEmptySpace() == skip
        images.append(rgb)
    assert images[0][340, 340].max() > 0.5
    assert abs(images[0] - images[1]).max() < 1e-5


def test_reduced_ct_head_composite(head_reduced):
    img, grid = head_reduced
    prop = scene.make_property(img.GetScalarRange(), "ct", bounds=grid.GetBounds())
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    cam = scene.make_camera(grid.GetBounds(), **scene.VIEWS["headsq"])
    rgb, _ = scene.render_window(mapper, prop, cam, (300, 300))
    assert mapper.GetNumberOfLostRays() == 0
    testing.assert_image_matches(rgb, baseline("headsq_reduced_composite"), TOLERANCE)


def test_reduced_ct_head_gradient_opacity(head_reduced):
    """The CT head with a gradient opacity ramp (flat soft tissue fades, edges stay), measured
    per mean voxel spacing as VTK's image mappers measure it."""
    img, grid = head_reduced
    lo, hi = img.GetScalarRange()
    prop = scene.make_property((lo, hi), "ct", bounds=grid.GetBounds())
    scene.set_gradient_opacity_ramp(prop, 0.3, (lo, hi))
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    mapper.SetGradientOpacitySpacing(sum(img.GetSpacing()) / 3.0)
    cam = scene.make_camera(grid.GetBounds(), **scene.VIEWS["headsq"])
    rgb, _ = scene.render_window(mapper, prop, cam, (300, 300))
    assert mapper.GetNumberOfLostRays() == 0
    testing.assert_image_matches(rgb, baseline("headsq_reduced_gradient_opacity"), TOLERANCE)


def test_reduced_ct_head_maximum_intensity(head_reduced):
    img, grid = head_reduced
    prop = scene.make_property(img.GetScalarRange(), "gray", bounds=grid.GetBounds())
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    mapper.SetBlendModeToMaximumIntensity()
    cam = scene.make_camera(grid.GetBounds(), **scene.VIEWS["headsq"])
    rgb, _ = scene.render_window(mapper, prop, cam, (300, 300))
    testing.assert_image_matches(rgb, baseline("headsq_reduced_mip"), TOLERANCE)


def test_window_and_offscreen_paths_draw_the_same_image(head_reduced):
    img, grid = head_reduced
    prop = scene.make_property(img.GetScalarRange(), "ct", bounds=grid.GetBounds())
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    cam = scene.make_camera(grid.GetBounds(), **scene.VIEWS["headsq"])
    window, _ = scene.render_window(mapper, prop, cam, (200, 160))
    offscreen, _ = scene.render_tetracast(mapper, prop, cam, (200, 160))
    import numpy as np

    # The window path draws the same pixels, quantized to 8 bits: within one level.
    assert np.abs(window - offscreen).max() <= 1.0 / 255


def test_image_sample_distance_casts_fewer_rays_and_fills_the_window(head_reduced):
    import numpy as np

    img, grid = head_reduced
    prop = scene.make_property(img.GetScalarRange(), "ct", bounds=grid.GetBounds())
    cam = scene.make_camera(grid.GetBounds(), **scene.VIEWS["headsq"])
    full = tetracast.vtkTetraRayCastMapper()
    full.SetInputData(grid)
    fine, _ = scene.render_window(full, prop, cam, (200, 200))
    coarse_mapper = tetracast.vtkTetraRayCastMapper()
    coarse_mapper.SetInputData(grid)
    coarse_mapper.SetImageSampleDistance(2.0)
    coarse, _ = scene.render_window(coarse_mapper, prop, cam, (200, 200))
    assert full.GetNumberOfRays() == 200 * 200
    assert coarse_mapper.GetNumberOfRays() == 100 * 100
    # The coarse image is the fine one at half resolution, magnified: close, not equal.
    err = 255.0 * np.sqrt(((coarse - fine) ** 2).mean())
    assert 0.0 < err < 12.0
    # ...and it covers the same pixels (no quadrant left empty).
    assert (coarse.sum(axis=2) > 0.05).sum() > 0.8 * (fine.sum(axis=2) > 0.05).sum()
