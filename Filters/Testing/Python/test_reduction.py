"""vtkAdaptiveTetrahedralReduction through VTK's pipeline: output, arrays, mesh validity, fit
quality, adaptivity, options and bad input."""

import numpy as np
import pytest
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonDataModel import vtkDataObject, vtkImageData
from vtkmodules.vtkImagingCore import vtkRTAnalyticSource

import tetracast
from tetracast import data, testing
from tetracast.report import in_range_voxel_error


image_from = testing.image_from_array


def reduce(img, **settings):
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputData(img)
    for key, value in settings.items():
        getattr(red, "Set" + key)(value)
    obs = testing.ErrorObserver(red)
    red.Update()
    return red, red.GetOutput(), obs


def sphere_image(n=33):
    ax = np.linspace(-1, 1, n)
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    h = 2.0 / (n - 1)
    return image_from(np.where(np.sqrt(x * x + y * y + z * z) < 0.6, 100.0, 0.0),
                      spacing=(h, h, h), origin=(-1.0, -1.0, -1.0))


def test_output_is_tetrahedral_grid_with_fitted_scalars_and_cell_arrays():
    src = vtkRTAnalyticSource()
    src.SetWholeExtent(0, 31, 0, 31, 0, 31)
    src.Update()
    red, out, obs = reduce(src.GetOutput(), TargetNumberOfTetrahedra=6000)
    assert not obs.errors
    assert out.IsA("vtkUnstructuredGrid")
    assert out.IsHomogeneous() and out.GetCellType(0) == 10  # VTK_TETRA
    assert 0.9 * 6000 <= out.GetNumberOfCells() <= 1.05 * 6000
    assert out.GetPointData().GetScalars().GetName() == "RTData"
    assert out.GetCellData().GetArray("RefinementLevel") is not None
    assert out.GetCellData().GetArray("LocalError") is not None
    assert 0 < red.GetRelativeRMSError() < red.GetSamplingRelativeRMSError()
    assert red.GetNumberOfLevels() > 0


def test_mesh_is_conforming_positive_and_tiles_the_box():
    img = data.load("headsq")
    red, out, obs = reduce(img, TargetNumberOfTetrahedra=20000)
    assert not obs.errors
    pts, tets = testing.grid_arrays(out)
    vol = testing.tet_volumes(pts, tets)
    assert vol.min() > 0.0
    b = img.GetBounds()
    box = (b[1] - b[0]) * (b[3] - b[2]) * (b[5] - b[4])
    assert vol.sum() == pytest.approx(box, rel=1e-9)
    faces, counts = testing.mesh_faces(tets)
    assert counts.max() == 2  # no face shared by three cells (non-manifold / overlap)
    boundary = faces[counts == 1]
    # Every boundary face lies on the box surface: no hanging vertices inside.
    on_box = np.zeros(len(boundary), dtype=bool)
    for axis in range(3):
        for bound in (b[2 * axis], b[2 * axis + 1]):
            on_box |= np.all(np.isclose(pts[boundary][:, :, axis], bound), axis=1)
    assert on_box.all()


def test_points_follow_origin_spacing_and_extent():
    values = np.random.default_rng(1).random((9, 7, 5))
    img = image_from(values, spacing=(0.5, 2.0, 3.0), origin=(10.0, -4.0, 1.0))
    img.SetExtent(2, 6, 0, 6, 1, 9)  # same number of samples, shifted extent
    _, out, obs = reduce(img, TargetNumberOfTetrahedra=500)
    assert not obs.errors
    expect = img.GetBounds()
    assert np.allclose(out.GetBounds(), expect)


