"""Subprocess helpers of the benchmark report (``python3 -m tetracast.report_worker ...``).

Some measurements need a fresh process: the thread count of vtkSMPTools is read from
``VTK_SMP_MAX_THREADS`` when a process starts, and a process's peak memory only ever grows.
Each command prints one JSON object on stdout.

Commands::

    render VTU SIZE CONFIG_JSON   render a mesh with vtkTetraRayCastMapper (stiff-aware, default
                                  termination); CONFIG_JSON holds range, preset, view, repeats
    reduce N TARGET               reduce a synthetic smooth N^3 volume to TARGET tetrahedra
    reduce-data NAME N TARGET OPTIONS_JSON
                                  reduce data set NAME resampled to N^3 to TARGET tetrahedra
                                  with filter options {"CoarseningFraction": 0.0, ...}
"""

import json
import os
import resource
import sys
import time

import numpy as np


def synthetic_volume(n):
    """A smooth N^3 float volume on the unit cube: a few Gaussian blobs over a gentle wave.

    Smooth but not trivial, so the adaptive refinement has somewhere to go; the same function is
    sampled at every size, so reduction times at different sizes reduce the same field.
    """
    from vtkmodules.util import numpy_support
    from vtkmodules.vtkCommonDataModel import vtkImageData

    t = np.linspace(0.0, 1.0, n, dtype=np.float32)
    z, y, x = np.meshgrid(t, t, t, indexing="ij")
    f = 0.15 * np.sin(3.0 * x) * np.cos(2.0 * y)
    for cx, cy, cz, s, a in ((0.3, 0.4, 0.5, 0.08, 1.0), (0.7, 0.6, 0.4, 0.12, 0.8),
                             (0.5, 0.2, 0.7, 0.05, 0.9), (0.6, 0.75, 0.75, 0.03, 0.7)):
        f += a * np.exp(-((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / (2.0 * s * s))
    img = vtkImageData()
    img.SetDimensions(n, n, n)
    img.SetSpacing(1.0 / (n - 1), 1.0 / (n - 1), 1.0 / (n - 1))
    arr = numpy_support.numpy_to_vtk(np.ascontiguousarray(f.ravel()), deep=1)
    arr.SetName("f")
    img.GetPointData().SetScalars(arr)
    return img


def _os_threads():
    """Threads of this process right now (Linux)."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return None


def cmd_render(vtu, size, config):
    import tetracast
    from vtkmodules.vtkCommonCore import vtkSMPTools
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

    from . import scene

    threads_before = _os_threads()
    r = vtkXMLUnstructuredGridReader()
    r.SetFileName(vtu)
    r.Update()
    grid = r.GetOutput()
    prop = scene.make_property(config["range"], config["preset"], bounds=grid.GetBounds())
    cam = scene.make_camera(grid.GetBounds(), **config["view"])
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputData(grid)
    scene.render_tetracast(mapper, prop, cam, (size, size))  # preprocessing
    times, cpu = [], []
    for _ in range(max(1, config.get("repeats", 3))):
        c0, w0 = time.process_time(), time.perf_counter()
        _, seconds = scene.render_tetracast(mapper, prop, cam, (size, size))
        cpu.append((time.process_time() - c0) / max(time.perf_counter() - w0, 1e-9))
        times.append(seconds)
    k = int(np.argmin(times))
    return {"render_s": times[k], "cpu_per_wall": cpu[k],
            "smp_backend": vtkSMPTools.GetBackend(),
            "smp_estimated_threads": vtkSMPTools.GetEstimatedNumberOfThreads(),
            "os_threads_before": threads_before, "os_threads_after": _os_threads(),
            "env_VTK_SMP_MAX_THREADS": os.environ.get("VTK_SMP_MAX_THREADS")}


def _timed_reduction(img, target, options=None):
    """vtkAdaptiveTetrahedralReduction of @a img to @a target tetrahedra with filter options
    (SetX(value)), timed: the fields every reduce command reports."""
    import tetracast

    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputData(img)
    red.SetTargetNumberOfTetrahedra(target)
    for key, value in sorted((options or {}).items()):
        getattr(red, "Set" + key)(value)
    t0 = time.perf_counter()
    red.Update()
    seconds = time.perf_counter() - t0
    out = red.GetOutput()
    return {"target": target, "seconds": seconds, "tets": out.GetNumberOfCells(),
            "vertices": out.GetNumberOfPoints(),
            "relative_rms_error": red.GetRelativeRMSError(),
            "voxel_stride": red.GetEffectiveOptimizationVoxelStride(),
            "peak_rss_mb": _peak_rss_mb()}


def cmd_reduce(n, target):
    result = {"n": n, "voxels": n ** 3}
    result.update(_timed_reduction(synthetic_volume(n), target))
    return result


def resampled_volume(name, n):
    """Data set @a name (tetracast.data) resampled trilinearly to exactly N^3 voxels over its
    bounds (the real data here is smaller than 256^3; the reduction's time at 256^3 on real
    data, not only on the smooth synthetic volume)."""
    from vtkmodules.vtkImagingCore import vtkImageReslice

    from . import data

    img = data.load(name)
    lo, hi = img.GetBounds()[0::2], img.GetBounds()[1::2]
    rs = vtkImageReslice()
    rs.SetInputData(img)
    rs.SetInterpolationModeToLinear()
    rs.SetOutputOrigin(lo)
    rs.SetOutputSpacing([(h - l) / (n - 1) for l, h in zip(lo, hi)])
    rs.SetOutputExtent(0, n - 1, 0, n - 1, 0, n - 1)
    rs.Update()
    return rs.GetOutput()


def cmd_reduce_data(name, n, target, options):
    """Like cmd_reduce, on resampled_volume(name, n), with filter options (SetX(value))."""
    img = resampled_volume(name, n)
    result = {"dataset": name, "n": n, "voxels": n ** 3, "options": options,
              "scalar_type": img.GetPointData().GetScalars().GetDataTypeAsString()}
    result.update(_timed_reduction(img, target, options))
    return result


def _peak_rss_mb():
    """Peak resident memory of this process (MB), volume and interpreter included.

    VmHWM of /proc/self/status, not getrusage's ru_maxrss: Linux keeps ru_maxrss across
    exec(), so a worker would report its parent's peak."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv):
    if len(argv) >= 4 and argv[0] == "render":
        result = cmd_render(argv[1], int(argv[2]), json.loads(argv[3]))
    elif len(argv) >= 3 and argv[0] == "reduce":
        result = cmd_reduce(int(argv[1]), int(argv[2]))
    elif len(argv) >= 5 and argv[0] == "reduce-data":
        result = cmd_reduce_data(argv[1], int(argv[2]), int(argv[3]), json.loads(argv[4]))
    else:
        sys.stderr.write(__doc__)
        return 2
    sys.stdout.write(json.dumps(result) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
