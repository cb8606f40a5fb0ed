"""Helpers for tests of TetraCast scenes, usable in your own VTK test suites.

Regression-image test of a scene::

    from tetracast import testing
    rgb = ...  # numpy (h, w, 3) in [0, 1], e.g. from tetracast.scene.render_window(...)
    testing.assert_image_matches(rgb, "Baseline/my_scene.png", tolerance=2.0)

``tolerance`` is the largest RMSE accepted, in 8-bit levels (0..255). On failure the actual and
the difference images are written to ``$TETRACAST_TEST_OUTPUT`` (default: the current folder)
as ``<name>.actual.png`` / ``<name>.diff.png``. With ``TETRACAST_UPDATE_BASELINES=1`` a missing
or different baseline is (re)written instead, for review and commit.

Also: ``ErrorObserver`` (collects VTK error/warning messages of an object), mesh checks
(``mesh_faces``, ``tet_volumes``), small synthetic meshes (``kuhn_grid``) and images
(``image_from_array``).
"""

import os

import numpy as np
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import VTK_TETRA, vtkCellArray, vtkUnstructuredGrid


class ErrorObserver:
    """Collects ErrorEvent / WarningEvent messages of VTK objects.

    >>> obs = ErrorObserver(filter_or_mapper); filter_or_mapper.Update(); obs.errors
    """

    def __init__(self, *objects):
        self.errors = []
        self.warnings = []
        for obj in objects:
            self.watch(obj)

    def watch(self, obj):
        obj.AddObserver("ErrorEvent", self._on_error)
        obj.AddObserver("WarningEvent", self._on_warning)

    def _on_error(self, _obj, _event, message=None):
        self.errors.append(str(message))

    _on_error.CallDataType = "string0"

    def _on_warning(self, _obj, _event, message=None):
        self.warnings.append(str(message))

    _on_warning.CallDataType = "string0"


def assert_image_matches(image, baseline, tolerance=2.0, output_dir=None, name=None):
    """Compare a rendered image (numpy RGB or vtkImageData) with a baseline PNG.

    Raises AssertionError with the measured RMSE, PSNR and SSIM when it differs by more than
    @a tolerance (RMSE in 8-bit levels), or when the baseline is missing.
    """
    import tetracast
    from . import scene

    vtk_image = scene.numpy_to_image(image) if isinstance(image, np.ndarray) else image
    name = name or os.path.splitext(os.path.basename(baseline))[0]
    output_dir = output_dir or os.environ.get("TETRACAST_TEST_OUTPUT", os.getcwd())
    os.makedirs(output_dir, exist_ok=True)
    prefix = os.path.join(output_dir, name)
    cmp = tetracast.vtkTetraCastImageComparator()
    update = os.environ.get("TETRACAST_UPDATE_BASELINES") == "1"
    if not os.path.exists(baseline):
        if update:
            os.makedirs(os.path.dirname(os.path.abspath(baseline)), exist_ok=True)
            tetracast.vtkTetraCastImageComparator.WriteImage(vtk_image, baseline)
            return {"rmse": 0.0, "written": baseline}
        tetracast.vtkTetraCastImageComparator.WriteImage(vtk_image, prefix + ".actual.png")
        raise AssertionError("missing baseline %s (actual image: %s.actual.png; run with "
                             "TETRACAST_UPDATE_BASELINES=1 to create it)" % (baseline, prefix))
    ok = cmp.CompareWithBaseline(vtk_image, baseline, float(tolerance), prefix)
    result = {"rmse": cmp.GetRMSE() * 255.0, "psnr": cmp.GetPSNR(), "ssim": cmp.GetSSIM(),
              "max": cmp.GetMaximumDifference() * 255.0}
    if not ok:
        if update:
            tetracast.vtkTetraCastImageComparator.WriteImage(vtk_image, baseline)
            result["written"] = baseline
            return result
        raise AssertionError(
            "image differs from %s: RMSE %.2f/255 > tolerance %.2f (PSNR %.1f dB, SSIM %.4f); "
            "see %s.actual.png and %s.diff.png"
            % (baseline, result["rmse"], tolerance, result["psnr"], result["ssim"], prefix,
               prefix))
    return result


def grid_arrays(grid):
    """(points (n, 3), tets (m, 4)) of a tetrahedral vtkUnstructuredGrid as numpy arrays."""
    pts = numpy_support.vtk_to_numpy(grid.GetPoints().GetData()).astype(np.float64)
    conn = numpy_support.vtk_to_numpy(grid.GetCells().GetConnectivityArray())
    return pts, conn.reshape(-1, 4).astype(np.int64)


def tet_volumes(points, tets):
    """Signed volumes of tetrahedra (positive: right-handed orientation)."""
    a, b, c, d = (points[tets[:, k]] for k in range(4))
    return np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6.0


def mesh_faces(tets):
    """Unique faces (sorted vertex triples) and how many tetrahedra share each."""
    faces = np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 2, 3]], tets[:, [0, 1, 3]],
                            tets[:, [0, 1, 2]]])
    faces.sort(axis=1)
    return np.unique(faces, axis=0, return_counts=True)


