"""pvbatch under MPI (run with `mpirun -np 2 pvbatch ...`): the CT-head scene of
pvbatch_representation.py, rendered with "TetraCast Volume" on distributed data, composited by
ParaView, compared with the single-rank baseline.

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
from paraview.simple import Hide, Render  # noqa: E402

IMAGE_TOLERANCE = 3.0  # RMSE in 8-bit levels against the one-rank image
FILTER_TOLERANCE = 3.0

ranks = servermanager.vtkProcessModule.GetProcessModule().GetNumberOfLocalPartitions()
print("ranks:", ranks)
expected_ranks = int(os.environ.get("TETRACAST_MPI_RANKS", "2"))
assert ranks == expected_ranks, "run me with mpirun -np %d (got %d)" % (expected_ranks, ranks)

pvs.load_plugin(globals())
reader = pvs.open_head()
bounds = reader.GetDataInformation().GetBounds()
scalar_range = reader.PointData[pvs.ARRAY].GetRange()
view = pvs.make_view()

img_disp = pvs.show_tetracast(reader, view, scalar_range, bounds)
img_disp.TetraCastTargetNumberOfTetrahedra = pvs.TARGET
pvs.set_head_camera(view, bounds)
Render(view)
shot = pvs.screenshot(view, "paraview_mpi_image_path")
pvs.compare_with_baseline(shot, "paraview_headsq_composite", IMAGE_TOLERANCE)
Hide(reader, view)

reduction = AdaptiveTetrahedralReduction(Input=reader)  # noqa: F821 (defined by LoadPlugin)
reduction.TargetNumberOfTetrahedra = pvs.TARGET // ranks
reduction.UpdatePipeline()
print("filter path: %d tetrahedra over %d ranks"
      % (reduction.GetDataInformation().GetNumberOfCells(), ranks))
pvs.show_tetracast(reduction, view, scalar_range, bounds)
Render(view)
shot = pvs.screenshot(view, "paraview_mpi_filter_path")
pvs.compare_with_baseline(shot, "paraview_headsq_composite", FILTER_TOLERANCE)
print("ok")