def test_input_array_to_process_selects_the_array():
    img = sphere_image(17)
    other = numpy_support.numpy_to_vtk(np.linspace(0, 1, img.GetNumberOfPoints()), deep=1)
    other.SetName("ramp")
    img.GetPointData().AddArray(other)
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputData(img)
    red.SetInputArrayToProcess(0, 0, 0, vtkDataObject.FIELD_ASSOCIATION_POINTS, "ramp")
    red.SetTargetNumberOfTetrahedra(1000)
    red.Update()
    arr = red.GetOutput().GetPointData().GetScalars()
    assert arr.GetName() == "ramp"
    lo, hi = arr.GetRange()
    assert lo > -0.05 and hi < 1.05


def test_any_scalar_type():
    base = sphere_image(17).GetPointData().GetScalars()
    vals = numpy_support.vtk_to_numpy(base).reshape(17, 17, 17)
    results = []
    for dtype in (np.uint8, np.int16, np.uint16, np.int32, np.float32, np.float64):
        _, out, obs = reduce(image_from(vals.astype(dtype)), TargetNumberOfTetrahedra=2000)
        assert not obs.errors, dtype
        results.append(out.GetNumberOfCells())
    assert len(set(results)) == 1  # the same data gives the same mesh whatever its type


def test_refinement_concentrates_at_the_sphere_surface():
    _, out, _ = reduce(sphere_image(41), TargetNumberOfTetrahedra=20000)
    pts, tets = testing.grid_arrays(out)
    vol = testing.tet_volumes(pts, tets)
    centre = pts[tets].mean(axis=1)
    r = np.linalg.norm(centre, axis=1)
    near = np.abs(r - 0.6) < 0.1
    far = r > 1.0
    assert near.any() and far.any()
    assert vol[near].mean() < 0.1 * vol[far].mean()


def test_target_error_is_reached():
    src = vtkRTAnalyticSource()
    src.SetWholeExtent(0, 31, 0, 31, 0, 31)
    src.Update()
    red, out, obs = reduce(src.GetOutput(), TargetRelativeError=0.02)
    assert not obs.errors
    assert red.GetRelativeRMSError() <= 0.02
    coarse, _, _ = reduce(src.GetOutput(), TargetRelativeError=0.05)
    assert coarse.GetOutput().GetNumberOfCells() < out.GetNumberOfCells()


def test_error_target_search_meets_the_target_with_far_fewer_cells():
    # Refining until the fit meets the target and then optimising that mesh (SearchErrorTarget
    # off) ends far below the target with several times the cells (measured: 145,923 cells at
    # 0.0079 for 0.02); the search returns about the count that the target needs (31,601 cells
    # at 0.0187).
    img = data.load("headsq")
    on, out_on, obs_on = reduce(img, TargetRelativeError=0.02)
    off, out_off, obs_off = reduce(img, TargetRelativeError=0.02, SearchErrorTarget=False)
    assert not obs_on.errors and not obs_on.warnings, obs_on.warnings
    assert not obs_off.errors
    assert 0.6 * 0.02 < on.GetRelativeRMSError() <= 0.02
    assert off.GetRelativeRMSError() <= 0.02
    assert out_on.GetNumberOfCells() < 0.4 * out_off.GetNumberOfCells()
    assert 1 <= on.GetNumberOfErrorTargetReductions() <= 6
    assert off.GetNumberOfErrorTargetReductions() == 0
    assert on.GetSearchErrorTarget() and "SearchErrorTarget: On" in str(on)
    pts, tets = testing.grid_arrays(out_on)
    assert testing.tet_volumes(pts, tets).min() > 0.0


