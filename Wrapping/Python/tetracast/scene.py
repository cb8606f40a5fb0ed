"""Scenes for the command line, the tests and the report: transfer functions, cameras, and
rendering with TetraCast or VTK's own mappers, offscreen or in a real render window.

Every image comes back as a numpy array of shape (height, width, 3), floats in [0, 1], rows from
bottom to top (VTK's order), composited over the background colour.
"""

import math

import numpy as np
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPiecewiseFunction
from vtkmodules.vtkRenderingCore import (
    vtkCamera,
    vtkColorTransferFunction,
    vtkVolume,
    vtkVolumeProperty,
)

BACKGROUND = (0.0, 0.0, 0.0)

# Cameras (make_camera keywords) that show a bundled data set the way its users know it.
VIEWS = {"headsq": {"azimuth": -90.0, "elevation": 10.0, "view_up": (0.0, 0.0, -1.0)}}


def make_property(scalar_range, preset="ramp", unit_distance=None, bounds=None, shade=False):
    """A vtkVolumeProperty for a data range.

    preset ``ramp``: opacity rising linearly over the upper 80 % of the range, a blue-white-red
    colour map; ``ct``: skin and bone of a CT head (uint16 Hounsfield-like values);
    ``spike``: a narrow opacity spike at 60 % of the range (a stiff transfer function);
    ``gray``: black to white, opacity 0 to 1 (for maximum intensity projection).
    The unit distance defaults to 1/100 of the bounds' diagonal.
    """
    lo, hi = float(scalar_range[0]), float(scalar_range[1])
    if not (hi > lo):
        hi = lo + 1.0
    span = hi - lo
    color = vtkColorTransferFunction()
    opacity = vtkPiecewiseFunction()
    if preset == "ct":
        opacity.AddPoint(lo, 0.0)
        opacity.AddPoint(lo + 0.20 * span, 0.0)
        opacity.AddPoint(lo + 0.30 * span, 0.08)
        opacity.AddPoint(lo + 0.42 * span, 0.08)
        opacity.AddPoint(lo + 0.50 * span, 0.6)
        opacity.AddPoint(hi, 0.9)
        color.AddRGBPoint(lo, 0.0, 0.0, 0.0)
        color.AddRGBPoint(lo + 0.30 * span, 0.85, 0.45, 0.30)
        color.AddRGBPoint(lo + 0.50 * span, 1.0, 0.95, 0.85)
        color.AddRGBPoint(hi, 1.0, 1.0, 1.0)
    elif preset == "spike":
        c = lo + 0.6 * span
        w = 0.01 * span
        opacity.AddPoint(lo, 0.0)
        opacity.AddPoint(c - w, 0.0)
        opacity.AddPoint(c, 0.95)
        opacity.AddPoint(c + w, 0.0)
        opacity.AddPoint(hi, 0.0)
        color.AddRGBPoint(lo, 0.2, 0.3, 1.0)
        color.AddRGBPoint(c, 1.0, 0.9, 0.3)
        color.AddRGBPoint(hi, 1.0, 0.2, 0.1)
    elif preset == "gray":
        opacity.AddPoint(lo, 0.0)
        opacity.AddPoint(hi, 1.0)
        color.AddRGBPoint(lo, 0.0, 0.0, 0.0)
        color.AddRGBPoint(hi, 1.0, 1.0, 1.0)
    elif preset == "ramp":
        opacity.AddPoint(lo, 0.0)
        opacity.AddPoint(lo + 0.2 * span, 0.0)
        opacity.AddPoint(hi, 0.8)
        color.AddRGBPoint(lo, 0.23, 0.30, 0.75)
        color.AddRGBPoint(lo + 0.5 * span, 0.87, 0.87, 0.87)
        color.AddRGBPoint(hi, 0.71, 0.02, 0.15)
    else:
        raise ValueError("unknown transfer function preset %r (ramp, ct, spike, gray)" % preset)
    prop = vtkVolumeProperty()
    prop.SetColor(color)
    prop.SetScalarOpacity(opacity)
    prop.SetInterpolationTypeToLinear()
    if unit_distance is None:
        if bounds is not None:
            diag = math.sqrt(sum((bounds[2 * a + 1] - bounds[2 * a]) ** 2 for a in range(3)))
            unit_distance = max(diag / 100.0, 1e-12)
        else:
            unit_distance = 1.0
    prop.SetScalarOpacityUnitDistance(unit_distance)
    if shade:
        prop.ShadeOn()
        prop.SetAmbient(0.2)
        prop.SetDiffuse(0.8)
        prop.SetSpecular(0.2)
        prop.SetSpecularPower(20.0)
    return prop


