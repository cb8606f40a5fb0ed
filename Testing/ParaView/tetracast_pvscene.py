"""Shared by the pvbatch tests (imported, not run as a test): the CT-head scene with the
"TetraCast Volume" representation, and a regression-image comparison that needs only ParaView's
own VTK and numpy (the VTK-flavour `tetracast` package is built against Debian's VTK 9.1 and
cannot be imported into pvbatch, whose VTK is ParaView's 9.2).

The comparison metric is the one of tetracast.testing.assert_image_matches: RMSE over all RGB
channels in 8-bit levels. With TETRACAST_UPDATE_BASELINES=1 a missing or different baseline is
(re)written instead, for review and commit.
"""

import math
import os

import numpy as np
from paraview.simple import (ColorBy, CreateView, GetColorTransferFunction,
                             GetOpacityTransferFunction, LoadPlugin, OpenDataFile,
                             SaveScreenshot, Show)
from vtkmodules.util import numpy_support
from vtkmodules.vtkIOImage import vtkPNGReader, vtkPNGWriter

SIZE = (300, 300)
TARGET = 30000
ARRAY = "ImageFile"  # the point array of the NRRD reader
SOURCE = os.environ.get("TETRACAST_SOURCE_DIR", os.path.join(os.path.dirname(__file__), "..",
                                                              ".."))
BASELINES = os.path.join(SOURCE, "Testing", "Data", "Baseline")
OUTPUT = os.environ.get("TETRACAST_TEST_OUTPUT", os.getcwd())


def load_plugin(namespace):
    LoadPlugin(os.environ["TETRACAST_PLUGIN"], remote=False, ns=namespace)


def open_head():
    reader = OpenDataFile(os.path.join(SOURCE, "Testing", "Data", "headsq", "quarter.nhdr"))
    reader.UpdatePipeline()
    return reader


def make_view():
    view = CreateView("RenderView")
    view.ViewSize = list(SIZE)
    view.OrientationAxesVisibility = 0
    if view.GetProperty("UseColorPaletteForBackground") is not None:
        view.UseColorPaletteForBackground = 0
    view.Background = [0.0, 0.0, 0.0]
    return view


def set_head_camera(view, bounds, azimuth=-90.0, elevation=10.0, up=(0.0, 0.0, -1.0)):
    """The camera of the project's CT-head regression images (front view, 30 degree angle)."""
    centre = [(bounds[2 * a] + bounds[2 * a + 1]) / 2.0 for a in range(3)]
    radius = 0.5 * math.sqrt(sum((bounds[2 * a + 1] - bounds[2 * a]) ** 2 for a in range(3)))
    dist = radius / math.sin(math.radians(15.0))
    az, el = math.radians(azimuth), math.radians(elevation)
    d = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
    view.CameraFocalPoint = centre
    view.CameraPosition = [centre[a] + dist * d[a] for a in range(3)]
    view.CameraViewUp = list(up)
    view.CameraViewAngle = 30.0
    view.CameraParallelProjection = 0


def show_tetracast(source, view, scalar_range, bounds, array=ARRAY, association="POINTS"):
    """Show @a source with the TetraCast Volume representation and a CT transfer function (skin
    and bone, relative to @a scalar_range)."""
    disp = Show(source, view)
    disp.SetRepresentationType("TetraCast Volume")
    ColorBy(disp, (association, array))
    lo, hi = scalar_range
    span = hi - lo
    lut = GetColorTransferFunction(array)
    lut.RGBPoints = [lo, 0.0, 0.0, 0.0,
                     lo + 0.30 * span, 0.85, 0.45, 0.30,
                     lo + 0.50 * span, 1.0, 0.95, 0.85,
                     hi, 1.0, 1.0, 1.0]
    lut.ColorSpace = "RGB"
    pwf = GetOpacityTransferFunction(array)
    pwf.Points = [lo, 0.0, 0.5, 0.0,
                  lo + 0.20 * span, 0.0, 0.5, 0.0,
                  lo + 0.30 * span, 0.08, 0.5, 0.0,
                  lo + 0.42 * span, 0.08, 0.5, 0.0,
                  lo + 0.50 * span, 0.6, 0.5, 0.0,
                  hi, 0.9, 0.5, 0.0]
    lut.AutomaticRescaleRangeMode = "Never"
    lut.RescaleTransferFunction(lo, hi)
    pwf.RescaleTransferFunction(lo, hi)
    disp.ScalarOpacityFunction = pwf
    diag = math.sqrt(sum((bounds[2 * a + 1] - bounds[2 * a]) ** 2 for a in range(3)))
    disp.TetraCastScalarOpacityUnitDistance = diag / 100.0
    return disp