@pytest.mark.parametrize("strategy", [0, 1])
def test_omit_empty_cells_keeps_the_target_count_in_a_smaller_region(strategy):
    img = sphere_image(33)
    _, full, _ = reduce(img, TargetNumberOfTetrahedra=8000, MeshingStrategy=strategy)
    red, kept, obs = reduce(img, TargetNumberOfTetrahedra=8000, MeshingStrategy=strategy,
                            OmitEmptyCells=True, KeepRange=(1.0, 1e300))
    assert not obs.errors
    # The count target counts the kept cells (the dropped ones do not use up the target). The
    # flips and the relocation then move faces onto the sphere, so that fewer cells reach into
    # the kept range: 7236 (bisection) and 7195 (TetGen) here; 5483 and 4901 when the target
    # counted the dropped cells too.
    assert 0.85 * 8000 <= kept.GetNumberOfCells() <= 1.02 * 8000
    pts, tets = testing.grid_arrays(kept)
    vol = testing.tet_volumes(pts, tets)
    assert vol.min() > 0
    _, counts = testing.mesh_faces(tets)
    assert counts.max() == 2
    # A smaller region than the box, which still covers the sphere.
    fpts, ftets = testing.grid_arrays(full)
    assert vol.sum() < 0.5 * testing.tet_volumes(fpts, ftets).sum()
    b = kept.GetBounds()
    assert b[0] <= -0.6 and b[1] >= 0.6


@pytest.mark.parametrize("settings", [{"FitMethod": 1}, {"FitDrivenRefinement": False}])
def test_omit_empty_cells_with_other_fit_settings(settings):
    img = sphere_image(33)
    red, kept, obs = reduce(img, TargetNumberOfTetrahedra=6000, OmitEmptyCells=True,
                            KeepRange=(1.0, 1e300), **settings)
    assert not obs.errors
    n = kept.GetNumberOfCells()
    # Sampling: counted with the L2 values, kept by the sampled ones, which reach into the
    # range at more cells next to the sphere's step (6519 here). Local estimator: it finds the
    # remaining cells of this binary sphere exact before the target, and says so.
    assert n <= 1.1 * 6000
    assert n >= 0.85 * 6000 or any("before reaching" in w for w in obs.warnings), (n, obs.warnings)
    pts, tets = testing.grid_arrays(kept)
    assert testing.tet_volumes(pts, tets).min() > 0


def test_omit_empty_cells_with_sampling_local_estimator_and_error_target():
    # Sampled values, no fit-driven refinement, an error target and the collapses: the values
    # of the mesh before the collapses are the sampled ones (this crashed once).
    img = sphere_image(33)
    red, kept, obs = reduce(img, TargetNumberOfTetrahedra=20000, TargetRelativeError=0.2,
                            FitDrivenRefinement=False, FitMethod=1, OmitEmptyCells=True,
                            KeepRange=(1.0, 1e300))
    assert not obs.errors and kept.GetNumberOfCells() > 0
    pts, tets = testing.grid_arrays(kept)
    assert testing.tet_volumes(pts, tets).min() > 0


def test_omit_empty_cells_meets_an_error_target_over_the_kept_voxels():
    # The error is reported over the voxels of the kept cells, and the target is now checked
    # over the same voxels (it was checked over all of them: 0.0410 for a 0.04 target, 13.7k
    # cells, with a warning; now 0.0187 with 65.6k cells, as without OmitEmptyCells the passes
    # after the refinement take the error well below the target).
    img = data.load("headsq")
    r = img.GetPointData().GetScalars().GetRange()
    red, kept, obs = reduce(img, TargetRelativeError=0.04, OmitEmptyCells=True,
                            KeepRange=(r[0] + 0.2 * (r[1] - r[0]), 1e300))
    assert not obs.errors and not obs.warnings, obs.warnings
    assert 0.0 < red.GetRelativeRMSError() <= 0.04
    # On the binary sphere the refinement runs out of cells to refine before the target (every
    # cell at the finest useful level), but the returned mesh meets it (0.0031 for 0.05): no
    # warning then (one used to say the target was not reached).
    red, kept, obs = reduce(sphere_image(33), TargetRelativeError=0.05, OmitEmptyCells=True,
                            KeepRange=(1.0, 1e300))
    assert not obs.errors and not obs.warnings, obs.warnings
    assert 0.0 < red.GetRelativeRMSError() <= 0.05


