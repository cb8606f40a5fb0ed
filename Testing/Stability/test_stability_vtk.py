"""Stability cases through VTK (issue 7): vtkAdaptiveTetrahedralReduction and
vtkTetraRayCastMapper on float vs double arrays, NaN/Inf input, huge value ranges, image data
far from the origin and anisotropic spacing 1:1000. Each test states its invariant."""

import numpy as np
import pytest
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPiecewiseFunction
from vtkmodules.vtkRenderingCore import vtkColorTransferFunction, vtkVolumeProperty

import tetracast
from tetracast import scene, testing


image_from = testing.image_from_array


def smooth_values(n=(17, 15, 13)):
    z, y, x = np.meshgrid(*(np.linspace(0, 1, k) for k in n[::-1]), indexing="ij")
    return np.sin(3 * x) * np.cos(2 * y) + z


def reduce(img, **settings):
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputData(img)
    red.SetInputArrayToProcess(0, 0, 0, 0, "f")
    for key, value in settings.items():
        getattr(red, "Set" + key)(value)
    obs = testing.ErrorObserver(red)
    red.Update()
    return red.GetOutput(), obs


def check_mesh(grid, lo, hi):
    """Conforming, positively oriented, tiling the box [lo, hi]; finite values."""
    pts, tets = testing.grid_arrays(grid)
    assert len(tets) > 0
    assert np.all(np.isfinite(pts))
    vals = numpy_support.vtk_to_numpy(grid.GetPointData().GetScalars())
    assert np.all(np.isfinite(vals))
    vol = testing.tet_volumes(pts, tets)
    assert np.all(vol > 0)
    box = np.prod(np.asarray(hi) - np.asarray(lo))
    assert abs(vol.sum() - box) <= 1e-9 * box
    faces, counts = testing.mesh_faces(tets)
    assert counts.max() <= 2
    # unshared faces lie on the box surface (no hanging vertices inside)
    tol = 1e-9 * (np.asarray(hi) - np.asarray(lo))
    bf = pts[faces[counts == 1]]  # (nf, 3, 3)
    on = np.zeros(len(bf), dtype=bool)
    for a in range(3):
        for plane in (lo[a], hi[a]):
            on |= np.all(np.abs(bf[:, :, a] - plane) <= tol[a], axis=1)
    assert np.all(on)


def property_for(lo, hi, unit):
    prop = vtkVolumeProperty()
    ctf = vtkColorTransferFunction()
    ctf.AddRGBPoint(lo, 0.1, 0.2, 1.0)
    ctf.AddRGBPoint(hi, 1.0, 0.6, 0.1)
    pwf = vtkPiecewiseFunction()
    pwf.AddPoint(lo, 0.0)
    pwf.AddPoint(lo + 0.5 * (hi - lo), 0.6)
    pwf.AddPoint(hi, 0.2)
    prop.SetColor(ctf)
    prop.SetScalarOpacity(pwf)
    prop.SetScalarOpacityUnitDistance(unit)
    return prop


def render(grid, prop, camera, size=(40, 40)):
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    mapper.SetEarlyRayTerminationThreshold(1.0)
    obs = testing.ErrorObserver(mapper)
    out = vtkImageData()
    ok = mapper.RenderToImage(camera, scene.make_volume(mapper, prop), size[0], size[1], out)
    assert ok and not obs.errors, obs.errors
    rgba = scene.image_to_numpy(out)
    assert np.all(np.isfinite(rgba)) and rgba.min() >= 0.0 and rgba[..., 3].max() <= 1.0
    return rgba, mapper