def image_from_array(values, spacing=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0), name="f"):
    """vtkImageData from a numpy array indexed [z, y, x] (x fastest, dtype kept)."""
    from vtkmodules.vtkCommonDataModel import vtkImageData

    nz, ny, nx = values.shape
    img = vtkImageData()
    img.SetDimensions(nx, ny, nz)
    img.SetSpacing(*spacing)
    img.SetOrigin(*origin)
    arr = numpy_support.numpy_to_vtk(np.ascontiguousarray(values).ravel(), deep=1)
    arr.SetName(name)
    img.GetPointData().SetScalars(arr)
    return img


def make_grid(points, tets, scalars=None, name="scalars"):
    """A vtkUnstructuredGrid of tetrahedra from numpy arrays."""
    grid = vtkUnstructuredGrid()
    p = vtkPoints()
    p.SetData(numpy_support.numpy_to_vtk(np.ascontiguousarray(points, dtype=np.float64),
                                         deep=1))
    grid.SetPoints(p)
    tets = np.ascontiguousarray(tets, dtype=np.int64)
    offsets = np.arange(0, 4 * len(tets) + 1, 4, dtype=np.int64)
    cells = vtkCellArray()
    cells.SetData(numpy_support.numpy_to_vtkIdTypeArray(offsets, deep=1),
                  numpy_support.numpy_to_vtkIdTypeArray(tets.ravel(), deep=1))
    grid.SetCells(VTK_TETRA, cells)
    if scalars is not None:
        arr = numpy_support.numpy_to_vtk(np.ascontiguousarray(scalars, dtype=np.float64),
                                         deep=1)
        arr.SetName(name)
        grid.GetPointData().SetScalars(arr)
    return grid


# The six tetrahedra of a Kuhn (Freudenthal) cube, as paths 0 -> 7 along the cube's edges.
_KUHN = [(0, 1, 3, 7), (0, 1, 5, 7), (0, 2, 3, 7), (0, 2, 6, 7), (0, 4, 5, 7), (0, 4, 6, 7)]


def kuhn_grid(n, lower=(0.0, 0.0, 0.0), upper=(1.0, 1.0, 1.0), field=None):
    """A conforming Kuhn tetrahedrization of a box with n^3 cubes (6 n^3 tetrahedra).

    @a field maps (x, y, z) arrays to point scalars (default: constant 1).
    """
    n = int(n)
    axes = [np.linspace(lower[a], upper[a], n + 1) for a in range(3)]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    points = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    idx = np.arange((n + 1) ** 3).reshape(n + 1, n + 1, n + 1)  # [k, j, i]
    corners = []
    for c in range(8):
        di, dj, dk = c & 1, (c >> 1) & 1, (c >> 2) & 1
        corners.append(idx[dk:dk + n, dj:dj + n, di:di + n].ravel())
    corners = np.stack(corners, axis=1)
    tets = np.concatenate([corners[:, list(t)] for t in _KUHN])
    vol = tet_volumes(points, tets)
    flip = vol < 0
    tets[flip, 2], tets[flip, 3] = tets[flip, 3].copy(), tets[flip, 2].copy()
    values = np.ones(len(points)) if field is None else field(points[:, 0], points[:, 1],
                                                               points[:, 2])
    return make_grid(points, tets, values)


_MEMORY_LIMIT_PRELUDE = """
import re, resource, sys
from vtkmodules.vtkCommonCore import vtkSMPTools
if not vtkSMPTools.SetBackend(%(backend)r):
    print("backend unavailable")
    sys.exit(0)
# Two threads whatever the machine: their stacks (8 MB each with STDThread) count against the
# cap, and on many cores they alone would exhaust the headroom before the code runs.
vtkSMPTools.Initialize(2)
import tetracast
from tetracast import scene, testing
def limit_memory():
    used = int(re.search(r"VmSize:\\s+(\\d+)", open("/proc/self/status").read()).group(1)) * 1024
    hard = resource.getrlimit(resource.RLIMIT_AS)[1]
    resource.setrlimit(resource.RLIMIT_AS, (used + %(headroom)d * 2**20, hard))
"""


def run_with_memory_limit(code, headroom_mb, backend="TBB", timeout=300):
    """Run @a code in a fresh Python process with vtkSMPTools' @a backend; the code calls
    ``limit_memory()`` to cap the address space at its current size plus @a headroom_mb
    (Linux). Returns (return code, combined output). For tests that running out of memory
    gives an error, not an abort (an exception leaving C++ into VTK or Python ends the
    process with SIGABRT)."""
    import subprocess
    import sys

    script = _MEMORY_LIMIT_PRELUDE % {"backend": backend, "headroom": int(headroom_mb)} + code
    done = subprocess.run([sys.executable, "-c", script], stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, timeout=timeout, env=dict(os.environ))
    return done.returncode, done.stdout.decode("utf-8", "replace")