def set_gradient_opacity(prop, *points):
    """Sets @a prop's gradient opacity to the piecewise-linear function through @a points,
    (gradient magnitude, factor) pairs; returns the function."""
    f = vtkPiecewiseFunction()
    for x, y in points:
        f.AddPoint(x, y)
    prop.SetGradientOpacity(f)
    return f


def set_gradient_opacity_ramp(prop, fraction, scalar_range):
    """The command line's ``--gradient-opacity F``: a ramp from 0 at gradient 0 to 1 at F times a
    quarter of @a scalar_range (the image mappers clamp gradients there)."""
    span = max(float(scalar_range[1]) - float(scalar_range[0]), 1e-300)
    return set_gradient_opacity(prop, (0.0, 0.0), (fraction * 0.25 * span, 1.0))


def make_camera(bounds, azimuth=30.0, elevation=20.0, view_angle=30.0, parallel=False,
                zoom=1.0, view_up=(0.0, 0.0, 1.0)):
    """A camera looking at the centre of @a bounds from a direction given in degrees, at a
    distance where the bounding sphere fills the view."""
    cx = [(bounds[2 * a] + bounds[2 * a + 1]) / 2.0 for a in range(3)]
    radius = 0.5 * math.sqrt(sum((bounds[2 * a + 1] - bounds[2 * a]) ** 2 for a in range(3)))
    radius = max(radius, 1e-30)
    az, el = math.radians(azimuth), math.radians(elevation)
    d = (math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el))
    if abs(d[0] * view_up[0] + d[1] * view_up[1] + d[2] * view_up[2]) > 0.999:
        view_up = (0.0, 1.0, 0.0)
    dist = radius / math.sin(math.radians(view_angle) / 2.0) / zoom
    cam = vtkCamera()
    cam.SetFocalPoint(*cx)
    cam.SetPosition(*[cx[a] + dist * d[a] for a in range(3)])
    cam.SetViewUp(*view_up)
    cam.SetViewAngle(view_angle)
    if parallel:
        cam.ParallelProjectionOn()
        cam.SetParallelScale(radius / zoom)
    cam.SetClippingRange(max(dist - 2 * radius, dist * 1e-3), dist + 2 * radius)
    return cam


def rgba_to_rgb(rgba, background=BACKGROUND):
    """Premultiplied RGBA (h, w, 4) composited over a background -> RGB (h, w, 3)."""
    a = rgba[..., 3:4]
    return np.clip(rgba[..., :3] + (1.0 - a) * np.asarray(background, dtype=np.float64), 0, 1)


def image_to_numpy(image):
    """vtkImageData with point scalars -> numpy (h, w, c) in the scalars' units."""
    dims = image.GetDimensions()
    arr = numpy_support.vtk_to_numpy(image.GetPointData().GetScalars())
    return arr.reshape(dims[1], dims[0], -1).astype(np.float64)


def numpy_to_image(rgb):
    """numpy (h, w, c) floats -> vtkImageData with float point scalars."""
    h, w = rgb.shape[:2]
    flat = np.ascontiguousarray(rgb.reshape(h * w, -1), dtype=np.float32)
    img = vtkImageData()
    img.SetDimensions(w, h, 1)
    arr = numpy_support.numpy_to_vtk(flat, deep=1)
    arr.SetName("RGB")
    img.GetPointData().SetScalars(arr)
    return img


def write_png(rgb, path):
    """Write numpy (h, w, 3 or 4) floats in [0, 1], rows bottom first as render_tetracast returns
    them, to an 8-bit PNG. Raises OSError when it cannot be written."""
    from . import vtkTetraCastImageComparator

    if not vtkTetraCastImageComparator.WriteImage(numpy_to_image(rgb), str(path)):
        raise OSError("could not write %s" % path)


def make_volume(mapper, prop):
    vol = vtkVolume()
    vol.SetMapper(mapper)
    vol.SetProperty(prop)
    return vol


