"""The benchmark report: error against run time, TetraCast beside VTK's mappers.

``python3 -m tetracast report [--input DATA] [--output DIR] [--quick] [--size N]`` runs, in one
process, with one camera, one transfer function and one image size:

- the paper's Table 1 (section 4): a sweep of adaptive reduction levels (target tetrahedra), each
  with tetrahedra, vertices, reduction, preprocessing and render time and image error;
- baselines: the full-resolution volume with vtkFixedPointVolumeRayCastMapper at 2 samples per
  voxel spacing (the paper's "traditional" ray caster) and coarser/finer sample distances;
  uniform downsampling + vtkDataSetTriangleFilter at the same tetrahedra counts rendered with
  TetraCast; vtkUnstructuredGridVolumeRayCastMapper (Bunyk) and vtkProjectedTetrahedraMapper on
  the adaptive meshes; TetraCast on the full-resolution tetrahedralized volume;
- TetraCast's options: early ray termination off (1.0), default (0.99) and the paper's 0.8;
  stiff-aware against plain trapezoid integration;
- scaling: render time against image size and thread count, reduction time against volume size
  with a fitted power law;
- ratios: TetraCast's run time against each baseline at matching error, from the same run.

**Reference image.** The full-resolution volume is tetrahedralized (vtkDataSetTriangleFilter,
5 tetrahedra per voxel cell), i.e. treated as the piecewise-linear field every mesh in the report
approximates, and rendered with TetraCast's Reference integration mode (fine sub-stepping inside
every cell, early termination off, floating point). This is chosen over a very finely sampled
vtkFixedPointVolumeRayCastMapper image because that mapper quantizes opacity and colour in
fixed-point tables, interpolates trilinearly (not piecewise-linearly, the field every mesh here
represents) and treats the volume's boundary its own way, so it is not the limit of any of the
meshes' renderings. Its distance to the reference is reported (row ``fixed-point fine``), and
every exponential-convention row also carries its error against that image
(``rmse255_vs_trilinear_reference``) as a second opinion. VTK's unstructured mappers use the
linear opacity convention (tau = alpha / unit distance), so their rows are compared with a second
reference rendered the same way with ``SetOpacityConventionToLinear`` (column ``convention``).
All images are quantized to 8 bits before comparison (what a display shows; the window mappers
deliver 8-bit images), so an image and itself have zero error.

Outputs in the output folder: ``results.json`` (everything), ``results.csv`` (one row per
render), ``table1.csv``, ``error_vs_time.png``, ``time_vs_tets.png``, ``scaling.png``,
``plate.png``. A progress line per step goes to stderr. Times are measured on whatever machine
runs the report; none are built in.
"""

import csv
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

# Settings of the two modes. Levels are target tetrahedra counts (the paper's Table 1 used
# 12,570 .. 194,885 cells). Sample distances are in units of the smallest voxel spacing.
FULL = {
    "size": 500,
    "levels": [12500, 25000, 50000, 100000, 200000],
    "shrink": 1,
    "fp_factors": [0.5, 1.0, 2.0, 4.0],
    "fp_fine": 0.1,
    "repeats": 3,
    "image_sizes": [128, 256, 384, 512],
    "volume_sizes": [64, 96, 128, 192, 256],
    "volume_target": 200000,
    "volume_repeats": 3,
    "thread_counts": [1, 2],
    "reference_max_tets": 8000000,
}
QUICK = {
    "size": 128,
    "levels": [2000, 5000, 12000],
    "shrink": 2,
    "fp_factors": [0.5, 1.0, 2.0, 4.0],
    "fp_fine": 0.1,
    "repeats": 2,
    "image_sizes": [64, 128],
    "volume_sizes": [24, 48],
    "volume_target": 8000,
    "volume_repeats": 2,
    "thread_counts": [1, 2],
    "reference_max_tets": 8000000,
}

# Cameras and transfer functions per data set (headsq: face to the front, as the CLI shows it).
VIEWS = {
    "headsq": {"azimuth": -90.0, "elevation": 10.0, "view_up": (0.0, 0.0, -1.0)},
    "brainsmall": {"azimuth": 0.0, "elevation": 90.0, "view_up": (0.0, 1.0, 0.0), "zoom": 1.5},
    # MNI axes: x left-right, y posterior-anterior, z inferior-superior; from the front left.
    "colin27": {"azimuth": 60.0, "elevation": 15.0, "view_up": (0.0, 0.0, 1.0), "zoom": 1.3},
}
PRESETS = {"headsq": "ct"}

TC_VARIANTS = [("stiff", 0.99), ("stiff", 1.0), ("stiff", 0.8),
               ("trapezoid", 0.99), ("trapezoid", 1.0), ("trapezoid", 0.8)]
DEFAULT_VARIANT = ("stiff", 0.99)


