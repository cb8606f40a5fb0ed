"""OptimizationVoxelStride: the collapses, flips and relocation on a sublattice of the voxels;
the final fit, the reported errors and the output from all voxels; the automatic choice."""

import numpy as np
import pytest
from vtkmodules.util import numpy_support
from vtkmodules.vtkCommonCore import vtkPoints, vtkSMPTools
from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPolyData
from vtkmodules.vtkFiltersCore import vtkProbeFilter

import tetracast
from tetracast import testing


def smooth_image(n=48):
    """A volume smooth at the voxel scale (what the sublattice is for)."""
    z, y, x = np.meshgrid(*(np.linspace(0.0, 1.0, n),) * 3, indexing="ij")
    v = np.tanh(8.0 * (np.sqrt((x - 0.45) ** 2 + (y - 0.5) ** 2 + (z - 0.55) ** 2) - 0.3))
    v += 0.3 * np.sin(5.0 * x) * np.cos(3.0 * y)
    img = vtkImageData()
    img.SetDimensions(n, n, n)
    arr = numpy_support.numpy_to_vtk(v.ravel().astype(np.float32), deep=1)
    arr.SetName("f")
    img.GetPointData().SetScalars(arr)
    return img, v


def reduce(img, stride, target=6000):
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputData(img)
    red.SetTargetNumberOfTetrahedra(target)
    red.SetOptimizationVoxelStride(stride)
    obs = testing.ErrorObserver(red)
    red.Update()
    return red, obs


def probe_rms(grid, values):
    """Relative RMS error of @a grid's piecewise-linear field over every voxel, by probing."""
    n = values.shape[0]
    k, j, i = np.meshgrid(*(np.arange(n),) * 3, indexing="ij")
    pts = vtkPoints()
    pts.SetData(numpy_support.numpy_to_vtk(
        np.stack([i.ravel(), j.ravel(), k.ravel()], axis=1).astype(np.float64), deep=1))
    pd = vtkPolyData()
    pd.SetPoints(pts)
    probe = vtkProbeFilter()
    probe.SetInputData(pd)
    probe.SetSourceData(grid)
    probe.Update()
    out = probe.GetOutput().GetPointData()
    u = numpy_support.vtk_to_numpy(out.GetArray("f")).astype(np.float64)
    valid = numpy_support.vtk_to_numpy(out.GetArray("vtkValidPointMask")).astype(bool)
    assert valid.all()
    f = values.ravel().astype(np.float32).astype(np.float64)
    return float(np.sqrt(np.mean((u - f) ** 2)) / (f.max() - f.min()))


@pytest.mark.parametrize("stride", [2, 4])
def test_sublattice_passes_give_a_valid_mesh_with_errors_over_all_voxels(stride):
    img, values = smooth_image()
    full, obs1 = reduce(img, 1)
    sub, obs = reduce(img, stride)
    assert not obs.errors and not obs1.errors
    grid = sub.GetOutput()
    pts, tets = testing.grid_arrays(grid)
    assert abs(len(tets) - 6000) <= 120
    assert np.all(testing.tet_volumes(pts, tets) > 0)
    faces, counts = testing.mesh_faces(tets)
    assert counts.max() <= 2
    # The reported error is the one over all voxels (not the sublattice's) ...
    rms = probe_rms(grid, values)
    assert sub.GetRelativeRMSError() == pytest.approx(rms, rel=2e-3)
    # ... and on smooth data close to what judging by every voxel gives.
    assert sub.GetRelativeRMSError() <= 1.1 * full.GetRelativeRMSError()
    assert sub.GetRelativeRMSError() >= 0.8 * full.GetRelativeRMSError()


def test_sublattice_passes_do_not_depend_on_the_thread_count():
    img, _ = smooth_image(40)
    meshes = []
    try:
        for threads in (1, 2, 3):
            vtkSMPTools.Initialize(threads)
            red, obs = reduce(img, 4, target=4000)
            assert not obs.errors
            pts, tets = testing.grid_arrays(red.GetOutput())
            vals = numpy_support.vtk_to_numpy(red.GetOutput().GetPointData().GetScalars())
            meshes.append((pts.copy(), tets.copy(), vals.copy()))
    finally:
        vtkSMPTools.Initialize(0)
    for other in meshes[1:]:
        assert all(np.array_equal(a, b) for a, b in zip(meshes[0], other))


def test_automatic_stride_only_for_smooth_data_with_many_voxels_per_cell():
    img, values = smooth_image()
    red, obs = reduce(img, 0, target=1000)  # 110 voxels per cell
    assert not obs.errors and red.GetEffectiveOptimizationVoxelStride() == 4
    assert red.GetRelativeRMSError() == pytest.approx(probe_rms(red.GetOutput(), values),
                                                      rel=2e-3)
    red, _ = reduce(img, 0, target=2000)  # 55 per cell
    assert red.GetEffectiveOptimizationVoxelStride() == 2
    red, _ = reduce(img, 0, target=6000)  # 18 per cell
    assert red.GetEffectiveOptimizationVoxelStride() == 1
    # Detail at the voxel scale (noise on the same field): every voxel.
    noisy = smooth_image()[0]
    v = numpy_support.vtk_to_numpy(noisy.GetPointData().GetScalars())
    v += np.random.default_rng(3).normal(0.0, 0.05, v.shape).astype(np.float32)
    red, _ = reduce(noisy, 0, target=1000)
    assert red.GetEffectiveOptimizationVoxelStride() == 1
    # Explicit strides are used as given; without any pass there is none.
    red, _ = reduce(img, 2, target=1000)
    assert red.GetEffectiveOptimizationVoxelStride() == 2
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputData(img)
    red.SetTargetNumberOfTetrahedra(1000)
    red.SetCoarseningFraction(0.0)
    red.SetFlipRounds(0)
    red.SetOptimizationSweeps(0)
    red.Update()
    assert red.GetEffectiveOptimizationVoxelStride() == 1


def test_stride_other_than_0_1_2_4_is_a_clear_error():
    img, _ = smooth_image(16)
    red, obs = reduce(img, 3, target=500)
    assert obs.errors and "OptimizationVoxelStride" in " ".join(obs.errors)
    assert red.GetOutput().GetNumberOfCells() == 0