def test_omit_empty_cells_spends_the_cells_on_the_kept_region():
    # The CT head without the air around it: at the same count the kept region gets finer
    # cells than in the full box, so the data of interest is approximated better. Measured:
    # in-range RMS 0.0282 kept against 0.0305 full at 25k (before the count target counted
    # kept cells, the kept mesh had 21.7k cells and 0.0302).
    img = data.load("headsq")
    r = img.GetPointData().GetScalars().GetRange()
    lo = r[0] + 0.2 * (r[1] - r[0])
    _, full, _ = reduce(img, TargetNumberOfTetrahedra=25000)
    red, kept, obs = reduce(img, TargetNumberOfTetrahedra=25000, OmitEmptyCells=True,
                            KeepRange=(lo, 1e300))
    assert not obs.errors
    assert 0.95 * 25000 <= kept.GetNumberOfCells() <= 1.01 * 25000
    rms_kept, uncovered = in_range_voxel_error(img, kept, lo)
    rms_full, _ = in_range_voxel_error(img, full, lo)
    assert uncovered == 0
    assert rms_kept < 0.95 * rms_full


def test_tetgen_strategy_gives_a_valid_fitted_mesh():
    img = data.load("ironProt")
    red, out, obs = reduce(img, TargetNumberOfTetrahedra=10000, MeshingStrategy=1)
    assert not obs.errors
    pts, tets = testing.grid_arrays(out)
    assert testing.tet_volumes(pts, tets).min() > 0
    _, counts = testing.mesh_faces(tets)
    assert counts.max() == 2
    assert 0.8 * 10000 < out.GetNumberOfCells() < 1.2 * 10000
    assert 0 < red.GetRelativeRMSError() < red.GetSamplingRelativeRMSError()


def test_l2_fit_beats_sampling_on_real_data():
    img = data.load("brainsmall")
    l2, _, _ = reduce(img, TargetNumberOfTetrahedra=30000)
    smp, _, _ = reduce(img, TargetNumberOfTetrahedra=30000, FitMethod=1)
    assert l2.GetRelativeRMSError() < smp.GetRelativeRMSError()
    assert smp.GetRelativeRMSError() == pytest.approx(l2.GetSamplingRelativeRMSError(), rel=0.2)


@pytest.mark.parametrize("case", ["empty", "flat2d", "thin", "multicomponent", "cellscalars"])
def test_bad_input_gives_a_clear_error_and_no_output(case):
    if case == "empty":
        img = vtkImageData()
    elif case == "flat2d":
        img = image_from(np.ones((1, 8, 8)))
    elif case == "thin":
        img = image_from(np.ones((8, 1, 8)))
    elif case == "multicomponent":
        img = vtkImageData()
        img.SetDimensions(4, 4, 4)
        arr = numpy_support.numpy_to_vtk(np.ones((64, 3)), deep=1)
        arr.SetName("v")
        img.GetPointData().SetScalars(arr)
    else:
        # Cell data of an image two points thick: one cell centre along that axis.
        img = vtkImageData()
        img.SetDimensions(4, 4, 2)
        arr = numpy_support.numpy_to_vtk(np.ones(9), deep=1)
        arr.SetName("c")
        img.GetCellData().SetScalars(arr)
        red = tetracast.vtkAdaptiveTetrahedralReduction()
        red.SetInputData(img)
        red.SetInputArrayToProcess(0, 0, 0, vtkDataObject.FIELD_ASSOCIATION_CELLS, "c")
        obs = testing.ErrorObserver(red)
        red.Update()
        assert obs.errors and "3 x 3 x 1 samples" in obs.errors[0], obs.errors
        assert red.GetOutput().GetNumberOfCells() == 0
        return
    _, out, obs = reduce(img, TargetNumberOfTetrahedra=100)
    assert obs.errors, case
    assert out.GetNumberOfCells() == 0