def set_iso(disp, scalar_range):
    lo, hi = scalar_range
    disp.TetraCastBlendMode = "Iso-surface"
    disp.TetraCastIsosurfaceValues = [lo + 0.45 * (hi - lo)]
    disp.TetraCastShade = 1


def number_of_reductions(disp):
    """The representation's reduction counter (rank 0), through an information property."""
    disp.UpdatePropertyInformation()
    return disp.GetProperty("TetraCastNumberOfReductions").GetData()


def screenshot(view, name):
    path = os.path.join(OUTPUT, name + ".png")
    SaveScreenshot(path, view, ImageResolution=list(SIZE), TransparentBackground=0)
    return path


def read_png(path):
    reader = vtkPNGReader()
    reader.SetFileName(path)
    reader.Update()
    img = reader.GetOutput()
    dims = img.GetDimensions()
    arr = numpy_support.vtk_to_numpy(img.GetPointData().GetScalars())
    return arr.reshape(dims[1], dims[0], -1)[..., :3].astype(np.float64)


def write_png(rgb, path):
    from vtkmodules.vtkCommonDataModel import vtkImageData

    h, w = rgb.shape[:2]
    img = vtkImageData()
    img.SetDimensions(w, h, 1)
    flat = np.ascontiguousarray(np.clip(rgb, 0, 255).astype(np.uint8).reshape(h * w, 3))
    img.GetPointData().SetScalars(numpy_support.numpy_to_vtk(flat, deep=1))
    writer = vtkPNGWriter()
    writer.SetFileName(path)
    writer.SetInputData(img)
    writer.Write()


def rmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)))


def compare(actual_path, expected_path, tolerance, name):
    """RMSE (8-bit levels) of two PNGs; raises AssertionError above @a tolerance and writes
    <name>.diff.png to the test output."""
    actual = read_png(actual_path)
    if not os.path.exists(expected_path):
        raise AssertionError("missing baseline %s (actual image %s; run with "
                             "TETRACAST_UPDATE_BASELINES=1 to create it)"
                             % (expected_path, actual_path))
    expected = read_png(expected_path)
    if actual.shape != expected.shape:
        raise AssertionError("%s: size %s differs from %s's %s"
                             % (name, actual.shape, expected_path, expected.shape))
    error = rmse(actual, expected)
    print("%s: RMSE %.3f/255 against %s (tolerance %.2f)" % (name, error, expected_path,
                                                            tolerance))
    if error > tolerance:
        write_png(np.abs(actual - expected) * 4.0, os.path.join(OUTPUT, name + ".diff.png"))
        raise AssertionError("%s differs from %s: RMSE %.3f/255 > %.2f (see %s.diff.png)"
                             % (actual_path, expected_path, error, tolerance,
                                os.path.join(OUTPUT, name)))
    return error


def compare_with_baseline(actual_path, baseline_name, tolerance):
    baseline = os.path.join(BASELINES, baseline_name + ".png")
    if os.environ.get("TETRACAST_UPDATE_BASELINES") == "1":
        try:
            return compare(actual_path, baseline, tolerance, baseline_name)
        except AssertionError:
            import shutil

            shutil.copyfile(actual_path, baseline)
            print("wrote baseline", baseline)
            return 0.0
    return compare(actual_path, baseline, tolerance, baseline_name)
