"""pvbatch under MPI (run with `mpirun -np 2 pvbatch ...`): scenes rendered with
"TetraCast Volume" on distributed data, composited by ParaView, compared with single-rank
baselines (TETRACAST_MPI_RANKS=1 runs the same script on one rank, e.g. to write them).

- Fixed mesh (fire_ug.vtu, tetrahedralized by the representation): the view redistributes the
  grid into kd-tree regions, each rank ray casts its region, ParaView composites in visibility
  order. Same cells as on one rank, so this measures the compositing: MESH_TOLERANCE.
- The fixed mesh's values averaged per cell (a cell array): rendered constant per cell on the
  redistributed regions, close to the point-data picture.
- Image path: the reader gives each rank one box-shaped piece of the image; each rank reduces its
  piece (its share of the target) and ray casts it; the representation hands the piece boxes to
  the view as the ordered-compositing partition. Tolerance IMAGE_TOLERANCE: the pieces are
  reduced independently, so the mesh (and the L2 fit near the cut) differs from the one-rank
  mesh; the compositing itself is exact.
- Filter path: AdaptiveTetrahedralReduction runs per piece; the view redistributes the
  unstructured grid into kd-tree regions (boundary cells assigned to one region) for ordered
  compositing. Tolerance FILTER_TOLERANCE.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import tetracast_pvscene as pvs  # noqa: E402
from paraview import servermanager  # noqa: E402
from paraview.simple import Hide, OpenDataFile, Render  # noqa: E402

MESH_TOLERANCE = 2.0  # RMSE in 8-bit levels against the one-rank image
IMAGE_TOLERANCE = 10.0
FILTER_TOLERANCE = 10.0

ranks = servermanager.vtkProcessModule.GetProcessModule().GetNumberOfLocalPartitions()
print("ranks:", ranks)
expected_ranks = int(os.environ.get("TETRACAST_MPI_RANKS", "2"))
assert ranks == expected_ranks, "run me with mpirun -np %d (got %d)" % (expected_ranks, ranks)

pvs.load_plugin(globals())


def check(shot, baseline, tolerance):
    """Compare with a one-rank baseline; only a one-rank run may (re)write baselines."""
    if ranks == 1:
        return pvs.compare_with_baseline(shot, baseline, tolerance)
    return pvs.compare(shot, os.path.join(pvs.BASELINES, baseline + ".png"), tolerance, baseline)


def make_parallel_view():
    """A render view that renders in parallel. ParaView decides that once per process from an
    X/OpenGL probe; on a loaded machine one rank's probe occasionally fails, the view then falls
    back to non-distributed rendering and a representation that requires distributed rendering
    (ParaView's own unstructured volume too) stalls the ranks. The test runs pvbatch with
    --disable-xdisplay-test (Xvfb and Mesa are known to work); this check turns any remaining
    fallback into a clear failure instead of a hang."""
    candidate = pvs.make_view()
    if not candidate.GetClientSideObject().GetRemoteRenderingAvailable():
        raise RuntimeError("the render view cannot render in parallel (a rank failed ParaView's "
                           "X/OpenGL probe)")
    return candidate


view = make_parallel_view()

fire = OpenDataFile(os.path.join(pvs.SOURCE, "Testing", "Data", "fire_ug.vtu"))
fire.UpdatePipeline()
fire_bounds = fire.GetDataInformation().GetBounds()
pvs.show_tetracast(fire, view, fire.PointData["t"].GetRange(), fire_bounds, array="t")
pvs.set_head_camera(view, fire_bounds, azimuth=-60.0, elevation=30.0, up=(0.0, 0.0, 1.0))
Render(view)
shot = pvs.screenshot(view, "paraview_mpi_fire")
check(shot, "paraview_fire_composite", MESH_TOLERANCE)
Hide(fire, view)

# The same mesh with its values averaged per cell: the redistribution carries the cell array,
# each rank renders its region constant per cell; close to the point-data picture.
from paraview.simple import PointDatatoCellData  # noqa: E402

fire_cells = PointDatatoCellData(Input=fire)
pvs.show_tetracast(fire_cells, view, fire.PointData["t"].GetRange(), fire_bounds, array="t",
                   association="CELLS")
Render(view)
shot_cells = pvs.screenshot(view, "paraview_mpi_fire_cells")
cells_rgb = pvs.read_png(shot_cells)
difference = pvs.rmse(cells_rgb, pvs.read_png(shot))
print("fire, cell data against point data: RMSE %.2f (8-bit levels)" % difference)
assert cells_rgb.max() > 100, "the cell-data picture is empty"
assert difference < 12.0, difference
Hide(fire_cells, view)

reader = pvs.open_head()
bounds = reader.GetDataInformation().GetBounds()
scalar_range = reader.PointData[pvs.ARRAY].GetRange()

img_disp = pvs.show_tetracast(reader, view, scalar_range, bounds)
img_disp.TetraCastTargetNumberOfTetrahedra = pvs.TARGET
pvs.set_head_camera(view, bounds)
Render(view)
shot = pvs.screenshot(view, "paraview_mpi_image_path")
check(shot, "paraview_headsq_composite", IMAGE_TOLERANCE)
Hide(reader, view)

reduction = AdaptiveTetrahedralReduction(Input=reader)  # noqa: F821 (defined by LoadPlugin)
reduction.TargetNumberOfTetrahedra = pvs.TARGET // ranks
reduction.UpdatePipeline()
print("filter path: %d tetrahedra over %d ranks"
      % (reduction.GetDataInformation().GetNumberOfCells(), ranks))
pvs.show_tetracast(reduction, view, scalar_range, bounds)
Render(view)
shot = pvs.screenshot(view, "paraview_mpi_filter_path")
check(shot, "paraview_headsq_composite", FILTER_TOLERANCE)
print("ok")