def test_nan_and_constant_data_give_finite_results():
    vals = np.full((9, 9, 9), 5.0)
    _, out, obs = reduce(image_from(vals), TargetNumberOfTetrahedra=1000)
    assert not obs.errors
    fitted = numpy_support.vtk_to_numpy(out.GetPointData().GetScalars())
    assert np.allclose(fitted, 5.0)
    vals = np.random.default_rng(2).random((9, 9, 9)) * 1e30
    vals[3, 4, 5] = np.nan
    vals[1, 1, 1] = np.inf
    red, out, obs = reduce(image_from(vals), TargetNumberOfTetrahedra=1000)
    assert not obs.errors
    fitted = numpy_support.vtk_to_numpy(out.GetPointData().GetScalars())
    assert np.isfinite(fitted).all()
    assert np.isfinite(red.GetRelativeRMSError())


def test_progress_events_reach_one():
    seen = []
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputData(sphere_image(25))
    red.SetTargetNumberOfTetrahedra(5000)
    red.AddObserver("ProgressEvent", lambda o, e: seen.append(o.GetProgress()))
    red.Update()
    assert len(seen) >= 3
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0)


def test_edge_flips_lower_the_error_without_more_cells():
    img = sphere_image(33)
    red0, out0, _ = reduce(img, TargetNumberOfTetrahedra=6000, FlipRounds=0,
                           OptimizationSweeps=0)
    red3, out3, obs = reduce(img, TargetNumberOfTetrahedra=6000, FlipRounds=3,
                             OptimizationSweeps=0)
    assert not obs.errors
    assert tetracast.vtkAdaptiveTetrahedralReduction().GetFlipRounds() == 3
    assert "FlipRounds: 3" in str(red3)
    assert out3.GetNumberOfCells() <= max(6000, out0.GetNumberOfCells())
    assert red3.GetRelativeRMSError() < 0.95 * red0.GetRelativeRMSError()
    pts, tets = testing.grid_arrays(out3)
    assert testing.tet_volumes(pts, tets).min() > 0.0
    # Same vertices, other cells.
    pts0, tets0 = testing.grid_arrays(out0)
    assert np.array_equal(np.sort(pts0, axis=0), np.sort(pts, axis=0))
    assert not np.array_equal(np.sort(np.sort(tets0, axis=1), axis=0),
                              np.sort(np.sort(tets, axis=1), axis=0))
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetFlipRounds(-2)
    assert red.GetFlipRounds() == 0


def test_edge_collapses_lower_the_error_at_the_same_count():
    img = sphere_image(33)
    # Without flips and relocation, so that the collapses are measured alone.
    red0, out0, _ = reduce(img, TargetNumberOfTetrahedra=6000, FlipRounds=0,
                           OptimizationSweeps=0, CoarseningFraction=0.0)
    red5, out5, obs = reduce(img, TargetNumberOfTetrahedra=6000, FlipRounds=0,
                             OptimizationSweeps=0)
    assert not obs.errors
    assert tetracast.vtkAdaptiveTetrahedralReduction().GetCoarseningFraction() == 0.5
    assert "CoarseningFraction: 0.5" in str(red5)
    assert red0.GetNumberOfCollapses() == 0 and red5.GetNumberOfCollapses() > 0
    assert 0.98 * 6000 <= out5.GetNumberOfCells() <= 6000
    assert red5.GetRelativeRMSError() < 0.95 * red0.GetRelativeRMSError()
    pts, tets = testing.grid_arrays(out5)
    assert testing.tet_volumes(pts, tets).min() > 0.0
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetCoarseningFraction(-2.0)
    assert red.GetCoarseningFraction() == 0.0
    red.SetCoarseningFraction(9.0)
    assert red.GetCoarseningFraction() == 1.0


def min_dihedral_degrees(grid):
    """The smallest dihedral angle of the grid's tetrahedra (vtkMeshQuality)."""
    from vtkmodules.vtkFiltersVerdict import vtkMeshQuality

    mq = vtkMeshQuality()
    mq.SetInputData(grid)
    mq.SetTetQualityMeasureToMinAngle()
    mq.Update()
    return numpy_support.vtk_to_numpy(mq.GetOutput().GetCellData().GetArray("Quality")).min()