def _median_run(runs):
    """Of reduction runs (report_worker results): the median one by time (the lower middle of
    an even count) with every run's seconds and the highest peak memory."""
    r = dict(sorted(runs, key=lambda x: x["seconds"])[(len(runs) - 1) // 2])
    r["seconds_runs"] = [x["seconds"] for x in runs]
    r["peak_rss_mb"] = max(x["peak_rss_mb"] for x in runs)
    return r


class Progress:
    """One line per step on stderr, with the elapsed time."""

    def __init__(self):
        self.t0 = time.perf_counter()
        self.loads = []  # 1-minute load average at every progress line


    def elapsed(self):
        return time.perf_counter() - self.t0

    def __call__(self, text):
        self.loads.append(os.getloadavg()[0])
        sys.stderr.write("[report %7.1f s] %s\n" % (time.perf_counter() - self.t0, text))
        sys.stderr.flush()


# ------------------------------------------------------------------------------------------
# Images and errors


def quantize(rgb):
    """An image as a display shows it: 8 bits per channel, back in [0, 1]."""
    return np.round(np.clip(rgb, 0.0, 1.0) * 255.0) / 255.0


def image_error(image, reference):
    """RMSE (0..1 and 8-bit levels), PSNR (dB, None when identical) and SSIM over RGB."""
    import tetracast
    from . import scene

    cmp = tetracast.vtkTetraCastImageComparator()
    cmp.Compare(scene.numpy_to_image(quantize(image)), scene.numpy_to_image(quantize(reference)))
    psnr = cmp.GetPSNR()
    return {"rmse": cmp.GetRMSE(), "rmse255": cmp.GetRMSE() * 255.0,
            "psnr": psnr if math.isfinite(psnr) else None, "ssim": cmp.GetSSIM()}


# ------------------------------------------------------------------------------------------
# Rendering with timing


def make_tetracast(grid, integration="stiff", ert=0.99, convention="exponential"):
    import tetracast

    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    configure_tetracast(mapper, integration, ert, convention)
    return mapper


def configure_tetracast(mapper, integration, ert, convention, refine=0.0):
    """@a refine: ImageRefinementTolerance (0: one ray per pixel)."""
    {"trapezoid": mapper.SetIntegrationModeToTrapezoid,
     "stiff": mapper.SetIntegrationModeToStiffAware,
     "reference": mapper.SetIntegrationModeToReference}[integration]()
    mapper.SetEarlyRayTerminationThreshold(ert)
    mapper.SetImageRefinementTolerance(refine)
    if convention == "linear":
        mapper.SetOpacityConventionToLinear()
    else:
        mapper.SetOpacityConventionToExponential()


def time_tetracast(mapper, prop, camera, size, repeats):
    """Render @a repeats times offscreen; the first render also preprocesses if needed.

    Returns (rgb, render seconds = fastest repeat, preprocessing seconds of the first render or
    0 when the cache was already valid)."""
    from . import scene

    # GetPreprocessingTime() keeps the time of the last preprocessing: a change tells that this
    # render rebuilt the cache.
    before = mapper.GetPreprocessingTime()
    rgb, first = scene.render_tetracast(mapper, prop, camera, size)
    pre = mapper.GetPreprocessingTime()
    pre = pre if pre != before else 0.0
    times = [first - pre]
    for _ in range(max(0, repeats - 1)):
        rgb, t = scene.render_tetracast(mapper, prop, camera, size)
        times.append(t)
    return rgb, min(times), pre


def time_window(mapper, prop, camera, size, repeats, background=(0.0, 0.0, 0.0)):
    """Render with any VTK volume mapper in an offscreen render window (needs an X server).

    The window is opened (OpenGL context) before the volume is added, so the first volume render
    holds only the mapper's own setup (Bunyk/PT: mesh preprocessing; fixed point: tables). Returns
    (rgb, render seconds = fastest of the renders after the first, first-render seconds)."""
    from vtkmodules.vtkRenderingCore import vtkCamera, vtkRenderer
    from vtkmodules.vtkRenderingCore import vtkWindowToImageFilter
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (factory overrides)
    import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401

    from . import scene

    ren = vtkRenderer()
    ren.SetBackground(*background)
    win = scene._shared_window(size)  # one window per process (see scene._shared_window)
    win.AddRenderer(ren)
    cam = vtkCamera()
    cam.DeepCopy(camera)
    ren.SetActiveCamera(cam)
    win.Render()
    volume = scene.make_volume(mapper, prop)
    ren.AddVolume(volume)
    t0 = time.perf_counter()
    win.Render()
    first = time.perf_counter() - t0
    times = []
    for _ in range(max(1, repeats - 1)):
        t0 = time.perf_counter()
        win.Render()
        times.append(time.perf_counter() - t0)
    grab = vtkWindowToImageFilter()
    grab.SetInput(win)
    grab.ReadFrontBufferOff()
    grab.Update()
    rgb = scene.image_to_numpy(grab.GetOutput())[..., :3] / 255.0
    ren.RemoveVolume(volume)
    mapper.ReleaseGraphicsResources(win)
    win.RemoveRenderer(ren)
    return rgb, min(times), first


# ------------------------------------------------------------------------------------------
# Meshes


def tetrahedralize(image):
    """Tetrahedra of a vtkImageData (5 per voxel cell) -> (grid, seconds)."""
    from vtkmodules.vtkCommonDataModel import vtkUnstructuredGrid
    from vtkmodules.vtkFiltersGeneral import vtkDataSetTriangleFilter

    t0 = time.perf_counter()
    tri = vtkDataSetTriangleFilter()
    tri.SetInputData(image)
    tri.TetrahedraOnlyOn()
    tri.Update()
    grid = vtkUnstructuredGrid()
    grid.ShallowCopy(tri.GetOutput())
    return grid, time.perf_counter() - t0


def render_rgba(mapper, prop, camera, size):
    """Offscreen render -> (premultiplied float RGBA (h, w, 4) over a transparent background,
    seconds)."""
    from vtkmodules.vtkCommonDataModel import vtkImageData

    from . import scene

    out = vtkImageData()
    if not mapper.RenderToImage(camera, scene.make_volume(mapper, prop), int(size[0]),
                                int(size[1]), out):
        raise RuntimeError("vtkTetraRayCastMapper.RenderToImage failed")
    return scene.image_to_numpy(out), mapper.GetTimeToDraw()


def over(front, back):
    """Premultiplied RGBA 'over': @a front composited in front of @a back."""
    return front + (1.0 - front[..., 3:4]) * back


def slab_extents(dims, max_tets, slabs=None, axis=None):
    """Split a volume's point extent into slabs along one axis -> (axis, [(k0, k1), ...]).

    Neighbouring slabs share one voxel plane (k1 of one is k0 of the next) and every k0 is even:
    vtkDataSetTriangleFilter picks each voxel's 5-tetrahedra pattern from the parity of its
    local (i + j + k), so with even offsets the slabs' tetrahedra are exactly those of the whole
    volume. @a slabs forces the count; otherwise it is the smallest keeping every slab at or
    below @a max_tets tetrahedra. The axis defaults to the one with the most cells."""
    cells = [d - 1 for d in dims]
    if axis is None:
        axis = int(np.argmax(cells))
    per_layer = 5 * cells[0] * cells[1] * cells[2] // max(1, cells[axis])
    n = cells[axis]
    if slabs is None:
        layers = max(2, int(max_tets // max(1, per_layer)))
        slabs = int(math.ceil(n / float(layers)))
    slabs = max(1, min(int(slabs), n // 2 if n >= 2 else 1))
    step = int(math.ceil(n / float(slabs)))
    step += step % 2  # even offsets
    out = []
    k0 = 0
    while k0 < n:
        k1 = min(n, k0 + step)
        out.append((k0, k1))
        k0 = k1
    return axis, out


def slab_reference(image, prop, camera, size, max_tets=8000000, slabs=None, axis=None,
                   conventions=("exponential",), progress=None):
    """The reference image of the tetrahedralized @a image, rendered slab by slab.

    The volume is cut into parallel slabs (slab_extents), each is tetrahedralized and rendered
    by TetraCast in Reference integration mode with early termination off into premultiplied
    float RGBA over a transparent background, and the slab images are composited front to back
    ('over') in visibility order. For parallel slabs a ray's coordinate along the slab axis is
    monotone, so every ray meets the slabs in the order of their distance (along that axis)
    from the camera, the slab holding the camera's coordinate first; with a parallel
    projection, in the order of the view direction. Only one slab's mesh and mapper live at a
    time. Returns ({convention: premultiplied RGBA}, info) with the tetrahedra, vertices (shared
    planes counted once), times and per-slab records."""
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkImagingCore import vtkExtractVOI

    dims = image.GetDimensions()
    direction = image.GetDirectionMatrix()
    if any(abs(direction.GetElement(i, j) - (1.0 if i == j else 0.0)) > 1e-12
           for i in range(3) for j in range(3)):
        raise ValueError("slab_reference needs an axis-aligned volume (identity direction)")
    axis, ranges = slab_extents(dims, max_tets, slabs, axis)
    origin, spacing = image.GetOrigin(), image.GetSpacing()
    ext0 = image.GetExtent()
    pos, fp = camera.GetPosition(), camera.GetFocalPoint()

    def key(r):
        lo = origin[axis] + spacing[axis] * (ext0[2 * axis] + r[0])
        hi = origin[axis] + spacing[axis] * (ext0[2 * axis] + r[1])
        lo, hi = min(lo, hi), max(lo, hi)
        if camera.GetParallelProjection():
            return (0.5 * (lo + hi)) * (1.0 if fp[axis] >= pos[axis] else -1.0)
        c = pos[axis]
        return 0.0 if lo <= c <= hi else min(abs(c - lo), abs(c - hi))

    order = sorted(ranges, key=key)
    acc = {c: None for c in conventions}
    info = {"axis": "xyz"[axis], "slabs": [], "tets": 0, "tetrahedralize_s": 0.0,
            "preprocess_s": 0.0, "render_s": 0.0, "render_linear_s": 0.0, "memory_mb": 0.0,
            "lost_rays": 0}
    for r in order:
        voi = [ext0[0], ext0[1], ext0[2], ext0[3], ext0[4], ext0[5]]
        voi[2 * axis] = ext0[2 * axis] + r[0]
        voi[2 * axis + 1] = ext0[2 * axis] + r[1]
        ex = vtkExtractVOI()
        ex.SetInputData(image)
        ex.SetVOI(*voi)
        ex.Update()
        part = vtkImageData()
        part.ShallowCopy(ex.GetOutput())
        del ex
        grid, t_tri = tetrahedralize(part)
        del part
        n = grid.GetNumberOfCells()
        rec = {"range": list(r), "tets": n, "tetrahedralize_s": t_tri}
        mapper = make_tetracast(grid, "reference", 1.0, conventions[0])
        for i, conv in enumerate(conventions):
            configure_tetracast(mapper, "reference", 1.0, conv)
            before = mapper.GetPreprocessingTime()
            rgba, t = render_rgba(mapper, prop, camera, size)
            pre = mapper.GetPreprocessingTime()
            pre = pre if pre != before else 0.0
            if i == 0:
                t -= pre
                rec.update(preprocess_s=pre, render_s=t,
                           memory_mb=mapper.GetPreprocessedMemory() / 1e6)
            else:
                rec["render_%s_s" % conv] = t
            rec["lost_rays"] = rec.get("lost_rays", 0) + mapper.GetNumberOfLostRays()
            acc[conv] = rgba if acc[conv] is None else over(acc[conv], rgba)
        del mapper, grid
        info["slabs"].append(rec)
        info["tets"] += n
        info["tetrahedralize_s"] += t_tri
        info["preprocess_s"] += rec["preprocess_s"]
        info["render_s"] += rec["render_s"]
        info["render_linear_s"] += rec.get("render_linear_s", 0.0)
        info["memory_mb"] = max(info["memory_mb"], rec["memory_mb"])
        info["lost_rays"] += rec["lost_rays"]
        if progress:
            progress("  reference slab %s %d..%d: %d tetrahedra, tetrahedralized %.1f s, "
                     "preprocessed %.1f s (%.0f MB), rendered %.1f s"
                     % ("xyz"[axis], r[0], r[1], n, t_tri, rec["preprocess_s"],
                        rec["memory_mb"], rec["render_s"]))
    info["vertices"] = dims[0] * dims[1] * dims[2]
    return acc, info


def uniform_dimensions(dims, target):
    """Grid dimensions, in proportion to @a dims, whose 5 tetrahedra per cell come closest to
    @a target."""
    cells = [d - 1 for d in dims]
    best = None
    f0 = (target / (5.0 * cells[0] * cells[1] * cells[2])) ** (1.0 / 3.0)
    for f in np.linspace(0.8 * f0, 1.25 * f0, 64):
        nd = [max(2, int(round(c * f)) + 1) for c in cells]
        tets = 5 * (nd[0] - 1) * (nd[1] - 1) * (nd[2] - 1)
        if best is None or abs(tets - target) < abs(best[1] - target):
            best = (nd, tets)
    return best[0]


def five_tet_voxel_values(coarse, dims):
    """Values at every voxel of a volume with dimensions @a dims (the same bounds) of the
    piecewise-linear function that vtkDataSetTriangleFilter's 5-tetrahedra split of the
    regular grid @a coarse (numpy array, shape (m2, m1, m0)) interpolates: even cells keep the
    tetrahedron (000, 110, 011, 101) and cut off the other four corners, odd cells
    (i + j + k odd) are its mirror image in x. Returns shape (d2, d1, d0), computed plane by
    plane along z (bounded memory on large volumes)."""
    m = coarse.shape[::-1]
    d = dims
    h = [(d[a] - 1) / (m[a] - 1) for a in range(3)]

    def split(a, n):
        t = np.arange(n, dtype=np.float64) / h[a]
        c = np.minimum(np.floor(t).astype(np.int64), m[a] - 2)
        return c, t - c

    ci, ui = split(0, d[0])
    cj, uj = split(1, d[1])
    ck, uk = split(2, d[2])
    out = np.empty((d[2], d[1], d[0]))
    J, I = np.meshgrid(np.arange(d[1]), np.arange(d[0]), indexing="ij")
    for k in range(d[2]):
        c0, c1, c2 = ci[I], cj[J], ck[k]
        odd = ((c0 + c1 + c2) & 1) == 1
        x = np.where(odd, 1.0 - ui[I], ui[I])
        y, z = uj[J], np.full(I.shape, uk[k])

        def f(ox, oy, oz):
            xi = np.where(odd, c0 + 1 - ox, c0 + ox)
            return coarse[c2 + oz, c1 + oy, xi]

        f000, f110, f011, f101 = f(0, 0, 0), f(1, 1, 0), f(0, 1, 1), f(1, 0, 1)
        hs = 0.5 * (x + y + z)
        v = (1.0 - hs) * f000 + (hs - z) * f110 + (hs - x) * f011 + (hs - y) * f101
        a = x - y - z > 0.0
        v = np.where(a, (x - y - z) * f(1, 0, 0) + (1.0 - x) * f000 + y * f110 + z * f101, v)
        b = ~a & (y - x - z > 0.0)
        v = np.where(b, (y - x - z) * f(0, 1, 0) + (1.0 - y) * f000 + x * f110 + z * f011, v)
        c = ~a & ~b & (z - x - y > 0.0)
        v = np.where(c, (z - x - y) * f(0, 0, 1) + (1.0 - z) * f000 + x * f101 + y * f011, v)
        e = ~a & ~b & ~c & (x + y + z > 2.0)
        v = np.where(e, (x + y + z - 2.0) * f(1, 1, 1) + (1.0 - x) * f011 + (1.0 - y) * f101
                     + (1.0 - z) * f110, v)
        out[k] = v
    return out


def uniform_voxel_error(image, coarse_image):
    """Approximation error of uniform downsampling + vtkDataSetTriangleFilter at every voxel of
    @a image: (RMS, max) over the finite voxels, relative to their range, as the reduction
    filter reports its own (GetRelativeRMSError / GetRelativeMaximumError)."""
    from vtkmodules.util.numpy_support import vtk_to_numpy

    d = image.GetDimensions()
    m = coarse_image.GetDimensions()
    fine = vtk_to_numpy(image.GetPointData().GetScalars()).astype(np.float64).reshape(d[::-1])
    coarse = vtk_to_numpy(coarse_image.GetPointData().GetScalars()).astype(
        np.float64).reshape(m[::-1])
    approx = five_tet_voxel_values(coarse, d)
    ok = np.isfinite(fine)
    err = approx[ok] - fine[ok]
    rng = float(fine[ok].max() - fine[ok].min()) or 1.0
    return float(np.sqrt(np.mean(err * err)) / rng), float(np.abs(err).max() / rng)


def in_range_voxel_error(image, grid, lo):
    """Error of @a grid's piecewise-linear function at the voxels of @a image whose value is at
    least @a lo (what a transfer function that is transparent below @a lo shows): (RMS
    relative to the finite data range, number of those voxels @a grid does not cover). An
    uncovered voxel counts with its distance to @a lo."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkFiltersCore import vtkProbeFilter

    arr = image.GetPointData().GetScalars()
    vals = vtk_to_numpy(arr).astype(np.float64)
    probe = vtkProbeFilter()
    probe.SetInputData(image)
    probe.SetSourceData(grid)
    probe.Update()
    out = probe.GetOutput().GetPointData()
    fitted = vtk_to_numpy(out.GetArray(arr.GetName())).astype(np.float64)
    mask = vtk_to_numpy(out.GetArray(probe.GetValidPointMaskArrayName())) > 0
    ok = np.isfinite(vals)
    inside = ok & (vals >= lo)
    if not inside.any():
        return 0.0, 0
    err = np.where(mask[inside], fitted[inside] - vals[inside], vals[inside] - lo)
    rng = float(vals[ok].max() - vals[ok].min()) or 1.0
    return float(np.sqrt(np.mean(err * err)) / rng), int((~mask[inside]).sum())


def transparent_below(prop):
    """The largest scalar below which @a prop's scalar opacity is 0 (its first nodes), or None
    when the function is not 0 at its first node."""
    f = prop.GetScalarOpacity()
    node = [0.0] * 4
    lo = None
    for i in range(f.GetSize()):
        f.GetNodeValue(i, node)
        if node[1] != 0.0:
            break
        lo = node[0]
    return lo


def resample(image, dims):
    """Uniform downsampling: the volume sampled (trilinearly) on a coarser grid with the same
    bounds."""
    from vtkmodules.vtkImagingCore import vtkImageReslice

    b = image.GetBounds()
    spacing = [(b[2 * a + 1] - b[2 * a]) / (dims[a] - 1) for a in range(3)]
    r = vtkImageReslice()
    r.SetInputData(image)
    r.SetOutputOrigin(b[0], b[2], b[4])
    r.SetOutputSpacing(*spacing)
    r.SetOutputExtent(0, dims[0] - 1, 0, dims[1] - 1, 0, dims[2] - 1)
    r.SetInterpolationModeToLinear()
    r.Update()
    return r.GetOutput()


def reduce(image, target, keep_from=None, strategy=None):
    """Adaptive L2 reduction -> (filter, grid, seconds); with @a keep_from, OmitEmptyCells with
    the keep range [keep_from, +inf); with @a strategy, that MeshingStrategy (else the
    default)."""
    import tetracast

    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputData(image)
    red.SetTargetNumberOfTetrahedra(int(target))
    if strategy is not None:
        red.SetMeshingStrategy(strategy)
    if keep_from is not None:
        red.OmitEmptyCellsOn()
        red.SetKeepRange(keep_from, 1e300)
    t0 = time.perf_counter()
    red.Update()
    return red, red.GetOutput(), time.perf_counter() - t0


# vtkAdaptiveTetrahedralReduction's MeshingStrategy values (BISECTION, TETGEN_DELAUNAY): name,
# and what the strategy does, for the summary.
STRATEGIES = {0: ("bisection", "error-driven bisection, then edge collapses, flips and "
                               "relocation"),
              1: ("tetgen delaunay", "TetGen's Delaunay tetrahedralization of the vertices the "
                                     "bisection chose, flipped and relocated the same way, "
                                     "without collapses")}


def strategy_row(red, grid, target, seconds, default):
    """One reduction of the meshing-strategy comparison (@a default: it used the default)."""
    name, how = STRATEGIES.get(red.GetMeshingStrategy(), (str(red.GetMeshingStrategy()), "?"))
    return {"strategy": name, "how": how, "default": default,
            "target": target, "tets": grid.GetNumberOfCells(),
            "vertices": grid.GetNumberOfPoints(), "reduction_s": seconds,
            "l2_relative_rms": red.GetRelativeRMSError(),
            "l2_relative_max": red.GetRelativeMaximumError()}


def compare_strategies(rows, approximation):
    """Level by level, the strategies' errors and times (with the uniform grid's error where
    the approximation table has it): the lower RMS and the time ratio other / default; then a
    summary of the levels each strategy wins."""
    uniform = {a["target"]: a["uniform_relative_rms"] for a in approximation}
    levels = []
    for target in sorted({r["target"] for r in rows}):
        d = [r for r in rows if r["target"] == target and r["default"]]
        o = [r for r in rows if r["target"] == target and not r["default"]]
        if not d or not o:
            continue
        d, o = d[0], o[0]
        u = uniform.get(target)
        levels.append({
            "target": target, "default": d["strategy"], "other": o["strategy"],
            "default_tets": d["tets"], "other_tets": o["tets"],
            "default_relative_rms": d["l2_relative_rms"],
            "other_relative_rms": o["l2_relative_rms"],
            "default_relative_max": d["l2_relative_max"],
            "other_relative_max": o["l2_relative_max"],
            "default_s": d["reduction_s"], "other_s": o["reduction_s"],
            "rms_ratio_other_over_default": o["l2_relative_rms"]
            / max(d["l2_relative_rms"], 1e-300),
            "time_ratio_other_over_default": o["reduction_s"] / max(d["reduction_s"], 1e-300),
            "default_uniform_ratio": d["l2_relative_rms"] / u if u else None,
            "other_uniform_ratio": o["l2_relative_rms"] / u if u else None,
            "lower_rms": d["strategy"] if d["l2_relative_rms"] <= o["l2_relative_rms"]
            else o["strategy"]})
    if not levels:
        return None
    how = {r["strategy"]: r["how"] for r in rows}
    wins = sum(1 for lv in levels if lv["lower_rms"] == lv["default"])
    times = sorted(lv["time_ratio_other_over_default"] for lv in levels)
    return {"levels": levels, "default": levels[0]["default"], "other": levels[0]["other"],
            "default_how": how[levels[0]["default"]], "other_how": how[levels[0]["other"]],
            "default_lower_rms_levels": wins, "number_of_levels": len(levels),
            "median_time_ratio_other_over_default": times[len(times) // 2]}


# ------------------------------------------------------------------------------------------
# The report proper


class Report:
    """Runs every measurement and keeps rows (one per render) and images."""

    def __init__(self, args):
        self.quick = bool(args.quick)
        self.cfg = dict(QUICK if self.quick else FULL)
        if getattr(args, "size", None):
            self.cfg["size"] = args.size
        if getattr(args, "levels", None):
            self.cfg["levels"] = sorted(args.levels)
        if getattr(args, "repeats", None):
            self.cfg["repeats"] = args.repeats
        self.scaling = not getattr(args, "no_scaling", False)
        self.name = args.input or ("headsq" if self.quick else "brainsmall")
        self.output = args.output
        self.progress = Progress()
        self.load_at_start = list(os.getloadavg())
        self.rows = []
        self.images = {}
        self.ref_trilinear = None  # the finest fixed-point image, a second opinion
        self.reference_slabs = getattr(args, "reference_slabs", None)
        if getattr(args, "reference_max_tets", None):
            self.cfg["reference_max_tets"] = args.reference_max_tets
        self.skipped = []  # {"part", "reason"}: measurements left out, and why
        self.strategy_rows = []  # one reduction per level and meshing strategy
        self.size = (self.cfg["size"], self.cfg["size"])

    # -- set-up -------------------------------------------------------------------------------

    def load(self):
        from vtkmodules.vtkCommonDataModel import vtkImageData

        from . import data, scene

        image = data.load(self.name)
        if not isinstance(image, vtkImageData):
            raise ValueError("the report needs a volume (image data); %r is a mesh" % self.name)
        self.original_dims = image.GetDimensions()
        if self.cfg["shrink"] > 1:
            from vtkmodules.vtkImagingCore import vtkImageShrink3D

            s = vtkImageShrink3D()
            s.SetInputData(image)
            s.SetShrinkFactors(*([self.cfg["shrink"]] * 3))
            s.AveragingOn()
            s.Update()
            image = vtkImageData()
            image.ShallowCopy(s.GetOutput())
        self.image = image
        self.dims = image.GetDimensions()
        self.voxels = self.dims[0] * self.dims[1] * self.dims[2]
        self.cells = (self.dims[0] - 1) * (self.dims[1] - 1) * (self.dims[2] - 1)
        self.range = image.GetScalarRange()
        base = os.path.basename(self.name).split(".")[0]
        self.preset = PRESETS.get(base, "ramp")
        self.view = dict(VIEWS.get(base, {}))
        self.prop = scene.make_property(self.range, self.preset, bounds=image.GetBounds())
        self.camera = scene.make_camera(image.GetBounds(), **self.view)
        self.progress("loaded %s: %d x %d x %d voxels (%s), range %g..%g, %s transfer function, "
                      "%d x %d images" % (self.name, self.dims[0], self.dims[1], self.dims[2],
                                          "shrunk %dx for --quick" % self.cfg["shrink"]
                                          if self.cfg["shrink"] > 1 else "full resolution",
                                          self.range[0], self.range[1], self.preset,
                                          self.size[0], self.size[1]))

    def add_row(self, row, rgb, convention="exponential", mesh_reference=None):
        """Record one render: errors against the full reference of its convention and, when
        given, against the reference rendering of the same mesh."""
        row.setdefault("convention", convention)
        ref = self.ref_lin if row["convention"] == "linear" else self.ref_exp
        row.update(image_error(rgb, ref))
        if self.ref_trilinear is not None and row["convention"] == "exponential":
            trilinear = image_error(rgb, self.ref_trilinear)
            row["rmse255_vs_trilinear_reference"] = trilinear["rmse255"]
        if mesh_reference is not None:
            e = image_error(rgb, mesh_reference)
            row["rmse_vs_mesh_reference"] = e["rmse"]
            row["rmse255_vs_mesh_reference"] = e["rmse255"]
            a = image_error(mesh_reference, ref)
            row["approximation_rmse255"] = a["rmse255"]
        row["total_s"] = (row.get("reduction_s") or 0.0) + (row.get("preprocess_s") or 0.0) + \
            row["render_s"]
        self.rows.append(row)
        self.progress("  %-28s %-16s %8s tets  render %.3f s  RMSE %.2f/255  SSIM %.4f"
                      % (row["method"], row.get("variant", ""),
                         row.get("tets", "") if row.get("tets") is not None else "-",
                         row["render_s"], row["rmse255"], row["ssim"]))
        return row

    # -- measurements --------------------------------------------------------------------------

    def references(self):
        """The converged reference images, from the full-resolution tetrahedralized volume:
        one mesh when its 5 tetrahedra per voxel cell stay at or below reference_max_tets,
        otherwise slab by slab (slab_reference) so that memory stays bounded."""
        full_tets = 5 * self.cells
        if self.reference_slabs or full_tets > self.cfg["reference_max_tets"]:
            self.progress("reference of %d tetrahedra, tiled: slabs of at most %d tetrahedra "
                          "(Reference integration, no early termination, composited front to "
                          "back)" % (full_tets, self.cfg["reference_max_tets"]))
            imgs, info = slab_reference(self.image, self.prop, self.camera, self.size,
                                        self.cfg["reference_max_tets"], self.reference_slabs,
                                        conventions=("exponential", "linear"),
                                        progress=self.progress)
            from . import scene

            self.ref_exp = scene.rgba_to_rgb(imgs["exponential"])
            self.ref_lin = scene.rgba_to_rgb(imgs["linear"])
            self.reference = dict(info, tiled=True)
            self.images["reference"] = self.ref_exp
            self.progress("reference: %d slabs along %s, %d tetrahedra, render %.1f s "
                          "(preprocessing %.1f s, at most %.0f MB per slab), linear-convention "
                          "reference %.1f s" % (len(info["slabs"]), info["axis"], info["tets"],
                                                 info["render_s"], info["preprocess_s"],
                                                 info["memory_mb"], info["render_linear_s"]))
            self._full = None
            return
        grid, t_tri = tetrahedralize(self.image)
        n = grid.GetNumberOfCells()
        self.progress("tetrahedralized the full volume: %d tetrahedra in %.2f s; rendering the "
                      "reference (Reference integration, no early termination)" % (n, t_tri))
        mapper = make_tetracast(grid, "reference", 1.0, "exponential")
        self.ref_exp, t_ref, pre = time_tetracast(mapper, self.prop, self.camera, self.size, 1)
        self.reference = {"tets": n, "vertices": grid.GetNumberOfPoints(),
                          "tetrahedralize_s": t_tri, "preprocess_s": pre, "render_s": t_ref,
                          "memory_mb": mapper.GetPreprocessedMemory() / 1e6,
                          "lost_rays": mapper.GetNumberOfLostRays(), "tiled": False}
        configure_tetracast(mapper, "reference", 1.0, "linear")
        self.ref_lin, t_lin, _ = time_tetracast(mapper, self.prop, self.camera, self.size, 1)
        self.reference["render_linear_s"] = t_lin
        self.images["reference"] = self.ref_exp
        self.progress("reference: render %.2f s (preprocessing %.2f s, %.0f MB), linear-"
                      "convention reference %.2f s" % (t_ref, pre, self.reference["memory_mb"],
                                                       t_lin))
        # Kept for full_mesh(): preprocessing the full mesh is the expensive part.
        self._full = (grid, mapper, t_tri, pre)

    def full_mesh(self):
        """TetraCast's options on the full-resolution tetrahedralized volume (the paper's
        full-resolution ray cast, and the reference's distance to itself). Skipped, with the
        reason recorded, when the reference had to be tiled: the whole mesh does not fit the
        report's memory bound, and early termination does not carry across slabs."""
        ref = self.reference
        self.add_row({"method": "reference",
                      "variant": "reference/1" + (" (%d slabs)" % len(ref["slabs"])
                                                  if ref.get("tiled") else ""),
                      "tets": ref["tets"], "vertices": ref["vertices"],
                      "render_s": ref["render_s"], "preprocess_s": ref["preprocess_s"],
                      "reduction_s": ref["tetrahedralize_s"]}, self.ref_exp)
        if self._full is None:
            per_tet = ref["memory_mb"] / max(1, max(r["tets"] for r in ref["slabs"]))
            why = ("exceeds reference_max_tets = %d" % self.cfg["reference_max_tets"]
                   if ref["tets"] > self.cfg["reference_max_tets"] else
                   "was asked for in slabs (--reference-slabs)")
            reason = ("the full mesh (%d tetrahedra, about %.0f MB of mapper data at the "
                      "reference slabs' rate) %s, so the reference was rendered in slabs and "
                      "the whole mesh is never built; TetraCast's early-termination options "
                      "cannot be measured slab by slab" % (ref["tets"], per_tet * ref["tets"],
                                                           why))
            self.skipped.append({"part": "tetracast full mesh", "reason": reason})
            self.progress("tetracast full mesh skipped: " + reason)
            return
        grid, mapper, t_tri, pre = self._full
        n = grid.GetNumberOfCells()
        variants = [("stiff", 0.99), ("stiff", 1.0), ("stiff", 0.8), ("trapezoid", 0.99),
                    ("trapezoid", 0.8)]
        for integration, ert in variants:
            configure_tetracast(mapper, integration, ert, "exponential")
            rgb, t, _ = time_tetracast(mapper, self.prop, self.camera, self.size, 1)
            self.add_row({"method": "tetracast full mesh", "variant": "%s/%g" % (integration, ert),
                          "integration": integration, "ert": ert, "tets": n,
                          "vertices": grid.GetNumberOfPoints(), "reduction_s": t_tri,
                          "preprocess_s": pre, "render_s": t,
                          "memory_mb": mapper.GetPreprocessedMemory() / 1e6,
                          "lost_rays": mapper.GetNumberOfLostRays()}, rgb,
                         mesh_reference=self.ref_exp)
            if (integration, ert) == DEFAULT_VARIANT:
                self.images["tetracast full mesh"] = rgb
        self.measure_skipping(grid, "full mesh", mapper)
        self._full = None

    def adaptive_levels(self):
        """The paper's Table 1: each reduction level with every TetraCast option, and VTK's
        unstructured mappers on the same mesh."""
        from vtkmodules.vtkRenderingVolume import (vtkProjectedTetrahedraMapper,
                                                   vtkUnstructuredGridVolumeRayCastMapper)

        repeats = self.cfg["repeats"]
        self.meshes = {}
        for target in self.cfg["levels"]:
            red, grid, t_red = reduce(self.image, target)
            n, nv = grid.GetNumberOfCells(), grid.GetNumberOfPoints()
            self.progress("level %d: %d tetrahedra, %d vertices, reduced in %.2f s (L2 relative "
                          "RMS %.4f)" % (target, n, nv, t_red, red.GetRelativeRMSError()))
            if n == 0:
                self.progress("  empty mesh, level skipped")
                continue
            self.meshes[target] = grid
            base = {"target": target, "tets": n, "vertices": nv, "reduction_s": t_red,
                    "l2_relative_rms": red.GetRelativeRMSError(),
                    "l2_relative_max": red.GetRelativeMaximumError(),
                    "sampling_relative_rms": red.GetSamplingRelativeRMSError()}
            self.strategy_rows.append(strategy_row(red, grid, target, t_red, True))
            mapper = make_tetracast(grid, "reference", 1.0, "exponential")
            mesh_ref, _, pre = time_tetracast(mapper, self.prop, self.camera, self.size, 1)
            memory = mapper.GetPreprocessedMemory() / 1e6
            for integration, ert in TC_VARIANTS:
                configure_tetracast(mapper, integration, ert, "exponential")
                rgb, t, _ = time_tetracast(mapper, self.prop, self.camera, self.size, repeats)
                row = dict(base, method="tetracast adaptive", variant="%s/%g" % (integration, ert),
                           integration=integration, ert=ert, preprocess_s=pre, render_s=t,
                           memory_mb=memory, lost_rays=mapper.GetNumberOfLostRays(),
                           recovered_rays=mapper.GetNumberOfRecoveredRays(),
                           cell_steps_per_ray=mapper.GetNumberOfCellSteps()
                           / max(1, mapper.GetNumberOfRaysHit()))
                self.add_row(row, rgb, mesh_reference=mesh_ref)
                if (integration, ert) == DEFAULT_VARIANT:
                    self.images["level %d" % target] = rgb
            configure_tetracast(mapper, "reference", 1.0, "linear")
            mesh_ref_lin, _, _ = time_tetracast(mapper, self.prop, self.camera, self.size, 1)
            # Beside VTK's unstructured mappers (their linear convention): the default, the
            # paper's trapezoid rule, and the paper's own early termination (0.8); then adaptive
            # image refinement (fewer rays where neighbouring rays agree within 4/255 or
            # 16/255), which the same-mesh comparison keeps apart from one ray per pixel.
            for integration, ert, refine in (("stiff", 0.99, 0), ("trapezoid", 0.99, 0),
                                             ("trapezoid", 0.8, 0), ("stiff", 0.99, 4),
                                             ("stiff", 0.99, 16), ("trapezoid", 0.99, 16)):
                configure_tetracast(mapper, integration, ert, "linear", refine / 255.0)
                rgb, t, _ = time_tetracast(mapper, self.prop, self.camera, self.size, repeats)
                variant = "%s/%g" % (integration, ert) + ("+refine%d" % refine if refine else "")
                self.add_row(dict(base, method="tetracast adaptive (linear)", variant=variant,
                                  integration=integration, ert=ert,
                                  image_refinement_255=refine, preprocess_s=pre, render_s=t,
                                  memory_mb=memory, lost_rays=mapper.GetNumberOfLostRays(),
                                  rays=mapper.GetNumberOfRays(),
                                  interpolated_pixels=mapper.GetNumberOfInterpolatedPixels()),
                             rgb, "linear", mesh_reference=mesh_ref_lin)
            del mapper
            for name, cls in (("bunyk", vtkUnstructuredGridVolumeRayCastMapper),
                              ("projected tetrahedra", vtkProjectedTetrahedraMapper)):
                vm = cls()
                vm.SetInputData(grid)
                rgb, t, first = time_window(vm, self.prop, self.camera, self.size, repeats)
                self.add_row(dict(base, method=name, variant="vtk", render_s=t,
                                  preprocess_s=max(0.0, first - t), first_render_s=first),
                             rgb, "linear", mesh_reference=mesh_ref_lin)
                if target == self.cfg["levels"][-1]:
                    self.images[name] = rgb

    def uniform_levels(self):
        """Uniform downsampling + tetrahedrization at about the same counts, with TetraCast."""
        for target in self.cfg["levels"]:
            dims = uniform_dimensions(self.dims, target)
            t0 = time.perf_counter()
            coarse = resample(self.image, dims)
            grid, _ = tetrahedralize(coarse)
            t_build = time.perf_counter() - t0
            voxel_rms, voxel_max = uniform_voxel_error(self.image, coarse)
            mapper = make_tetracast(grid, "reference", 1.0, "exponential")
            mesh_ref, _, pre = time_tetracast(mapper, self.prop, self.camera, self.size, 1)
            configure_tetracast(mapper, *DEFAULT_VARIANT, "exponential")
            rgb, t, _ = time_tetracast(mapper, self.prop, self.camera, self.size,
                                       self.cfg["repeats"])
            self.add_row({"method": "uniform + tetracast", "variant": "stiff/0.99",
                          "target": target, "grid": list(dims), "tets": grid.GetNumberOfCells(),
                          "vertices": grid.GetNumberOfPoints(), "reduction_s": t_build,
                          "voxel_relative_rms": voxel_rms, "voxel_relative_max": voxel_max,
                          "preprocess_s": pre, "render_s": t,
                          "memory_mb": mapper.GetPreprocessedMemory() / 1e6,
                          "lost_rays": mapper.GetNumberOfLostRays()}, rgb,
                         mesh_reference=mesh_ref)
            if target == self.cfg["levels"][-1]:
                self.images["uniform"] = rgb

    def meshing_strategies(self):
        """Issue 3's two meshing strategies at every level: the default (the adaptive_levels
        reduction above) and the other one, same target, same data, one reduction each in this
        process. Which has the lower L2 error at how many levels, and at what time."""
        import tetracast

        cls = tetracast.vtkAdaptiveTetrahedralReduction
        default = cls().GetMeshingStrategy()
        other = cls.TETGEN_DELAUNAY if default == cls.BISECTION else cls.BISECTION
        for target in sorted(self.meshes):
            red, grid, t_red = reduce(self.image, target, strategy=other)
            if grid.GetNumberOfCells() == 0:
                self.skipped.append({"part": "meshing strategy %s, level %d"
                                     % (STRATEGIES.get(other, (other,))[0], target),
                                     "reason": "the reduction gave an empty mesh"})
                continue
            self.strategy_rows.append(strategy_row(red, grid, target, t_red, False))
            self.progress("meshing strategy %s, level %d: %d tetrahedra in %.2f s (L2 relative "
                          "RMS %.5f)" % (self.strategy_rows[-1]["strategy"], target,
                                         grid.GetNumberOfCells(), t_red,
                                         red.GetRelativeRMSError()))
        self.strategy_result = compare_strategies(self.strategy_rows,
                                                  self.approximation())

    def fixed_point(self):
        """vtkFixedPointVolumeRayCastMapper on the full-resolution volume."""
        from vtkmodules.vtkRenderingVolume import vtkFixedPointVolumeRayCastMapper

        spacing = min(self.image.GetSpacing())
        factors = [self.cfg["fp_fine"]] + list(self.cfg["fp_factors"])
        for f in factors:
            fp = vtkFixedPointVolumeRayCastMapper()
            fp.SetInputData(self.image)
            fp.AutoAdjustSampleDistancesOff()
            fp.SetSampleDistance(f * spacing)
            fp.SetImageSampleDistance(1.0)
            repeats = 2 if f == self.cfg["fp_fine"] else self.cfg["repeats"]
            rgb, t, first = time_window(fp, self.prop, self.camera, self.size, repeats)
            method = "fixed-point fine" if f == self.cfg["fp_fine"] else "fixed-point"
            self.add_row({"method": method, "variant": "%g samples/voxel" % (1.0 / f),
                          "sample_distance": f * spacing, "samples_per_voxel": 1.0 / f,
                          "cells": self.cells, "vertices": self.voxels, "render_s": t,
                          "preprocess_s": max(0.0, first - t), "first_render_s": first}, rgb)
            if f == 0.5:
                self.images["fixed-point 2 samples/voxel"] = rgb
            if f == self.cfg["fp_fine"]:
                self.ref_trilinear = rgb
                self.rows[-1]["rmse255_vs_trilinear_reference"] = 0.0

    # -- scaling -------------------------------------------------------------------------------

    def _worker(self, argv, env=None):
        import tetracast

        pkg_parent = os.path.dirname(os.path.dirname(os.path.abspath(tetracast.__file__)))
        e = dict(os.environ)
        e["PYTHONPATH"] = pkg_parent + os.pathsep + e.get("PYTHONPATH", "")
        e.update(env or {})
        out = subprocess.run([sys.executable, "-m", "tetracast.report_worker"] + argv, env=e,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=900,
                             check=False, universal_newlines=True)
        if out.returncode != 0:
            raise RuntimeError("report worker %s failed: %s" % (argv[0], out.stderr[-2000:]))
        return json.loads(out.stdout.strip().splitlines()[-1])

    def scaling_runs(self):
        """Render time against image size and threads; reduction time against volume size."""
        from vtkmodules.vtkCommonCore import vtkSMPTools
        from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridWriter
        from vtkmodules.vtkRenderingVolume import vtkFixedPointVolumeRayCastMapper

        result = {}
        target = max(self.meshes)
        grid = self.meshes[target]
        repeats = self.cfg["repeats"]
        rows = []
        for s in self.cfg["image_sizes"]:
            mapper = make_tetracast(grid)
            _, t, _ = time_tetracast(mapper, self.prop, self.camera, (s, s), repeats)
            fp = vtkFixedPointVolumeRayCastMapper()
            fp.SetInputData(self.image)
            fp.AutoAdjustSampleDistancesOff()
            fp.SetSampleDistance(0.5 * min(self.image.GetSpacing()))
            _, t_fp, _ = time_window(fp, self.prop, self.camera, (s, s), repeats)
            rows.append({"size": s, "pixels": s * s, "tetracast_s": t, "fixed_point_2spv_s": t_fp})
            self.progress("scaling: %d x %d: TetraCast %.3f s, fixed point 2 samples/voxel %.3f s"
                          % (s, s, t, t_fp))
        result["image_size"] = {"tets": grid.GetNumberOfCells(), "rows": rows,
                                "tetracast_exponent": fit_power(
                                    [r["pixels"] for r in rows], [r["tetracast_s"] for r in rows])}

        # Threads, in process (vtkSMPTools::Initialize) and in fresh processes
        # (VTK_SMP_MAX_THREADS), at the report's image size.
        threads = {"backend": vtkSMPTools.GetBackend(), "in_process": [], "subprocess": []}
        mapper = make_tetracast(grid)
        time_tetracast(mapper, self.prop, self.camera, self.size, 1)
        for n in self.cfg["thread_counts"]:
            vtkSMPTools.Initialize(n)
            c0, w0 = time.process_time(), time.perf_counter()
            _, t, _ = time_tetracast(mapper, self.prop, self.camera, self.size, repeats)
            cpu = (time.process_time() - c0) / max(time.perf_counter() - w0, 1e-9)
            threads["in_process"].append({"threads": n, "render_s": t, "cpu_per_wall": cpu,
                                          "estimated_threads":
                                              vtkSMPTools.GetEstimatedNumberOfThreads()})
            self.progress("threads (in process, Initialize(%d)): %.3f s, %d estimated, CPU/wall "
                          "%.2f" % (n, t, vtkSMPTools.GetEstimatedNumberOfThreads(), cpu))
        vtkSMPTools.Initialize(0)
        with tempfile.TemporaryDirectory() as tmp:
            vtu = os.path.join(tmp, "mesh.vtu")
            w = vtkXMLUnstructuredGridWriter()
            w.SetFileName(vtu)
            w.SetInputData(grid)
            w.SetDataModeToAppended()
            w.Write()
            config = json.dumps({"range": list(self.range), "preset": self.preset,
                                 "view": self.view, "repeats": repeats})
            for n in self.cfg["thread_counts"]:
                r = self._worker(["render", vtu, str(self.size[0]), config],
                                 {"VTK_SMP_MAX_THREADS": str(n)})
                r["threads"] = n
                threads["subprocess"].append(r)
                self.progress("threads (subprocess, VTK_SMP_MAX_THREADS=%d): %.3f s, %d "
                              "estimated, %s OS threads, CPU/wall %.2f"
                              % (n, r["render_s"], r["smp_estimated_threads"],
                                 r["os_threads_after"], r["cpu_per_wall"]))
        for key in ("in_process", "subprocess"):
            rs = threads[key]
            if len(rs) >= 2 and rs[-1]["render_s"] > 0:
                threads[key + "_speedup"] = rs[0]["render_s"] / rs[-1]["render_s"]
        result["threads"] = threads

        # The largest volume (issue 3's 256^3 in the full report) in volume_repeats fresh
        # workers, one after the other: this machine's speed drifts by up to 1.5x over minutes,
        # so one run says little. Its row gives the median and every run.
        rows = []
        largest = max(self.cfg["volume_sizes"])
        for n in self.cfg["volume_sizes"]:
            r = _median_run([self._worker(["reduce", str(n), str(self.cfg["volume_target"])])
                             for _ in range(self.cfg["volume_repeats"] if n == largest else 1)])
            rows.append(r)
            self.progress("scaling: reduce synthetic %d^3 to %d tetrahedra: %s s, peak %.0f MB"
                          % (n, r["tets"], " / ".join("%.2f" % x for x in r["seconds_runs"]),
                             r["peak_rss_mb"]))
        result["reduction"] = {"target": self.cfg["volume_target"], "rows": rows,
                               "exponent": fit_power([r["voxels"] for r in rows],
                                                     [r["seconds"] for r in rows])}
        # The same size on this report's real data (resampled to largest^3: real data sets here
        # are smaller), with the defaults (the passes on a voxel sublattice where the data is
        # smooth at the voxel scale, as resampled data is), with every voxel (the former
        # default) and without coarsening (faster, larger error), alternating so that all see
        # the same drift of the machine.
        variants = [("defaults", {}), ("OptimizationVoxelStride 1", {"OptimizationVoxelStride": 1}),
                    ("CoarseningFraction 0", {"CoarseningFraction": 0.0})]
        runs = {label: [] for label, _ in variants}
        for _ in range(self.cfg["volume_repeats"]):
            for label, options in variants:
                runs[label].append(self._worker(["reduce-data", self.name, str(largest),
                                                 str(self.cfg["volume_target"]),
                                                 json.dumps(options)]))
        real = []
        for label, _ in variants:
            r = _median_run(runs[label])
            r["variant"] = label
            real.append(r)
            self.progress("scaling: reduce %s resampled to %d^3 to %d tetrahedra (%s): %s s, "
                          "relative RMS %.5f, peak %.0f MB"
                          % (self.name, largest, r["tets"], label,
                             " / ".join("%.2f" % x for x in r["seconds_runs"]),
                             r["relative_rms_error"], r["peak_rss_mb"]))
        result["reduction_real"] = real
        self.scaling_result = result

    # -- analysis and output -------------------------------------------------------------------

    def measure_skipping(self, grid, label, mapper=None):
        """Empty-space skipping on and off on one mesh (same camera, transfer function, size):
        render time, the rebuild of the visible region, cell steps, entries, visible
        tetrahedra, and the largest difference between the two images."""
        rows = getattr(self, "skip_result", [])
        done, images = {}, {}
        # Every "on" render first: a reused mapper keeps the vertex lists skipping needs, and
        # turning skipping off drops them, so on again would rebuild the whole mesh.
        for skip in (True, False):
            for integration in ("stiff", "trapezoid"):
                m = mapper if mapper is not None else make_tetracast(grid)
                configure_tetracast(m, integration, 0.99, "exponential")
                m.SetSkipEmptySpace(skip)
                rgb, t, pre = time_tetracast(m, self.prop, self.camera, self.size,
                                             self.cfg["repeats"])
                images[integration, skip] = rgb
                done[integration, skip] = {
                    "mesh": label, "tets": grid.GetNumberOfCells(),
                    "variant": "%s/0.99" % integration, "skip": skip, "render_s": t,
                    "preprocess_s": pre, "cell_steps": m.GetNumberOfCellSteps(),
                    "entries": m.GetNumberOfEntries(),
                    "visible_tets": m.GetNumberOfVisibleTetrahedra(),
                    "lost_rays": m.GetNumberOfLostRays(),
                    "memory_mb": m.GetPreprocessedMemory() / 1e6}
        for integration in ("stiff", "trapezoid"):
            off, on = done[integration, False], done[integration, True]
            on["max_difference"] = float(
                np.abs(images[integration, True] - images[integration, False]).max())
            on["speedup"] = off["render_s"] / max(on["render_s"], 1e-9)
            rows += [off, on]
            self.progress("empty-space skipping on %s (%d tets, %s): %.3f -> %.3f s, cell steps "
                          "%d -> %d, visible %d, max difference %.2g"
                          % (label, grid.GetNumberOfCells(), integration, off["render_s"],
                             on["render_s"], off["cell_steps"], on["cell_steps"],
                             on["visible_tets"], on["max_difference"]))
        if mapper is not None:
            mapper.SetSkipEmptySpace(True)
        self.skip_result = rows

    def omit_empty(self):
        """Issue 3's "leave out what the scene does not need": the largest level reduced again
        with OmitEmptyCells, dropping the cells where the data lies below the transfer
        function's transparent range, at the same count target (which then counts kept cells
        only). Against the full-box mesh: cells, the error at the voxels the transfer function
        shows, and the default render's time and image error."""
        lo = transparent_below(self.prop)
        if lo is None or not self.meshes:
            self.skipped.append({"part": "omit empty cells",
                                 "reason": "the transfer function has no transparent range"})
            return
        target = max(self.meshes)
        rows = []
        for omit in (False, True):
            if omit:
                _, grid, t_red = reduce(self.image, target, keep_from=lo)
            else:
                grid = self.meshes[target]
                t_red = next(r["reduction_s"] for r in self.rows
                             if r["method"] == "tetracast adaptive" and r["target"] == target)
            rms, uncovered = in_range_voxel_error(self.image, grid, lo)
            mapper = make_tetracast(grid, *DEFAULT_VARIANT, "exponential")
            rgb, t, pre = time_tetracast(mapper, self.prop, self.camera, self.size,
                                         self.cfg["repeats"])
            err = image_error(rgb, self.ref_exp)
            rows.append({"mesh": "kept region (OmitEmptyCells)" if omit else "whole box",
                         "target": target, "tets": grid.GetNumberOfCells(),
                         "vertices": grid.GetNumberOfPoints(), "keep_from": lo,
                         "reduction_s": t_red, "in_range_relative_rms": rms,
                         "uncovered_in_range_voxels": uncovered, "render_s": t,
                         "preprocess_s": pre, "rmse255": err["rmse255"],
                         "memory_mb": mapper.GetPreprocessedMemory() / 1e6,
                         "lost_rays": mapper.GetNumberOfLostRays()})
            self.progress("omit empty cells: %s, %d tets, in-range RMS %.5f, render %.3f s, "
                          "%.2f/255" % (rows[-1]["mesh"], rows[-1]["tets"], rms, t,
                                        err["rmse255"]))
        self.omit_result = rows

    def blend_modes(self):
        """Issue 5: iso-surface rendering (smooth and flat gradients), shaded and unshaded
        direct volume rendering and MIP on the same (largest) mesh, same camera and size."""
        from vtkmodules.vtkCommonDataModel import vtkPiecewiseFunction
        from vtkmodules.vtkRenderingCore import vtkColorTransferFunction, vtkVolumeProperty

        from . import scene

        if not getattr(self, "meshes", None):
            return
        target = max(self.meshes)
        grid = self.meshes[target]
        self.measure_skipping(grid, "adaptive")
        lo, hi = self.range
        iso = vtkVolumeProperty()
        ctf, pwf = vtkColorTransferFunction(), vtkPiecewiseFunction()
        for frac, alpha, rgb in ((0.3, 0.4, (0.9, 0.6, 0.5)), (0.55, 1.0, (1.0, 1.0, 0.9))):
            v = lo + frac * (hi - lo)
            ctf.AddRGBPoint(v, *rgb)
            pwf.AddPoint(v, alpha)
        for k, frac in enumerate((0.3, 0.55)):
            iso.GetIsoSurfaceValues().SetValue(k, lo + frac * (hi - lo))
        iso.SetColor(ctf)
        iso.SetScalarOpacity(pwf)
        iso.SetAmbient(0.15)
        iso.SetDiffuse(0.85)
        iso.SetSpecular(0.2)
        shaded = scene.make_property(self.range, self.preset, bounds=self.image.GetBounds(),
                                     shade=True)
        # Cell scalars: the mesh's values averaged per cell, rendered constant per cell.
        from vtkmodules.vtkFiltersCore import vtkPointDataToCellData
        p2c = vtkPointDataToCellData()
        p2c.SetInputData(grid)
        p2c.PassPointDataOff()
        p2c.Update()
        cell_grid = p2c.GetOutput()
        cases = [("composite", self.prop, "composite", True),
                 ("composite, cell scalars", self.prop, "cells", True),
                 ("composite shaded", shaded, "composite", True),
                 ("maximum intensity", self.prop, "mip", True),
                 ("iso-surfaces, smooth gradients", iso, "iso", True),
                 ("iso-surfaces, flat gradients", iso, "iso", False)]
        rows = []
        composite_rgb = None
        for label, prop, blend, smooth in cases:
            mapper = make_tetracast(cell_grid if blend == "cells" else grid, "stiff", 0.99,
                                    "exponential")
            if blend == "mip":
                mapper.SetBlendModeToMaximumIntensity()
            elif blend == "iso":
                mapper.SetBlendModeToIsoSurface()
            mapper.SetSmoothGradients(smooth)
            rgb, t, pre = time_tetracast(mapper, prop, self.camera, self.size,
                                         self.cfg["repeats"])
            rows.append({"mode": label, "tets": grid.GetNumberOfCells(), "render_s": t,
                         "preprocess_s": pre,
                         "memory_mb": mapper.GetPreprocessedMemory() / 1e6,
                         "cell_steps_per_ray": mapper.GetNumberOfCellSteps()
                         / max(1, mapper.GetNumberOfRaysHit()),
                         "lost_rays": mapper.GetNumberOfLostRays()})
            if blend == "composite" and label == "composite":
                composite_rgb = rgb
            if blend == "cells" and composite_rgb is not None:
                # How much averaging the values per cell changes the picture (the report's
                # 8-bit error, as everywhere else).
                rows[-1]["rmse255_vs_point_composite"] = image_error(rgb, composite_rgb)["rmse255"]
            self.progress("blend mode %-32s render %.3f s, preprocessing %.3f s, %.1f MB"
                          % (label, t, pre, rows[-1]["memory_mb"]))
            if blend == "iso" and smooth:
                self.images["iso-surfaces %d" % grid.GetNumberOfCells()] = rgb
        self.blend_result = rows

    def stability(self):
        """Issue 7: the stability suite's per-case summary (Testing/Stability/TestStability),
        run from the build tree that holds this package; --quick runs the stiff-optics cases."""
        import subprocess
        import tempfile

        here = os.path.dirname(os.path.abspath(__file__))
        candidates = [os.environ.get("TETRACAST_STABILITY_BIN", ""),
                      os.path.join(here, "..", "..", "..", "..", "Testing", "Stability",
                                   "TestStability")]
        exe = next((c for c in candidates if c and os.access(c, os.X_OK)), None)
        if not exe:
            self.progress("stability suite: TestStability not found (build tree only); skipped")
            self.stability_result = None
            return
        with tempfile.TemporaryDirectory() as tmp:
            out = os.path.join(tmp, "stability.json")
            argv = [exe, "--json", out] + (["--filter", "stiff."] if self.quick else [])
            proc = subprocess.run(argv, capture_output=True, text=True, timeout=900)
            if not os.path.exists(out):
                self.progress("stability suite failed to run: %s" % proc.stderr[-300:])
                self.stability_result = None
                return
            with open(out) as f:
                self.stability_result = json.load(f)
        cases = self.stability_result.get("cases", [])
        self.progress("stability suite: %d cases, %d failed"
                      % (len(cases), sum(1 for c in cases if not c.get("pass"))))

    def table1(self):
        """The paper's Table 1: default TetraCast at each level, then the full resolution."""
        rows = []
        for r in self.rows:
            if r["method"] == "tetracast adaptive" and r["variant"] == "%s/%g" % DEFAULT_VARIANT:
                rows.append({"plate": "level %d" % r["target"], "method": "tetracast adaptive",
                             "cells": r["tets"], "vertices": r["vertices"],
                             "vertices_percent": 100.0 * r["vertices"] / self.voxels,
                             "reduction_s": r["reduction_s"], "preprocess_s": r["preprocess_s"],
                             "render_s": r["render_s"], "rmse255": r["rmse255"],
                             "psnr": r["psnr"], "ssim": r["ssim"],
                             "rmse255_vs_mesh_reference": r["rmse255_vs_mesh_reference"],
                             "approximation_rmse255": r["approximation_rmse255"],
                             "l2_relative_rms": r["l2_relative_rms"]})
        for r in self.rows:
            if r["method"] == "fixed-point" and r["samples_per_voxel"] == 2.0:
                rows.append({"plate": "full resolution", "method": "fixed-point 2 samples/voxel",
                             "cells": self.cells, "vertices": self.voxels,
                             "vertices_percent": 100.0, "reduction_s": None,
                             "preprocess_s": r["preprocess_s"], "render_s": r["render_s"],
                             "rmse255": r["rmse255"], "psnr": r["psnr"], "ssim": r["ssim"]})
            if r["method"] == "tetracast full mesh" and r["variant"] == "%s/%g" % DEFAULT_VARIANT:
                rows.append({"plate": "full resolution", "method": "tetracast full mesh",
                             "cells": r["tets"], "vertices": r["vertices"],
                             "vertices_percent": 100.0, "reduction_s": r["reduction_s"],
                             "preprocess_s": r["preprocess_s"], "render_s": r["render_s"],
                             "rmse255": r["rmse255"], "psnr": r["psnr"], "ssim": r["ssim"],
                             "rmse255_vs_mesh_reference": r["rmse255_vs_mesh_reference"]})
        return rows

    def approximation(self):
        """Issue 3's target: the voxel RMS of the adaptive L2 mesh against uniform downsampling
        + vtkDataSetTriangleFilter at about the same count, level by level."""
        ad = [r for r in self.rows if r["method"] == "tetracast adaptive"
              and r["variant"] == "%s/%g" % DEFAULT_VARIANT]
        un = {r["target"]: r for r in self.rows if r["method"] == "uniform + tetracast"}
        out = []
        for a in ad:
            u = un.get(a["target"])
            if u is None:
                continue
            out.append({"target": a["target"], "adaptive_tets": a["tets"],
                        "adaptive_relative_rms": a["l2_relative_rms"],
                        "adaptive_relative_max": a.get("l2_relative_max"),
                        "uniform_tets": u["tets"], "uniform_grid": u["grid"],
                        "uniform_relative_rms": u["voxel_relative_rms"],
                        "uniform_relative_max": u["voxel_relative_max"],
                        "ratio": a["l2_relative_rms"] / max(u["voxel_relative_rms"], 1e-300)})
        return out

    def early_termination(self):
        """The paper's check that the speed-up factor of early termination stays constant:
        full-mesh over reduced-mesh time, with termination off and at 0.8."""
        out = []
        full = {r["variant"]: r for r in self.rows if r["method"] == "tetracast full mesh"}
        for r in self.rows:
            if r["method"] != "tetracast adaptive" or r["integration"] != "stiff":
                continue
            f = full.get(r["variant"])
            if f:
                out.append({"target": r["target"], "tets": r["tets"], "variant": r["variant"],
                            "full_over_reduced": f["render_s"] / r["render_s"]})
        return out

    def ratios(self):
        """Where TetraCast stands against each baseline at matching error.

        For every baseline render (error e, time t_b) the fastest TetraCast adaptive render (any
        option, same opacity convention) with error <= e is found; the ratio t_b / t_tc above 1
        means TetraCast is faster at that error. Frame time (render only) and total time (also
        reduction and preprocessing, a one-off cost per data set) are both given."""
        out = []
        groups = {"exponential": "tetracast adaptive", "linear": "tetracast adaptive (linear)"}
        for b in self.rows:
            if b["method"] in ("reference", "tetracast adaptive", "tetracast adaptive (linear)"):
                continue
            conv = b["convention"]
            # One ray per pixel here and in the matching-error ratio; adaptive image refinement
            # only in the separate same-mesh column below.
            below = [r for r in self.rows if r["method"] == groups[conv]
                     and r["rmse"] <= b["rmse"] + 1e-12]
            candidates = [r for r in below if not r.get("image_refinement_255")]
            entry = {"baseline": b["method"], "variant": b["variant"], "tets": b.get("tets"),
                     "convention": conv, "baseline_rmse255": b["rmse255"],
                     "baseline_render_s": b["render_s"], "baseline_total_s": b["total_s"]}
            if not candidates:
                best = min(r["rmse255"] for r in self.rows if r["method"] == groups[conv])
                entry.update({"tetracast": None, "frame_ratio": None, "total_ratio": None,
                              "verdict": "TetraCast does not reach this error (its best is "
                                         "%.2f/255)" % best})
            else:
                fast = min(candidates, key=lambda r: r["render_s"])
                fast_total = min(candidates, key=lambda r: r["total_s"])
                fr = b["render_s"] / fast["render_s"]
                tr = b["total_s"] / fast_total["total_s"]
                entry.update({"tetracast": "%d tets %s" % (fast["tets"], fast["variant"]),
                              "tetracast_rmse255": fast["rmse255"],
                              "tetracast_render_s": fast["render_s"], "frame_ratio": fr,
                              "tetracast_total_s": fast_total["total_s"], "total_ratio": tr,
                              "verdict": ("TetraCast faster" if fr > 1.0
                                          else "TetraCast NOT faster") + " per frame, "
                              + ("faster" if tr > 1.0 else "NOT faster") + " including "
                              "reduction and preprocessing"})
            # The issue's own comparison: the same mesh (tetrahedra count), transfer function
            # and camera; the fastest TetraCast option whose error is below the baseline's.
            # "same_mesh_": one ray per pixel; "same_mesh_any_": adaptive image refinement too.
            for prefix, pool in (("same_mesh_", candidates), ("same_mesh_any_", below)):
                same = [r for r in pool if b.get("tets") and r.get("tets") == b["tets"]]
                if same:
                    f = min(same, key=lambda r: r["render_s"])
                    entry.update({prefix + "tetracast": f["variant"],
                                  prefix + "rmse255": f["rmse255"],
                                  prefix + "render_s": f["render_s"],
                                  prefix + "ratio": b["render_s"] / f["render_s"]})
            out.append(entry)
        return out

    def meta(self):
        cpu = "unknown"
        try:
            with open("/proc/cpuinfo") as f:
                for line in f:
                    if line.startswith("model name"):
                        cpu = line.split(":", 1)[1].strip()
                        break
        except OSError:
            pass
        from vtkmodules.vtkCommonCore import vtkSMPTools, vtkVersion

        commit = None
        try:
            here = os.path.dirname(os.path.abspath(__file__))
            src = os.path.join(here, "_source_dir.txt")
            root = open(src).read().strip() if os.path.exists(src) else here
            commit = subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"],
                                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                    universal_newlines=True, timeout=10).stdout.strip() or None
        except (OSError, subprocess.SubprocessError):
            pass
        return {"dataset": self.name, "original_dimensions": list(self.original_dims),
                "dimensions": list(self.dims), "shrink": self.cfg["shrink"],
                "spacing": list(self.image.GetSpacing()), "scalar_range": list(self.range),
                "voxels": self.voxels, "image_size": list(self.size), "preset": self.preset,
                "view": self.view, "quick": self.quick, "config": self.cfg,
                "date": datetime.datetime.now().isoformat(timespec="seconds"),
                "cpu": cpu, "nproc": os.cpu_count(), "load_average_start": self.load_at_start,
                "load_average": list(os.getloadavg()),
                "python": platform.python_version(), "vtk": vtkVersion.GetVTKVersion(),
                "smp_backend": vtkSMPTools.GetBackend(), "git_commit": commit,
                "load_average_during": {"min": min(self.progress.loads or [0.0]),
                                        "mean": float(np.mean(self.progress.loads or [0.0])),
                                        "max": max(self.progress.loads or [0.0]),
                                        "samples": len(self.progress.loads)},
                "wall_s": self.progress.elapsed(), "peak_rss_mb": peak_rss_mb(),
                "timing": "render_s: fastest of %d renders after preprocessing "
                          "(window mappers: after a first render that holds their setup)"
                          % self.cfg["repeats"]}

    def write(self):
        from . import report_plots

        os.makedirs(self.output, exist_ok=True)
        self.reference["self_error"] = image_error(self.ref_exp, self.ref_exp)
        how = ("full-resolution volume tetrahedralized with vtkDataSetTriangleFilter (5 "
               "tetrahedra per voxel cell) and rendered with vtkTetraRayCastMapper in Reference "
               "integration mode, early termination off; a second one with the linear opacity "
               "convention for VTK's unstructured mappers")
        if self.reference.get("tiled"):
            how += ("; tiled: %d slabs along %s sharing one voxel plane, each tetrahedralized "
                    "and rendered to premultiplied float RGBA over a transparent background, "
                    "composited front to back in visibility order, then over the background"
                    % (len(self.reference["slabs"]), self.reference["axis"]))
        self.reference["how"] = how
        fine = [r for r in self.rows if r["method"] == "fixed-point fine"]
        if fine:
            self.reference["fixed_point_fine_distance"] = {
                k: fine[0][k] for k in ("rmse255", "psnr", "ssim", "samples_per_voxel")}
        result = {"meta": self.meta(), "reference": self.reference, "table1": self.table1(),
                  "runs": self.rows, "ratios": self.ratios(),
                  "early_termination_factor": self.early_termination(),
                  "scaling": getattr(self, "scaling_result", None),
                  "blend_modes": getattr(self, "blend_result", None),
                  "empty_space_skipping": getattr(self, "skip_result", None),
                  "omit_empty_cells": getattr(self, "omit_result", None),
                  "approximation": self.approximation(),
                  "meshing_strategies": getattr(self, "strategy_result", None),
                  "stability": getattr(self, "stability_result", None),
                  "skipped": self.skipped}
        with open(os.path.join(self.output, "results.json"), "w") as f:
            json.dump(result, f, indent=1, default=float)
        write_csv(os.path.join(self.output, "results.csv"), self.rows)
        write_csv(os.path.join(self.output, "table1.csv"), result["table1"])
        write_csv(os.path.join(self.output, "ratios.csv"), result["ratios"])
        if result["meshing_strategies"]:
            write_csv(os.path.join(self.output, "strategies.csv"),
                      result["meshing_strategies"]["levels"])
        report_plots.error_vs_time(result, os.path.join(self.output, "error_vs_time.png"))
        report_plots.time_vs_tets(result, os.path.join(self.output, "time_vs_tets.png"))
        if result["approximation"]:
            report_plots.approximation(result, os.path.join(self.output, "approximation.png"))
        if result["scaling"]:
            report_plots.scaling(result, os.path.join(self.output, "scaling.png"))
        report_plots.plate(result, self.images, os.path.join(self.output, "plate.png"))
        write_markdown(result, os.path.join(self.output, "summary.md"))
        self.progress("wrote %s" % os.path.abspath(self.output))
        return result


def peak_rss_mb():
    """Peak resident memory of this process, MB. (Not RUSAGE_CHILDREN: on Linux a child's
    maximum starts from its parent's size at fork, so it would repeat this figure; the workers
    report their own VmHWM.)"""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kilobytes


def fit_power(x, y):
    """Exponent b of y = a x^b by least squares in log-log (None with fewer than 2 points)."""
    pts = [(math.log(a), math.log(b)) for a, b in zip(x, y) if a > 0 and b > 0]
    if len(pts) < 2:
        return None
    lx, ly = np.array(pts).T
    return float(np.polyfit(lx, ly, 1)[0])


def write_csv(path, rows):
    keys = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (json.dumps(v) if isinstance(v, (list, dict)) else v)
                        for k, v in r.items()})


def _f(v, fmt="%.3f"):
    return "-" if v is None else fmt % v


def write_markdown(result, path):
    """summary.md: the tables a reader wants first, in Markdown, from the result itself."""
    m = result["meta"]
    ref = result["reference"]
    lines = ["# TetraCast report: %s" % m["dataset"], "",
             "%s voxels (%s), %dx%d images, %s transfer function. Run %s on %s (%d cores), "
             "load average (1 min) %.1f at the start and %.1f at the end, VTK %s, SMP %s, commit %s."
             % ("x".join(str(d) for d in m["dimensions"]),
                "shrunk %dx" % m["shrink"] if m["shrink"] > 1 else "full resolution",
                m["image_size"][0], m["image_size"][1], m["preset"], m["date"], m["cpu"],
                m["nproc"], m.get("load_average_start", [float("nan")])[0],
                m["load_average"][0], m["vtk"], m["smp_backend"], m["git_commit"]),
             "", "Report run time %s s, peak memory of the report process %s MB (the scaling "
             "workers' own peaks are in their table); 1-minute load average during the run "
             "%s..%s (mean %s, sampled at every progress line)."
             % (_f(m.get("wall_s"), "%.0f"), _f(m.get("peak_rss_mb"), "%.0f"),
                _f(m.get("load_average_during", {}).get("min"), "%.1f"),
                _f(m.get("load_average_during", {}).get("max"), "%.1f"),
                _f(m.get("load_average_during", {}).get("mean"), "%.1f")),
             "", "Reference: %s; %d tetrahedra, render %.2f s, preprocessing %.1f s, %.0f MB of "
             "mapper data%s. Finest fixed-point image (%g samples/voxel) against it: RMSE "
             "%s/255." % (
                 ref["how"], ref["tets"], ref["render_s"], ref["preprocess_s"], ref["memory_mb"],
                 " at most per slab" if ref.get("tiled") else "",
                 ref.get("fixed_point_fine_distance", {}).get("samples_per_voxel", float("nan")),
                 _f(ref.get("fixed_point_fine_distance", {}).get("rmse255"), "%.2f")),
             ""] + (["## Skipped", ""] + ["- %s: %s" % (k["part"], k["reason"])
                                          for k in result.get("skipped") or []] + [""]
                    if result.get("skipped") else []) + [
             "## Table 1 (TetraCast stiff-aware, early termination 0.99)", "",
             "| plate | method | cells | vertices | % vertices | reduction s | preprocessing s "
             "| render s | RMSE/255 | PSNR dB | SSIM | RMSE/255 vs same mesh | approximation "
             "RMSE/255 |", "|" + "---|" * 13]
    for r in result["table1"]:
        lines.append("| %s | %s | %d | %d | %.3f | %s | %s | %s | %s | %s | %s | %s | %s |" % (
            r["plate"], r["method"], r["cells"], r["vertices"], r["vertices_percent"],
            _f(r["reduction_s"], "%.2f"), _f(r["preprocess_s"]), _f(r["render_s"]),
            _f(r["rmse255"], "%.2f"), _f(r["psnr"], "%.1f"), _f(r["ssim"], "%.4f"),
            _f(r.get("rmse255_vs_mesh_reference"), "%.2f"),
            _f(r.get("approximation_rmse255"), "%.2f")))
    lines += ["", "## Every render", "",
              "| method | variant | tets | convention | preprocessing s | render s | RMSE/255 "
              "| SSIM | RMSE/255 vs same mesh | RMSE/255 vs fixed-point fine |", "|" + "---|" * 10]
    for r in result["runs"]:
        lines.append("| %s | %s | %s | %s | %s | %s | %s | %s | %s | %s |" % (
            r["method"], r["variant"], r.get("tets", "-"), r["convention"],
            _f(r.get("preprocess_s")), _f(r["render_s"]), _f(r["rmse255"], "%.2f"),
            _f(r["ssim"], "%.4f"), _f(r.get("rmse255_vs_mesh_reference"), "%.2f"),
            _f(r.get("rmse255_vs_trilinear_reference"), "%.2f")))
    lines += ["", "## TetraCast against each baseline at matching error", "",
              "Ratio = baseline time / time of the fastest TetraCast adaptive render (any option, "
              "same opacity convention) whose error is at most the baseline's. Above 1: "
              "TetraCast faster.", "",
              "| baseline | variant | tets | baseline RMSE/255 | baseline s | TetraCast | "
              "TetraCast RMSE/255 | TetraCast s | frame ratio | total ratio | verdict |",
              "|" + "---|" * 11]
    for q in result["ratios"]:
        lines.append("| %s | %s | %s | %.2f | %.3f | %s | %s | %s | %s | %s | %s |" % (
            q["baseline"], q["variant"], q.get("tets") or "-", q["baseline_rmse255"],
            q["baseline_render_s"], q.get("tetracast") or "-",
            _f(q.get("tetracast_rmse255"), "%.2f"), _f(q.get("tetracast_render_s")),
            _f(q.get("frame_ratio"), "%.2f"), _f(q.get("total_ratio"), "%.2f"), q["verdict"]))
    ap = result.get("approximation") or []
    if ap:
        lines += ["", "## Approximation against uniform downsampling (voxel RMS)", "",
                  "Error of the mesh's linear function at every voxel, RMS and maximum relative "
                  "to the data range: the adaptive L2 mesh (reduction filter, defaults) against "
                  "the volume resampled on a coarser grid and tetrahedralized "
                  "(vtkDataSetTriangleFilter), at about the same count. Issue 3's target: ratio "
                  "at most 0.5.", "",
                  "| level | adaptive tets | adaptive RMS | adaptive max | uniform tets (grid) | "
                  "uniform RMS | uniform max | ratio |", "|" + "---|" * 8]
        for a in ap:
            lines.append("| %d | %d | %.5f | %s | %d (%s) | %.5f | %.4f | %.3f |" % (
                a["target"], a["adaptive_tets"], a["adaptive_relative_rms"],
                _f(a.get("adaptive_relative_max"), "%.4f"), a["uniform_tets"],
                "x".join(str(v) for v in a["uniform_grid"]), a["uniform_relative_rms"],
                a["uniform_relative_max"], a["ratio"]))
    ms = result.get("meshing_strategies")
    if ms:
        lines += ["", "## Meshing strategies (MeshingStrategy)", "",
                  "The same reduction with each strategy, level by level: %s (the default: %s) "
                  "and %s (%s), each fitted the same way. L2 relative RMS and maximum over the "
                  "voxels, reduction time in this process; ratio: RMS over the uniform grid's "
                  "at that level." % (ms["default"], ms["default_how"], ms["other"],
                                      ms["other_how"]), "",
                  "| level | %s tets | RMS | max | s | ratio | %s tets | RMS | max | s | ratio "
                  "| lower RMS | time %s / %s |" % (ms["default"], ms["other"], ms["other"],
                                                     ms["default"]), "|" + "---|" * 13]
        for lv in ms["levels"]:
            lines.append("| %d | %d | %.5f | %.4f | %.2f | %s | %d | %.5f | %.4f | %.2f | %s | "
                         "%s | %.2f |" % (
                             lv["target"], lv["default_tets"], lv["default_relative_rms"],
                             lv["default_relative_max"], lv["default_s"],
                             _f(lv["default_uniform_ratio"]), lv["other_tets"],
                             lv["other_relative_rms"], lv["other_relative_max"], lv["other_s"],
                             _f(lv["other_uniform_ratio"]), lv["lower_rms"],
                             lv["time_ratio_other_over_default"]))
        lines += ["", "The default (%s) has the lower RMS at %d of %d levels; %s takes %.2fx "
                  "its time (median over the levels)." % (
                      ms["default"], ms["default_lower_rms_levels"], ms["number_of_levels"],
                      ms["other"], ms["median_time_ratio_other_over_default"])]
    same = [q for q in result["ratios"] if q.get("same_mesh_ratio")]
    if same:
        lines += ["", "On the same mesh (same tetrahedra, transfer function and camera): the "
                  "fastest TetraCast option whose error is below the baseline's, with one ray "
                  "per pixel, and with any option including adaptive image refinement "
                  "(+refineN: neighbouring rays that agree within N/255 are interpolated).", "",
                  "| baseline | tets | baseline RMSE/255 | baseline s | TetraCast option | "
                  "TetraCast RMSE/255 | TetraCast s | ratio | any option | RMSE/255 | s | "
                  "ratio |", "|" + "---|" * 12]
        for q in same:
            lines.append("| %s | %s | %.2f | %.3f | %s | %.2f | %.3f | %.2f | %s | %s | %s | "
                         "%s |" % (
                             q["baseline"], q["tets"], q["baseline_rmse255"],
                             q["baseline_render_s"], q["same_mesh_tetracast"],
                             q["same_mesh_rmse255"], q["same_mesh_render_s"],
                             q["same_mesh_ratio"], q.get("same_mesh_any_tetracast", "-"),
                             _f(q.get("same_mesh_any_rmse255"), "%.2f"),
                             _f(q.get("same_mesh_any_render_s"), "%.3f"),
                             _f(q.get("same_mesh_any_ratio"), "%.2f")))
    s = result.get("scaling")
    if s:
        lines += ["", "## Scaling", "", "Render time against image size (%d tets):" %
                  s["image_size"]["tets"], "", "| size | TetraCast s | fixed point 2 spv s |",
                  "|---|---|---|"]
        for r in s["image_size"]["rows"]:
            lines.append("| %d | %.3f | %.3f |" % (r["size"], r["tetracast_s"],
                                                  r["fixed_point_2spv_s"]))
        lines.append("")
        lines.append("TetraCast time ~ pixels^%s." % _f(s["image_size"]["tetracast_exponent"],
                                                        "%.2f"))
        t = s["threads"]
        lines += ["", "Threads (%s backend):" % t["backend"], "",
                  "| how | threads | render s | estimated threads | OS threads | CPU/wall |",
                  "|---|---|---|---|---|---|"]
        for r in t["in_process"]:
            lines.append("| vtkSMPTools.Initialize(n) | %d | %.3f | %d | - | %.2f |" % (
                r["threads"], r["render_s"], r["estimated_threads"], r["cpu_per_wall"]))
        for r in t["subprocess"]:
            lines.append("| VTK_SMP_MAX_THREADS=n | %d | %.3f | %d | %s | %.2f |" % (
                r["threads"], r["render_s"], r["smp_estimated_threads"], r["os_threads_after"],
                r["cpu_per_wall"]))
        lines.append("")
        lines.append("Speed-up 1 -> 2 threads: in process %s, subprocess %s." % (
            _f(t.get("in_process_speedup"), "%.2f"), _f(t.get("subprocess_speedup"), "%.2f")))
        red = s["reduction"]
        lines += ["", "Reduction of a synthetic smooth volume to %d tetrahedra (seconds: the median "
                  "of the runs, the lower middle one of an even count; each run in a fresh worker process, "
                  "one after the other):"
                  % red["target"],
                  "", "| volume | voxels | seconds | runs | tets | relative RMS | peak RSS MB |",
                  "|---|---|---|---|---|---|---|"]
        for r in red["rows"]:
            lines.append("| %d^3 | %d | %.2f | %s | %d | %.4f | %.0f |" % (
                r["n"], r["voxels"], r["seconds"],
                " / ".join("%.2f" % x for x in r.get("seconds_runs", [r["seconds"]])), r["tets"],
                r["relative_rms_error"], r["peak_rss_mb"]))
        lines.append("")
        lines.append("Fitted growth: time ~ voxels^%s." % _f(red["exponent"], "%.2f"))
        real = s.get("reduction_real") or []
        if real:
            lines += ["", "The same size on this report's data set, resampled trilinearly to "
                      "N^3 over its bounds (runs alternate between the settings):", "",
                      "| data | volume | settings | seconds | runs | tets | relative RMS | "
                      "peak RSS MB |", "|---|---|---|---|---|---|---|---|"]
            for r in real:
                lines.append("| %s (%s) | %d^3 | %s | %.2f | %s | %d | %.5f | %.0f |" % (
                    os.path.basename(r["dataset"]), r["scalar_type"], r["n"], r["variant"],
                    r["seconds"], " / ".join("%.2f" % x for x in r["seconds_runs"]), r["tets"],
                    r["relative_rms_error"], r["peak_rss_mb"]))
    et = result.get("early_termination_factor") or []
    if et:
        lines += ["", "## Early termination: full-mesh time / reduced-mesh time (stiff-aware)",
                  "", "| tets | ert 1 | ert 0.99 | ert 0.8 |", "|---|---|---|---|"]
        by = {}
        for e in et:
            by.setdefault(e["tets"], {})[e["variant"]] = e["full_over_reduced"]
        for tets in sorted(by):
            lines.append("| %d | %s | %s | %s |" % (
                tets, _f(by[tets].get("stiff/1"), "%.1f"), _f(by[tets].get("stiff/0.99"), "%.1f"),
                _f(by[tets].get("stiff/0.8"), "%.1f")))
    bm = result.get("blend_modes") or []
    if bm:
        lines += ["", "## Blend modes on the same mesh (%d tetrahedra)" % bm[0]["tets"], "",
                  "| mode | render s | preprocessing s | preprocessed MB | cell steps / hit ray "
                  "| lost rays |", "|---|---|---|---|---|---|"]
        for r in bm:
            mode = r["mode"]
            if "rmse255_vs_point_composite" in r:
                mode += " (%.1f/255 from the point-scalar composite)" % r[
                    "rmse255_vs_point_composite"]
            lines.append("| %s | %.3f | %.3f | %.1f | %.1f | %d |" % (
                mode, r["render_s"], r["preprocess_s"], r["memory_mb"],
                r["cell_steps_per_ray"], r["lost_rays"]))
    sk = result.get("empty_space_skipping") or []
    if sk:
        lines += ["", "## Empty-space skipping (SkipEmptySpace, default on) against walking every "
                  "cell", "",
                  "| mesh | tets | variant | skipping | render s | preprocessing s | cell steps "
                  "| entries | visible tets | lost rays | speed-up | max image difference |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in sk:
            lines.append("| %s | %d | %s | %s | %.3f | %.3f | %d | %d | %d | %d | %s | %s |" % (
                r["mesh"], r["tets"], r["variant"], "on" if r["skip"] else "off", r["render_s"],
                r["preprocess_s"], r["cell_steps"], r["entries"], r["visible_tets"],
                r["lost_rays"], _f(r.get("speedup"), "%.2fx"),
                _f(r.get("max_difference"), "%.2g")))
    om = result.get("omit_empty_cells") or []
    if om:
        lines += ["", "## Omitting empty cells (OmitEmptyCells) at the same count target", "",
                  "Cells are dropped where the data lies below %s, where the transfer function is "
                  "transparent; the count target then counts the kept cells only. In-range RMS: "
                  "the mesh's function at the voxels at or above that value, relative to the data "
                  "range." % _f(om[0]["keep_from"], "%g"), "",
                  "| mesh | target | tets | vertices | reduction s | in-range RMS | uncovered "
                  "in-range voxels | render s | preprocessed MB | RMSE/255 | lost rays |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in om:
            lines.append("| %s | %d | %d | %d | %.2f | %.5f | %d | %.3f | %.1f | %.2f | %d |" % (
                r["mesh"], r["target"], r["tets"], r["vertices"], r["reduction_s"],
                r["in_range_relative_rms"], r["uncovered_in_range_voxels"], r["render_s"],
                r["memory_mb"], r["rmse255"], r["lost_rays"]))
    st = result.get("stability")
    if st:
        lines += ["", "## Stability suite (Testing/Stability, docs/STABILITY.md)", "",
                  "| case | tries | rays | lost | recovered | step limit | max error | bound "
                  "| pass |", "|---|---|---|---|---|---|---|---|---|"]
        for c in st.get("cases", []):
            lines.append("| %s | %s | %s | %s | %s | %s | %s | %s | %s |" % (
                c.get("name"), c.get("tries"), c.get("rays"), c.get("lost_rays"),
                c.get("recovered_rays"), c.get("step_limit_rays"), _f(c.get("max_error"), "%.3g"),
                _f(c.get("bound"), "%.3g"), "yes" if c.get("pass") else "**no**"))
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


def run(args):
    """Entry point of ``python3 -m tetracast report``; returns the exit status."""
    # VTK's volume mappers are created through object factories: the OpenGL overrides must be
    # registered before the first vtkFixedPointVolumeRayCastMapper etc. is made.
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401
    import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401

    # VTK's own mappers render in a window: fail now, not after minutes of reference renders.
    from . import scene

    scene.require_window()
    rep = Report(args)
    rep.load()
    rep.references()
    rep.fixed_point()
    rep.full_mesh()
    rep.adaptive_levels()
    rep.uniform_levels()
    rep.meshing_strategies()
    rep.omit_empty()
    rep.blend_modes()
    rep.stability()
    if rep.scaling:
        rep.scaling_runs()
    result = rep.write()
    summary(result)
    return 0


def summary(result):
    """A few lines on stdout: Table 1 and the ratios."""
    print("TetraCast report: %s, %d x %d images" % (result["meta"]["dataset"],
                                                    *result["meta"]["image_size"]))
    print("%-22s %10s %9s %9s %9s %9s %10s" % ("plate", "cells", "vertices", "reduce s",
                                               "prep s", "render s", "RMSE/255"))
    for r in result["table1"]:
        print("%-22s %10d %9d %9s %9.3f %9.3f %10.2f"
              % (r["plate"] if r["method"] == "tetracast adaptive" else r["method"],
                 r["cells"], r["vertices"],
                 "%.2f" % r["reduction_s"] if r["reduction_s"] is not None else "-",
                 r["preprocess_s"] or 0.0, r["render_s"], r["rmse255"]))
    for r in result["ratios"]:
        print("  vs %-22s %-20s RMSE %6.2f: %s%s" % (
            r["baseline"], r["variant"], r["baseline_rmse255"], r["verdict"],
            " (x%.2f frame, x%.2f total)" % (r["frame_ratio"], r["total_ratio"])
            if r["frame_ratio"] else ""))