def render_tetracast(mapper, prop, camera, size, background=BACKGROUND):
    """Offscreen render with vtkTetraRayCastMapper.RenderToImage -> (rgb, seconds)."""
    vol = make_volume(mapper, prop)
    out = vtkImageData()
    if not mapper.RenderToImage(camera, vol, int(size[0]), int(size[1]), out):
        raise RuntimeError("vtkTetraRayCastMapper.RenderToImage failed")
    return rgba_to_rgb(image_to_numpy(out), background), mapper.GetTimeToDraw()


class WindowError(RuntimeError):
    """No render window can be opened (an X-based VTK without an X display)."""


def window_problem():
    """Why render_window() cannot work here, or None. VTK's X-based render window (Debian's VTK
    9.1 renders offscreen through GLX too) needs an X display; without one VTK only logs "bad X
    server connection" and the first render ends the process."""
    import os

    from vtkmodules.vtkRenderingCore import vtkRenderWindow
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (factory overrides)

    win = vtkRenderWindow()
    if win.GetClassName() == "vtkXOpenGLRenderWindow" and not os.environ.get("DISPLAY"):
        return ("this VTK renders through an X display (%s) and DISPLAY is not set: run under "
                "`xvfb-run -a` (Debian package xvfb), or render without a window with "
                "render_tetracast()" % win.GetClassName())
    return None


def require_window():
    """Raises WindowError (with the reason) when render_window() cannot work here."""
    problem = window_problem()
    if problem:
        raise WindowError(problem)


# One offscreen window per process, reused by render_window(): creating and destroying many
# GLX windows in one process under Xvfb occasionally loses the X connection (seen here about
# once in 60-window runs: "bad X server connection"), which aborts the process.
_WINDOW = None


def _shared_window(size):
    global _WINDOW
    from vtkmodules.vtkRenderingCore import vtkRenderWindow

    if _WINDOW is None:
        require_window()
        _WINDOW = vtkRenderWindow()
        _WINDOW.SetOffScreenRendering(1)
    renderers = _WINDOW.GetRenderers()
    for ren in [renderers.GetItemAsObject(i) for i in range(renderers.GetNumberOfItems())]:
        _WINDOW.RemoveRenderer(ren)
    _WINDOW.SetSize(int(size[0]), int(size[1]))
    return _WINDOW


def render_window(mapper, prop, camera, size, background=BACKGROUND, repeats=1,
                  update_rate=None):
    """Render in a real (offscreen) vtkRenderWindow with any volume mapper -> (rgb, seconds).

    The time is that of the last of @a repeats renders, so the first render's setup (mesh
    preprocessing, texture upload) can be excluded with repeats=2. The window is shared by all
    calls in a process (see _shared_window). @a update_rate: the window's DesiredUpdateRate for
    these renders (as vtkRenderWindowInteractor sets it while the user drags, e.g. 15), restored
    afterwards; None keeps the window's (a still render).
    """
    import time

    from vtkmodules.vtkRenderingCore import vtkRenderer, vtkWindowToImageFilter
    import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (factory overrides)
    import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401

    ren = vtkRenderer()
    ren.SetBackground(*background)
    win = _shared_window(size)
    win.AddRenderer(ren)
    volume = make_volume(mapper, prop)
    ren.AddVolume(volume)
    cam = vtkCamera()
    cam.DeepCopy(camera)
    ren.SetActiveCamera(cam)
    seconds = 0.0
    still_rate = win.GetDesiredUpdateRate()
    if update_rate is not None:
        win.SetDesiredUpdateRate(float(update_rate))
    try:
        for _ in range(max(1, repeats)):
            t0 = time.perf_counter()
            win.Render()
            seconds = time.perf_counter() - t0
        # The grab renders the window once more, at the same rate.
        grab = vtkWindowToImageFilter()
        grab.SetInput(win)
        grab.ReadFrontBufferOff()
        grab.Update()
    finally:
        win.SetDesiredUpdateRate(still_rate)
    rgb = image_to_numpy(grab.GetOutput())[..., :3] / 255.0
    ren.RemoveVolume(volume)
    mapper.ReleaseGraphicsResources(win)
    win.RemoveRenderer(ren)
    return rgb, seconds
