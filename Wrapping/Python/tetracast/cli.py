"""Command line of TetraCast: ``python3 -m tetracast <command> ...``.

Commands: ``demo`` (the main job on bundled real data), ``reduce``, ``render``, ``compare``,
``info`` and ``report`` (error against run time). ``python3 -m tetracast <command> --help``
describes each.
"""

import argparse
import os
import sys
import time


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


def _progress(label):
    """A vtkCommand observer printing a progress line on the terminal."""
    state = {"last": -1}

    def observer(obj, _event):
        p = int(obj.GetProgress() * 100)
        if p // 10 != state["last"] // 10:
            state["last"] = p
            sys.stderr.write("\r%s: %3d%%" % (label, p))
            if p >= 100:
                sys.stderr.write("\n")
            sys.stderr.flush()

    return observer


def _positive_int(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError("%r is not an integer" % text)
    if v <= 0:
        raise argparse.ArgumentTypeError("must be positive, got %d" % v)
    return v


def _count(text):
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError("%r is not an integer" % text)
    if not 0 <= v <= 100:
        raise argparse.ArgumentTypeError("must be in 0..100, got %d" % v)
    return v


def _float(text):
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError("%r is not a number" % text)


def _nonnegative_float(text):
    v = _float(text)
    if not (v >= 0.0):
        raise argparse.ArgumentTypeError("must be >= 0, got %r" % text)
    return v


def _unit_float(text):
    v = _nonnegative_float(text)
    if v > 1.0:
        raise argparse.ArgumentTypeError("must be in [0, 1], got %r" % text)
    return v


def _quality_fraction(text):
    v = _float(text)
    if not 0.01 <= v <= 1.0:
        raise argparse.ArgumentTypeError("must be in [0.01, 1], got %r" % text)
    return v


def _load(name):
    from . import data

    try:
        return data.load(name)
    except data.DataError as e:
        raise CliError(str(e))


def _reduce(image, args, quiet=False):
    import tetracast

    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputData(image)
    if args.tets:
        red.SetTargetNumberOfTetrahedra(args.tets)
    if args.error:
        red.SetTargetRelativeError(args.error)
    if getattr(args, "no_error_search", False):
        red.SearchErrorTargetOff()
    if args.max_level is not None:
        red.SetMaximumLevel(args.max_level)
    if args.strategy == "tetgen":
        red.SetMeshingStrategyToTetGenDelaunay()
    if args.fit == "sampling":
        red.SetFitMethodToSampling()
    if args.flips is not None:
        red.SetFlipRounds(args.flips)
    if args.sweeps is not None:
        red.SetOptimizationSweeps(args.sweeps)
    if args.coarsening is not None:
        red.SetCoarseningFraction(args.coarsening)
    if args.quality is not None:
        red.SetQualityFraction(args.quality)
    if args.voxel_stride is not None:
        red.SetOptimizationVoxelStride(args.voxel_stride)
    if args.omit_below is not None:
        red.OmitEmptyCellsOn()
        red.SetKeepRange(args.omit_below, 1e300)
    if not quiet:
        red.AddObserver("ProgressEvent", _progress("reduce"))
    t0 = time.perf_counter()
    red.Update()
    seconds = time.perf_counter() - t0
    out = red.GetOutput()
    if out.GetNumberOfCells() == 0:
        raise CliError("the reduction produced no tetrahedra (see the error above)")
    return red, out, seconds


def _add_reduce_options(p):
    p.add_argument("--tets", type=_positive_int, default=None,
                   help="target number of tetrahedra")
    p.add_argument("--error", type=_unit_float, default=None,
                   help="target RMS error relative to the data range")
    p.add_argument("--no-error-search", action="store_true",
                   help="with --error alone: refine until the fit meets it and optimise that "
                        "mesh (ends well below the target, with more cells) instead of searching "
                        "for a count that meets it")
    p.add_argument("--max-level", type=int, default=None, help="maximum bisection level")
    p.add_argument("--strategy", choices=["bisection", "tetgen"], default="bisection")
    p.add_argument("--fit", choices=["l2", "sampling"], default="l2")
    p.add_argument("--flips", type=_count, default=None,
                   help="rounds of data-dependent edge flips (default 3; 0 turns them off)")
    p.add_argument("--sweeps", type=_count, default=None,
                   help="passes of flips and vertex relocation (default 2, fewer when a sweep "
                        "gains less than OptimizationTolerance; 0 turns the relocation off)")
    p.add_argument("--coarsening", type=_unit_float, default=None,
                   help="with --tets: refine past the target by this fraction, then collapse "
                        "the cheapest edges back to it (default 0.5; 0 turns it off)")
    p.add_argument("--quality", type=_quality_fraction, default=None,
                   help="fraction of the bisection cells' shape quality that the collapses, "
                        "flips and relocation keep, in [0.01, 1] (default 0.1; higher: rounder "
                        "cells, larger error)")
    p.add_argument("--voxel-stride", type=int, choices=[0, 1, 2, 4], default=None,
                   help="voxels the collapses, flips and relocation judge by: 1 every voxel, 2 "
                        "or 4 one in 2 or 4 (the final fit and the errors use all); 0 "
                        "(default) one in 2 or 4 only for volumes smooth at the voxel scale")
    p.add_argument("--omit-below", type=float, default=None,
                   help="leave out cells whose data is below this value everywhere")


def _add_render_options(p):
    p.add_argument("--size", type=_positive_int, nargs=2, default=[500, 500],
                   metavar=("W", "H"))
    p.add_argument("--mode", choices=["composite", "mip", "iso"], default="composite")
    p.add_argument("--iso", type=float, nargs="+", default=None,
                   help="iso-values for --mode iso (default: middle of the range)")
    p.add_argument("--integration", choices=["trapezoid", "stiff", "reference"],
                   default="stiff")
    p.add_argument("--ert", type=_unit_float, default=0.99,
                   help="early ray termination threshold (1 disables)")
    p.add_argument("--refine", type=_unit_float, default=0.0,
                   help="adaptive image refinement tolerance in [0, 1] (RGBA; 0: one ray "
                        "per pixel, e.g. 0.016 = 4/255)")
    p.add_argument("--preset", choices=["ramp", "ct", "spike", "gray"], default=None,
                   help="transfer function (default: ct for headsq, else ramp)")
    p.add_argument("--shade", action="store_true", help="shade direct volume rendering")
    p.add_argument("--gradient-opacity", type=_unit_float, default=None, metavar="F",
                   help="gradient opacity: a ramp from 0 at gradient 0 to 1 at F times a "
                        "quarter of the scalar range, per mean voxel spacing of a volume "
                        "(per unit length for a mesh), as VTK's image mappers measure it")
    p.add_argument("--flat", action="store_true", help="flat per-cell gradients")
    p.add_argument("--azimuth", type=float, default=None, help="camera azimuth (degrees)")
    p.add_argument("--elevation", type=float, default=None, help="camera elevation (degrees)")


def _make_mapper(grid, args):
    import tetracast

    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    mapper.SetEarlyRayTerminationThreshold(args.ert)
    mapper.SetImageRefinementTolerance(args.refine)
    {"trapezoid": mapper.SetIntegrationModeToTrapezoid,
     "stiff": mapper.SetIntegrationModeToStiffAware,
     "reference": mapper.SetIntegrationModeToReference}[args.integration]()
    if args.mode == "mip":
        mapper.SetBlendModeToMaximumIntensity()
    elif args.mode == "iso":
        mapper.SetBlendModeToIsoSurface()
    mapper.SetSmoothGradients(not args.flat)
    return mapper


def _mean_spacing(image):
    """The mean voxel spacing: the length VTK's image mappers measure gradients per."""
    return sum(abs(h) for h in image.GetSpacing()) / 3.0


def _scalars(ds):
    """The scalars the mapper renders by default: the point scalars, else the cell scalars
    (rendered constant per cell)."""
    return ds.GetPointData().GetScalars() or ds.GetCellData().GetScalars()


def _render(grid, args, preset, scalar_range=None, view=None, spacing=1.0):
    from . import scene

    # The transfer function follows the original data's range when there is one: an L2 fit
    # overshoots a little at sharp edges, which must not shift the transfer function.
    rng = scalar_range or _scalars(grid).GetRange()
    prop = scene.make_property(rng, preset, bounds=grid.GetBounds(), shade=args.shade)
    if getattr(args, "gradient_opacity", None):
        scene.set_gradient_opacity_ramp(prop, args.gradient_opacity, rng)
    if args.mode == "iso":
        values = args.iso or [0.5 * (rng[0] + rng[1])]
        for k, v in enumerate(values):
            prop.GetIsoSurfaceValues().SetValue(k, v)
    mapper = _make_mapper(grid, args)
    mapper.SetGradientOpacitySpacing(spacing)
    v = dict(scene.VIEWS.get(view, {}))
    if args.azimuth is not None:
        v["azimuth"] = args.azimuth
    if args.elevation is not None:
        v["elevation"] = args.elevation
    cam = scene.make_camera(grid.GetBounds(), **v)
    rgb, seconds = scene.render_tetracast(mapper, prop, cam, args.size)
    return rgb, seconds, mapper


def _write_png(rgb, path):
    from . import scene

    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    try:
        scene.write_png(rgb, path)
    except OSError as e:
        raise CliError(str(e))


SOURCE_ARRAY = "TetraCastSource"
SOURCE_RANGE_ARRAY = "TetraCastSourceRange"


def _tag_source(grid, image, name):
    """Field data of a reduced mesh: the volume's name (bundled name or file) and the range of
    its scalars, which the L2 fit overshoots a little at sharp edges."""
    from vtkmodules.vtkCommonCore import vtkDoubleArray, vtkStringArray

    label = vtkStringArray()
    label.SetName(SOURCE_ARRAY)
    label.InsertNextValue(str(name))
    rng = vtkDoubleArray()
    rng.SetName(SOURCE_RANGE_ARRAY)
    for v in image.GetScalarRange():
        rng.InsertNextValue(v)
    grid.GetFieldData().AddArray(label)
    grid.GetFieldData().AddArray(rng)


def _source_of(grid):
    """(name, range) from _tag_source's field data, (None, None) where there is none."""
    fd = grid.GetFieldData()
    label = fd.GetAbstractArray(SOURCE_ARRAY)
    rng = fd.GetArray(SOURCE_RANGE_ARRAY)
    name = label.GetValue(0) if label is not None and label.GetNumberOfValues() > 0 else None
    r = None
    if rng is not None and rng.GetNumberOfValues() == 2:
        r = (rng.GetValue(0), rng.GetValue(1))
        if not (r[1] >= r[0]):
            r = None
    return name, r


def _write_vtu(grid, path):
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridWriter

    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    w = vtkXMLUnstructuredGridWriter()
    w.SetFileName(path)
    w.SetInputData(grid)
    w.SetDataModeToAppended()
    w.SetCompressorTypeToZLib()
    if not w.Write():
        raise CliError("could not write %s" % path)


def cmd_demo(args):
    from vtkmodules.vtkCommonDataModel import vtkImageData

    image = _load(args.data)
    if not isinstance(image, vtkImageData):
        raise CliError("demo needs a volume (image data), %r is a mesh" % args.data)
    dims = image.GetDimensions()
    red, grid, t_reduce = _reduce(image, args)
    preset = args.preset or ("ct" if args.data == "headsq" else "ramp")
    rgb, t_render, mapper = _render(grid, args, preset, image.GetScalarRange(), args.data,
                                    _mean_spacing(image))
    os.makedirs(args.output, exist_ok=True)
    png = os.path.join(args.output, "demo.png")
    vtu = os.path.join(args.output, "demo-reduced.vtu")
    _write_png(rgb, png)
    _tag_source(grid, image, args.data)
    _write_vtu(grid, vtu)
    voxels = dims[0] * dims[1] * dims[2]
    print("TetraCast demo: %s" % args.data)
    print("  volume       %d x %d x %d = %d voxels" % (dims[0], dims[1], dims[2], voxels))
    print("  reduced to   %d tetrahedra, %d vertices (%.2f %% of the voxels) in %.2f s"
          % (grid.GetNumberOfCells(), grid.GetNumberOfPoints(),
             100.0 * grid.GetNumberOfPoints() / voxels, t_reduce))
    print("  L2 fit       RMS error %.4f, max %.4f of the range (vertex sampling: RMS %.4f)"
          % (red.GetRelativeRMSError(), red.GetRelativeMaximumError(),
             red.GetSamplingRelativeRMSError()))
    print("  rendered     %d x %d %s in %.3f s (preprocessing %.3f s, %.1f MB)"
          % (args.size[0], args.size[1], args.mode, t_render, mapper.GetPreprocessingTime(),
             mapper.GetPreprocessedMemory() / 1e6))
    print("  rays         %d, %d hit, %.1f cell steps per hit ray, lost %d, recovered %d"
          % (mapper.GetNumberOfRays(), mapper.GetNumberOfRaysHit(),
             mapper.GetNumberOfCellSteps() / max(1, mapper.GetNumberOfRaysHit()),
             mapper.GetNumberOfLostRays(), mapper.GetNumberOfRecoveredRays()))
    print("  wrote        %s" % png)
    print("               %s" % vtu)
    return 0


def cmd_reduce(args):
    from vtkmodules.vtkCommonDataModel import vtkImageData

    image = _load(args.input)
    if not isinstance(image, vtkImageData):
        raise CliError("reduce needs a volume (image data), %r is a mesh" % args.input)
    red, grid, seconds = _reduce(image, args)
    _tag_source(grid, image, args.input)
    _write_vtu(grid, args.output)
    search = red.GetNumberOfErrorTargetReductions()
    print("%d tetrahedra, %d vertices, relative RMS error %.5f (sampling %.5f), max %.5f, "
          "%.2f s%s -> %s" % (grid.GetNumberOfCells(), grid.GetNumberOfPoints(),
                              red.GetRelativeRMSError(), red.GetSamplingRelativeRMSError(),
                              red.GetRelativeMaximumError(), seconds,
                              ", error target search: %d reductions" % search if search else "",
                              args.output))
    return 0


def cmd_render(args):
    from vtkmodules.vtkCommonDataModel import vtkImageData

    grid = _load(args.input)
    rng = None
    spacing = 1.0
    if isinstance(grid, vtkImageData):
        if not args.tets and not args.error:
            args.tets = 200000
        rng = grid.GetScalarRange()
        spacing = _mean_spacing(grid)
        _, grid, _ = _reduce(grid, args)
    if _scalars(grid) is None:
        raise CliError("%r has no point or cell scalars to render" % args.input)
    # A mesh written by `reduce` carries its volume's range and name: it renders like the
    # volume itself (same transfer function, preset and view).
    source, source_range = _source_of(grid)
    name = args.input if rng is not None else (source or args.input)
    rng = rng or source_range
    preset = args.preset or ("ct" if name == "headsq" else "ramp")
    rgb, seconds, mapper = _render(grid, args, preset, rng, name, spacing)
    _write_png(rgb, args.output)
    print("%d x %d %s of %d tetrahedra in %.3f s: %d rays, %d pixels interpolated, %d cell "
          "steps, lost %d -> %s"
          % (args.size[0], args.size[1], args.mode, mapper.GetNumberOfTetrahedra(), seconds,
             mapper.GetNumberOfRays(), mapper.GetNumberOfInterpolatedPixels(),
             mapper.GetNumberOfCellSteps(), mapper.GetNumberOfLostRays(), args.output))
    return 0


def cmd_compare(args):
    import tetracast
    from vtkmodules.vtkCommonDataModel import vtkImageData

    a, b = vtkImageData(), vtkImageData()
    for path, img in ((args.a, a), (args.b, b)):
        if not os.path.exists(path):
            raise CliError("no such image: %s" % path)
        if not tetracast.vtkTetraCastImageComparator.ReadImage(path, img):
            raise CliError("cannot read image %s" % path)
    cmp = tetracast.vtkTetraCastImageComparator()
    if not cmp.Compare(a, b):
        raise CliError("images cannot be compared (sizes differ?)")
    if args.diff:
        tetracast.vtkTetraCastImageComparator.WriteImage(cmp.GetDifferenceImage(), args.diff)
    print("RMSE %.6f (%.2f/255), max %.4f, PSNR %.2f dB, SSIM %.5f"
          % (cmp.GetRMSE(), 255 * cmp.GetRMSE(), cmp.GetMaximumDifference(), cmp.GetPSNR(),
             cmp.GetSSIM()))
    return 0


def cmd_info(args):
    from vtkmodules.vtkCommonDataModel import vtkImageData

    ds = _load(args.input)
    kind = "volume" if isinstance(ds, vtkImageData) else "tetrahedral mesh"
    s = _scalars(ds)
    where = "" if s is None or ds.GetPointData().GetScalars() else "cell "
    print("%s: %s, %d points, %d cells, bounds %s, %sscalars %s range %s"
          % (args.input, kind, ds.GetNumberOfPoints(), ds.GetNumberOfCells(),
             tuple(round(b, 4) for b in ds.GetBounds()), where,
             s.GetName() if s else None, s.GetRange() if s else None))
    source, source_range = _source_of(ds)
    if source is not None:
        print("  reduced from %s, range %s" % (source, source_range))
    return 0


def cmd_report(args):
    from . import data, report

    from .scene import WindowError

    try:
        return report.run(args)
    except (data.DataError, WindowError) as e:
        raise CliError(str(e))


def build_parser():
    parser = argparse.ArgumentParser(
        prog="python3 -m tetracast",
        description="TetraCast: adaptive tetrahedral reduction of volumes and implicit "
                    "adaptive (cell-to-cell) volume ray casting.")
    sub = parser.add_subparsers(dest="command", metavar="command")

    p = sub.add_parser("demo", help="the main job: reduce a bundled CT head and render it")
    p.add_argument("--data", default="headsq", help="bundled data name or volume file")
    p.add_argument("--output", default="tetracast-demo", help="output folder")
    _add_reduce_options(p)
    _add_render_options(p)
    p.set_defaults(func=cmd_demo, tets=None)

    p = sub.add_parser("reduce", help="reduce a volume to an adaptive tetrahedral grid (.vtu)")
    p.add_argument("input", help="bundled data name or volume file")
    p.add_argument("output", help="output .vtu file")
    _add_reduce_options(p)
    p.set_defaults(func=cmd_reduce)

    p = sub.add_parser("render", help="render a volume or tetrahedral mesh to PNG")
    p.add_argument("input", help="bundled data name, volume or mesh file")
    p.add_argument("output", help="output .png file")
    _add_reduce_options(p)
    _add_render_options(p)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("compare", help="image error (RMSE, PSNR, SSIM) of two images")
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--diff", help="write the difference image here")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("info", help="describe a data set")
    p.add_argument("input")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("report", help="error against run time, beside VTK's mappers")
    p.add_argument("--input", default=None,
                   help="volume: bundled name, colin27 (Debian package mricron-data) or a "
                        "file (default: brainsmall; --quick: headsq)")
    p.add_argument("--output", default="tetracast-report", help="output folder")
    p.add_argument("--quick", action="store_true", help="small and fast (for CI)")
    p.add_argument("--size", type=_positive_int, default=None, help="image size (square)")
    p.add_argument("--levels", type=_positive_int, nargs="+", default=None,
                   help="target tetrahedra counts of the reduction sweep")
    p.add_argument("--repeats", type=_positive_int, default=None,
                   help="renders per measurement (the fastest counts)")
    p.add_argument("--no-scaling", action="store_true",
                   help="skip the image-size, thread and volume-size scaling runs")
    p.add_argument("--reference-max-tets", type=_positive_int, default=None,
                   help="largest mesh rendered whole for the reference; a larger volume's "
                        "reference is rendered in slabs of at most this many tetrahedra "
                        "(default 8000000)")
    p.add_argument("--reference-slabs", type=_positive_int, default=None,
                   help="render the reference in (about) this many slabs whatever the size")
    p.set_defaults(func=cmd_report)
    return parser


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    if getattr(args, "tets", None) is None and hasattr(args, "tets") and args.command == "demo":
        args.tets = 100000
    try:
        return args.func(args)
    except CliError as e:
        sys.stderr.write("python3 -m tetracast %s: error: %s\n" % (args.command, e))
        return 2