def test_float_and_double_arrays_give_the_same_image():
    """Invariant: a grid with float32 points/scalars renders like the same grid in float64
    within float rounding (1e-5), and the reduction of a float32 and a float64 image of the
    same (float-representable) values is identical."""
    grid = testing.kuhn_grid(5, field=lambda x, y, z: x + 2 * y + 3 * z)
    pts, tets = testing.grid_arrays(grid)
    vals = numpy_support.vtk_to_numpy(grid.GetPointData().GetScalars())
    pts32 = pts.astype(np.float32)
    vals32 = vals.astype(np.float32)
    g64 = testing.make_grid(pts32.astype(np.float64), tets, vals32.astype(np.float64))
    g32 = testing.make_grid(pts32.astype(np.float64), tets)
    p = vtkPoints()
    p.SetData(numpy_support.numpy_to_vtk(pts32, deep=1))
    g32.SetPoints(p)
    arr = numpy_support.numpy_to_vtk(vals32, deep=1)
    arr.SetName("scalars")
    g32.GetPointData().SetScalars(arr)
    prop = property_for(0.0, 6.0, 0.2)
    cam = scene.make_camera(g64.GetBounds(), azimuth=35, elevation=25)
    a, m64 = render(g64, prop, cam)
    b, m32 = render(g32, prop, cam)
    assert np.max(np.abs(a - b)) <= 1e-5
    assert m64.GetNumberOfLostRays() == 0 and m32.GetNumberOfLostRays() == 0

    v = smooth_values().astype(np.float32)
    out32, o32 = reduce(image_from(v), TargetNumberOfTetrahedra=3000)
    out64, o64 = reduce(image_from(v.astype(np.float64)), TargetNumberOfTetrahedra=3000)
    assert not o32.errors and not o64.errors
    p32, t32 = testing.grid_arrays(out32)
    p64, t64 = testing.grid_arrays(out64)
    assert np.array_equal(t32, t64) and np.array_equal(p32, p64)


@pytest.mark.parametrize("special", ["nan", "inf", "mixed", "all_but_8_nan"])
def test_nan_inf_voxels_reduce_to_a_valid_mesh_and_render_finite(special):
    """Invariant: NaN/Inf voxels are ignored (warning), the mesh is conforming with finite
    values, and it renders finite with no lost rays; an all-NaN image is a clear error."""
    v = smooth_values()
    flat = v.ravel()
    if special == "nan":
        flat[::5] = np.nan
    elif special == "inf":
        flat[::5] = np.inf
    elif special == "mixed":
        flat[::3] = np.nan
        flat[1::7] = -np.inf
        flat[2::11] = np.inf
    else:
        flat[8:] = np.nan
    out, obs = reduce(image_from(v), TargetNumberOfTetrahedra=2000)
    assert not obs.errors
    check_mesh(out, (0, 0, 0), (16, 14, 12))
    vals = numpy_support.vtk_to_numpy(out.GetPointData().GetScalars())
    lo, hi = float(vals.min()), float(vals.max())
    rgba, mapper = render(out, property_for(lo, max(hi, lo + 1), 1.0),
                          scene.make_camera(out.GetBounds()))
    assert mapper.GetNumberOfLostRays() == 0
    v[...] = np.nan
    _, obs = reduce(image_from(v), TargetNumberOfTetrahedra=2000)
    assert obs.errors


@pytest.mark.parametrize("scale,exact", [
    (2.0 ** 100, True), (2.0 ** -100, True), (1e30, False), (1e-30, False), (3e38, False)])