def test_quality_fraction_trades_cell_shape_for_error():
    img = sphere_image(33)
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    assert red.GetQualityFraction() == 0.1
    assert "QualityFraction: 0.1" in str(red)
    red.SetQualityFraction(0.0)
    assert red.GetQualityFraction() == 0.01
    red.SetQualityFraction(3.0)
    assert red.GetQualityFraction() == 1.0
    results = {}
    for fraction in (0.1, 0.5):
        r, out, obs = reduce(img, TargetNumberOfTetrahedra=6000, QualityFraction=fraction)
        assert not obs.errors
        pts, tets = testing.grid_arrays(out)
        assert testing.tet_volumes(pts, tets).min() > 0.0
        results[fraction] = (r.GetRelativeRMSError(), min_dihedral_degrees(out))
    # Half the bisection cells' quality (their smallest dihedral angle is 35.3 degrees on a
    # cubic grid) bounds the angles from below by about 17 degrees (measured 20.7); a tenth, by
    # about 3.3 degrees (measured 4.1), lets the cells follow the sphere's surface more closely,
    # at a lower error (measured 0.0258 against 0.0438).
    assert results[0.5][1] > 15.0
    assert results[0.1][1] > 2.5
    assert results[0.1][1] < results[0.5][1]
    assert results[0.1][0] < 0.9 * results[0.5][0]


def test_vertex_relocation_lowers_the_error_at_the_same_cells():
    img = sphere_image(33)
    # Without flips: with them, a pass of flips precedes every sweep, and flips may change the
    # count (never past the target).
    red0, out0, _ = reduce(img, TargetNumberOfTetrahedra=6000, OptimizationSweeps=0,
                           FlipRounds=0)
    red2, out2, obs = reduce(img, TargetNumberOfTetrahedra=6000, OptimizationSweeps=2,
                             FlipRounds=0)
    assert not obs.errors
    assert tetracast.vtkAdaptiveTetrahedralReduction().GetOptimizationSweeps() == 2
    assert "OptimizationSweeps: 2" in str(red2)
    assert out2.GetNumberOfCells() == out0.GetNumberOfCells()
    assert red2.GetRelativeRMSError() < 0.8 * red0.GetRelativeRMSError()
    pts, tets = testing.grid_arrays(out2)
    assert testing.tet_volumes(pts, tets).min() > 0.0
    moved = testing.grid_arrays(out0)[0]
    assert not np.array_equal(np.sort(moved, axis=0), np.sort(pts, axis=0))


def test_optimization_tolerance_ends_the_passes_of_flips_and_relocation():
    img = sphere_image(33)
    assert tetracast.vtkAdaptiveTetrahedralReduction().GetOptimizationTolerance() == 0.15
    red_all, out_all, obs = reduce(img, TargetNumberOfTetrahedra=6000, OptimizationSweeps=3,
                                   OptimizationTolerance=0.0)
    red_one, out_one, _ = reduce(img, TargetNumberOfTetrahedra=6000, OptimizationSweeps=3,
                                 OptimizationTolerance=1.0)
    assert not obs.errors
    assert red_all.GetNumberOfOptimizationPasses() == 3
    assert red_one.GetNumberOfOptimizationPasses() == 1
    assert "OptimizationTolerance: 1" in str(red_one)
    assert red_all.GetRelativeRMSError() < red_one.GetRelativeRMSError()
    assert testing.tet_volumes(*testing.grid_arrays(out_one)).min() > 0.0
    # Clamped like every VTK setting.
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetOptimizationTolerance(7.0)
    assert red.GetOptimizationTolerance() == 1.0