def test_huge_and_tiny_value_ranges(scale, exact):
    """Invariant: the reduction works on the normalised range, so values scaled by a power of
    two (2^100 ~ 1.3e30, 2^-100 ~ 7.9e-31: exact in binary) give the identical mesh and exactly
    scaled fitted values, and the image with an equally scaled transfer function equals the
    unscaled one (1e-4). Decimal scalings (1e30, 1e-30) and a range up to +-3e38 (near FLT_MAX)
    round every voxel differently (float32), which may move a near-tie refinement decision: the
    mesh must stay finite and conforming with the cell count within 1 %, the image within 2/255.
    (An earlier version compared 1e-30-scaled float32 data with unscaled float64 data and
    blamed the 2.1e-3 difference on the mapper; the mapper is exact under scaling, see
    test_mapper_is_exact_under_value_scaling.)"""
    v = smooth_values().astype(np.float32).astype(np.float64)
    base, _ = reduce(image_from(v.astype(np.float32)), TargetNumberOfTetrahedra=2000)
    vs = v / np.abs(v).max() * scale if scale > 1e37 else v * scale
    out, obs = reduce(image_from(vs.astype(np.float32)), TargetNumberOfTetrahedra=2000)
    assert not obs.errors
    check_mesh(out, (0, 0, 0), (16, 14, 12))
    vals = numpy_support.vtk_to_numpy(out.GetPointData().GetScalars()).astype(np.float64)
    err = numpy_support.vtk_to_numpy(out.GetCellData().GetArray("LocalError"))
    assert np.all(np.isfinite(vals)) and np.all(np.isfinite(err))
    bvals = numpy_support.vtk_to_numpy(base.GetPointData().GetScalars()).astype(np.float64)
    factor = (scale / np.abs(v).max()) if scale > 1e37 else scale
    if exact:
        pb, tb = testing.grid_arrays(base)
        po, to = testing.grid_arrays(out)
        assert np.array_equal(tb, to) and np.array_equal(pb, po)
        assert np.max(np.abs(vals / factor - bvals)) <= 1e-6 * np.abs(bvals).max()
    else:
        assert abs(out.GetNumberOfCells() - base.GetNumberOfCells()) <= 0.01 * base.GetNumberOfCells()
    cam = scene.make_camera(out.GetBounds(), azimuth=20, elevation=30)
    lo, hi = float(bvals.min()), float(bvals.max())
    a, _ = render(base, property_for(lo, hi, 2.0), cam)
    b, _ = render(out, property_for(lo * factor, hi * factor, 2.0), cam)
    assert np.max(np.abs(a - b)) <= (1e-4 if exact else 2.0 / 255)


@pytest.mark.parametrize("scale", [1e-300, 1e-30, 1e30, 1e300])
def test_mapper_is_exact_under_value_scaling(scale):
    """Invariant: the same mesh with its scalars and its transfer function scaled alike renders
    the identical image (the mapper has no absolute value tolerance)."""
    base, _ = reduce(image_from(smooth_values()), TargetNumberOfTetrahedra=2000)
    bv = numpy_support.vtk_to_numpy(base.GetPointData().GetScalars()).astype(np.float64)
    scaled = base.NewInstance()
    scaled.DeepCopy(base)
    arr = numpy_support.numpy_to_vtk(bv * scale, deep=1)
    arr.SetName(base.GetPointData().GetScalars().GetName())
    scaled.GetPointData().SetScalars(arr)
    cam = scene.make_camera(base.GetBounds(), azimuth=20, elevation=30)
    lo, hi = float(bv.min()), float(bv.max())
    a, _ = render(base, property_for(lo, hi, 2.0), cam)
    b, _ = render(scaled, property_for(lo * scale, hi * scale, 2.0), cam)
    assert np.max(np.abs(a - b)) <= 1e-6


def test_image_translated_by_1e6_reduces_and_renders_the_same():
    """Invariant: origin 1e6 gives the same mesh (shifted) and the same image (1e-5) with the
    camera shifted alike; no lost rays."""
    v = smooth_values()
    base, _ = reduce(image_from(v), TargetNumberOfTetrahedra=2000)
    far, obs = reduce(image_from(v, origin=(1e6, 1e6, 1e6)), TargetNumberOfTetrahedra=2000)
    assert not obs.errors
    check_mesh(far, (1e6, 1e6, 1e6), (1e6 + 16, 1e6 + 14, 1e6 + 12))
    pb, tb = testing.grid_arrays(base)
    pf, tf = testing.grid_arrays(far)
    assert np.array_equal(tb, tf)
    assert np.max(np.abs(pf - 1e6 - pb)) <= 1e-9
    vals = numpy_support.vtk_to_numpy(base.GetPointData().GetScalars())
    prop = property_for(float(vals.min()), float(vals.max()), 2.0)
    cam_b = scene.make_camera(base.GetBounds(), azimuth=40, elevation=15)
    cam_f = scene.make_camera(far.GetBounds(), azimuth=40, elevation=15)
    a, _ = render(base, prop, cam_b)
    b, mapper = render(far, prop, cam_f)
    assert mapper.GetNumberOfLostRays() == 0
    assert np.max(np.abs(a - b)) <= 1e-5


def test_anisotropic_spacing_1_to_1000_through_filter_and_mapper():
    """Invariant: spacing (1, 1, 1000) and (1000, 1, 1) give conforming meshes of the box whose
    coarse blocks are about cubic in world space, finite fits, and render with no lost rays."""
    v = smooth_values((17, 15, 5))
    # Cameras look down the long axis from just beyond its end (a 16 x 14 cross-section would
    # cover less than a pixel from a camera that fits the whole column).
    from vtkmodules.vtkRenderingCore import vtkCamera
    for spacing, hi, pos, focal, up in (
            ((1.0, 1.0, 1000.0), (16, 14, 4000), (8, 7, 4050), (8.3, 7.2, 2000), (0, 1, 0)),
            ((1000.0, 1.0, 1.0), (16000, 14, 4), (16050, 7, 2), (8000, 7.2, 2.1), (0, 0, 1))):
        out, obs = reduce(image_from(v, spacing=spacing), TargetNumberOfTetrahedra=3000)
        assert not obs.errors
        check_mesh(out, (0, 0, 0), hi)
        vals = numpy_support.vtk_to_numpy(out.GetPointData().GetScalars())
        b = out.GetBounds()
        prop = property_for(float(vals.min()), float(vals.max()),
                            0.05 * max(b[1] - b[0], b[3] - b[2], b[5] - b[4]))
        cam = vtkCamera()
        cam.SetPosition(*pos)
        cam.SetFocalPoint(*focal)
        cam.SetViewUp(*up)
        cam.SetViewAngle(30.0)
        cam.SetClippingRange(1.0, 20000.0)
        rgba, mapper = render(out, prop, cam)
        assert mapper.GetNumberOfLostRays() == 0
        assert rgba[..., 3].max() > 0.05