@pytest.mark.parametrize("select", ["by_name", "active"])
def test_cell_data_is_reduced_as_samples_at_the_cell_centres(select):
    """An image's cell array (voxels as cells, as from vtkPointDataToCellData or a cell-centred
    export): each value is a sample at its cell's centre, so the result is that of the point
    image of those samples (half a spacing inside the box, one sample fewer per axis)."""
    n = (14, 12, 10)
    rng = np.random.default_rng(3)
    values = rng.random((n[2] - 1, n[1] - 1, n[0] - 1)) + np.linspace(0, 4, n[0] - 1)
    cells = vtkImageData()
    cells.SetDimensions(*n)
    cells.SetSpacing(0.5, 1.0, 2.0)
    cells.SetOrigin(1.0, -2.0, 3.0)
    arr = numpy_support.numpy_to_vtk(values.ravel(), deep=1)
    arr.SetName("density")
    cells.GetCellData().SetScalars(arr)
    centres = image_from(values, spacing=(0.5, 1.0, 2.0), origin=(1.25, -1.5, 4.0),
                         name="density")
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputData(cells)
    if select == "by_name":
        red.SetInputArrayToProcess(0, 0, 0, vtkDataObject.FIELD_ASSOCIATION_CELLS, "density")
    red.SetTargetNumberOfTetrahedra(1500)
    obs = testing.ErrorObserver(red)
    red.Update()
    assert not obs.errors
    _, expected, _ = reduce(centres, TargetNumberOfTetrahedra=1500)
    out = red.GetOutput()
    assert out.GetNumberOfCells() == expected.GetNumberOfCells() > 0
    pts, tets = testing.grid_arrays(out)
    pts0, tets0 = testing.grid_arrays(expected)
    np.testing.assert_allclose(pts, pts0, atol=1e-12)
    assert np.array_equal(tets, tets0)
    fitted = numpy_support.vtk_to_numpy(out.GetPointData().GetArray("density"))
    np.testing.assert_array_equal(fitted, numpy_support.vtk_to_numpy(
        expected.GetPointData().GetArray("density")))
    b = out.GetBounds()
    assert b[0] == pytest.approx(1.25) and b[1] == pytest.approx(1.0 + 0.5 * 12.5)


def test_cell_data_of_an_image_piece_warns_about_the_gap_between_pieces():
    from vtkmodules.vtkFiltersCore import vtkPointDataToCellData

    src = vtkRTAnalyticSource()
    src.SetWholeExtent(0, 15, 0, 15, 0, 15)
    p2c = vtkPointDataToCellData()
    p2c.SetInputConnection(src.GetOutputPort())
    p2c.PassPointDataOff()
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputConnection(p2c.GetOutputPort())
    red.SetTargetNumberOfTetrahedra(500)
    obs = testing.ErrorObserver(red)
    red.Update()
    assert not obs.errors and not obs.warnings and red.GetOutput().GetNumberOfCells() > 0
    red.UpdatePiece(0, 2, 0)
    assert not obs.errors and red.GetOutput().GetNumberOfCells() > 0
    assert any("gap" in w for w in obs.warnings), obs.warnings


@pytest.mark.parametrize("backend", ["TBB", "STDThread"])
def test_out_of_memory_is_an_error_not_an_abort(backend):
    # 128^3 needs a few hundred MB; 100 MB more than the process has at the start cannot do.
    # Before the fix the bad_alloc left the core (or a worker thread) and aborted the process.
    code, out = testing.run_with_memory_limit("""
from vtkmodules.vtkImagingCore import vtkRTAnalyticSource
src = vtkRTAnalyticSource()
src.SetWholeExtent(0, 127, 0, 127, 0, 127)
src.Update()
red = tetracast.vtkAdaptiveTetrahedralReduction()
red.SetInputData(src.GetOutput())
red.SetTargetNumberOfTetrahedra(200000)
obs = testing.ErrorObserver(red)
limit_memory()
red.Update()
print("cells", red.GetOutput().GetNumberOfCells())
print("errors", obs.errors)
""", 100, backend)
    if "backend unavailable" in out:
        pytest.skip("vtkSMPTools has no %s backend here" % backend)
    assert code == 0, out[-2000:]
    assert "cells 0" in out and "out of memory" in out, out[-2000:]