def random_case(rng):
    """A random image (a 3-D one, or one axis of 1 voxel) and filter settings for
    test_random_option_combinations."""
    flat_axis = rng.random() < 0.15
    dims = [int(rng.choice([2, 3, 5, 8, 13, 21])) for _ in range(3)]
    if flat_axis:
        dims[int(rng.integers(0, 3))] = 1
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, d) for d in dims[::-1]), indexing="ij")
    kind = int(rng.integers(0, 5))
    if kind == 0:
        v = rng.normal(size=x.shape)
    elif kind == 1:
        v = (x * x + y * y + z * z < rng.uniform(0.1, 1.0)).astype(float) * rng.uniform(1, 1e6)
    elif kind == 2:
        v = np.full(x.shape, rng.uniform(-1e3, 1e3))
    elif kind == 3:
        v = x + 2 * y - z
    else:
        v = np.zeros(x.shape)
        v.flat[rng.integers(0, v.size, size=max(1, v.size // 50))] = rng.uniform(-1e30, 1e30)
    if rng.random() < 0.2:
        v.flat[rng.integers(0, v.size, size=max(1, v.size // 10))] = np.nan
        v.flat[0] = 0.0  # never all NaN (its own test)
    dtype = [np.uint8, np.int16, np.float32, np.float64][int(rng.integers(0, 4))]
    if np.issubdtype(dtype, np.integer):
        finite = np.nan_to_num(v, nan=0.0)
        lo, hi = finite.min(), finite.max()
        v = ((finite - lo) / (hi - lo if hi > lo else 1.0) * 200).astype(dtype)
    else:
        v = v.astype(dtype)
    spacing = [float(rng.choice([0.5, 1.0, 3.0]))] * 3
    if rng.random() < 0.3:
        spacing = [float(rng.choice([1e-3, 1.0, 1e3])) for _ in range(3)]
    settings = {}
    r = rng.random()
    if r < 0.45:
        settings["TargetNumberOfTetrahedra"] = int(rng.choice([1, 10, 100, 1000, 5000, 10 ** 9]))
    elif r < 0.8:
        settings["TargetRelativeError"] = float(rng.choice([1e-6, 1e-3, 0.02, 0.5]))
    else:
        settings["TargetNumberOfTetrahedra"] = int(rng.choice([50, 2000]))
        settings["TargetRelativeError"] = float(rng.choice([1e-3, 0.05]))
    for key, p, choices in (
            ("MeshingStrategy", 0.3, [1]), ("FitMethod", 0.3, [1]), ("OmitEmptyCells", 0.3, [True]),
            ("OptimizationSweeps", 0.2, [0, 1, 3]), ("FlipRounds", 0.2, [0, 1]),
            ("CoarseningFraction", 0.2, [0.0, 1.0]), ("QualityFraction", 0.2, [0.01, 1.0]),
            ("MaximumLevel", 0.1, [0, 1, 3]), ("FitDrivenRefinement", 0.15, [False]),
            ("SearchErrorTarget", 0.15, [False]), ("OptimizationTolerance", 0.15, [0.0, 1.0]),
            ("FitRegularization", 0.15, [0.0, 1.0]), ("OptimizationVoxelStride", 0.3, [2, 4])):
        if rng.random() < p:
            settings[key] = choices[int(rng.integers(0, len(choices)))]
    return v, spacing, settings, flat_axis


def test_random_option_combinations():
    """Invariant, for 120 seeded random images (noise, a step sphere, constant, a ramp, sparse
    spikes up to 1e30, NaN voxels, four scalar types, anisotropic spacing) and random
    combinations of every filter setting (strategy, fit, omission with a keep range, passes,
    flips, collapses, quality, levels, error target search, regularization, the passes'
    voxel sublattice): an image with an
    axis of one voxel is a clear error with no cells; any other gives a conforming mesh with
    positive volumes, at most two cells per face and finite values under the input's array
    name, tiling the box unless empty cells are omitted, no more cells than a count target
    allows (1.1x + 64) unless a warning says why, and it renders finite with no lost rays."""
    rng = np.random.default_rng(20261216)
    for case in range(120):
        v, spacing, settings, flat_axis = random_case(rng)
        if settings.get("OmitEmptyCells"):
            lo, hi = float(np.nanmin(v)), float(np.nanmax(v))
            a = lo + (hi - lo) * rng.uniform(0.0, 0.6)
            settings["KeepRange"] = (a, a + (hi - lo) * rng.uniform(0.0, 1.0))
        out, obs = reduce(image_from(v, spacing=spacing), **settings)
        what = "case %d: dims %s %s spacing %s %s" % (
            case, v.shape[::-1], v.dtype, spacing, settings)
        if flat_axis:
            assert obs.errors and out.GetNumberOfCells() == 0, what
            continue
        assert not obs.errors, (what, obs.errors)
        if out.GetNumberOfCells() == 0:
            assert settings.get("OmitEmptyCells"), what  # everything outside the keep range
            continue
        if settings.get("OmitEmptyCells"):
            pts, tets = testing.grid_arrays(out)
            assert np.all(testing.tet_volumes(pts, tets) > 0), what
            assert testing.mesh_faces(tets)[1].max() <= 2, what
        else:
            check_mesh(out, (0, 0, 0), [(n - 1) * s for n, s in zip(v.shape[::-1], spacing)])
        assert out.GetPointData().GetScalars().GetName() == "f", what
        vals = numpy_support.vtk_to_numpy(out.GetPointData().GetScalars()).astype(np.float64)
        assert np.all(np.isfinite(vals)), what
        target = settings.get("TargetNumberOfTetrahedra", 0)
        if 0 < target < 10 ** 9 and "TargetRelativeError" not in settings and \
                not settings.get("OmitEmptyCells"):
            assert out.GetNumberOfCells() <= 1.1 * target + 64 or \
                any("above the target" in w for w in obs.warnings), (what, obs.warnings)
        lo, top = float(vals.min()), float(vals.max())
        b = out.GetBounds()
        unit = 0.05 * max(b[1] - b[0], b[3] - b[2], b[5] - b[4])
        _, mapper = render(out, property_for(lo, top if top > lo else lo + 1.0, unit),
                           scene.make_camera(b, azimuth=float(rng.uniform(0, 360)),
                                             elevation=float(rng.uniform(-60, 60))),
                           size=(24, 24))
        assert mapper.GetNumberOfLostRays() == 0, what
