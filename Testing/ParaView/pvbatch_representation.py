"""pvbatch: the "TetraCast Volume" representation on a real volume (the bundled CT head).

1. AdaptiveTetrahedralReduction (the filter proxy) reduces the head; the unstructured grid is
   shown with "TetraCast Volume" in composite mode, a stored reduction of the head
   (Testing/Data/headsq_reduced_30k.vtu) in iso-surface mode; both screenshots are compared
   with baselines.
2. The image itself is shown with "TetraCast Volume" (the representation reduces it, with the
   same target): the screenshot equals the filter path's, and the reduction is cached (a camera,
   transfer-function or render-setting change does not reduce again; a new target does).
3. A cell array (the reduced grid's values averaged per cell) is rendered constant per cell:
   close to the point-array picture, not equal to it. An image's cell array is reduced as
   samples at the cell centres and rendered like the point array.

A failed assertion makes pvbatch exit with 1. (No sys.exit(0) at the end: leaving pvbatch that
way while a render view exists aborts in the X teardown, with ParaView's own representations
too.)
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import tetracast_pvscene as pvs  # noqa: E402
from paraview.simple import Hide, OpenDataFile, Render  # noqa: E402

TOLERANCE = 2.0  # RMSE in 8-bit levels, as for the VTK-flavour regression images

pvs.load_plugin(globals())
reader = pvs.open_head()
info = reader.GetDataInformation()
bounds = info.GetBounds()
scalar_range = reader.PointData[pvs.ARRAY].GetRange()

# 1. Reduction filter, then the representation on the unstructured grid.
reduction = AdaptiveTetrahedralReduction(Input=reader)  # noqa: F821 (defined by LoadPlugin)
reduction.TargetNumberOfTetrahedra = pvs.TARGET
reduction.UpdatePipeline()
cells = reduction.GetDataInformation().GetNumberOfCells()
assert 0.9 * pvs.TARGET <= cells <= 1.05 * pvs.TARGET, cells

view = pvs.make_view()
disp = pvs.show_tetracast(reduction, view, scalar_range, bounds)
assert "TetraCast Volume" in disp.GetProperty("Representation").Available
pvs.set_head_camera(view, bounds)
Render(view)
shot = pvs.screenshot(view, "paraview_headsq_composite")
pvs.compare_with_baseline(shot, "paraview_headsq_composite", TOLERANCE)
# Empty-space skipping (on by default) changes nothing visible: the same picture without it.
assert disp.TetraCastSkipEmptySpace == 1
disp.TetraCastSkipEmptySpace = 0
Render(view)
shot_noskip = pvs.screenshot(view, "paraview_headsq_composite_noskip")
pvs.compare(shot_noskip, shot, 0.5, "no_skipping_vs_skipping")
disp.TetraCastSkipEmptySpace = 1
# Adaptive image refinement (advanced, off by default): close to one ray per pixel.
assert disp.TetraCastImageRefinement == 0
disp.TetraCastImageRefinement = 2.0 / 255.0
Render(view)
shot_refined = pvs.screenshot(view, "paraview_headsq_composite_refined")
pvs.compare(shot_refined, shot, 1.0, "image_refinement_vs_one_ray_per_pixel")
disp.TetraCastImageRefinement = 0.0

Hide(reduction, view)
# Iso-surface mode on a stored reduction of the head (Testing/Data/make_reduced_headsq.py, the
# same target): an iso-surface's facets move with any change of the reduction, the picture by
# several 8-bit levels, and this baseline tests the representation and the ray caster.
stored = OpenDataFile(os.path.join(pvs.SOURCE, "Testing", "Data", "headsq_reduced_30k.vtu"))
stored.UpdatePipeline()
assert 0.9 * pvs.TARGET <= stored.GetDataInformation().GetNumberOfCells() <= 1.05 * pvs.TARGET
iso_disp = pvs.show_tetracast(stored, view, scalar_range, bounds)
pvs.set_iso(iso_disp, scalar_range)
Render(view)
shot_iso = pvs.screenshot(view, "paraview_headsq_iso")
pvs.compare_with_baseline(shot_iso, "paraview_headsq_iso", TOLERANCE)
Hide(stored, view)

# 2. The image path: the representation reduces the image itself, cached.
img_disp = pvs.show_tetracast(reader, view, scalar_range, bounds)
img_disp.TetraCastTargetNumberOfTetrahedra = pvs.TARGET
Render(view)
shot_img = pvs.screenshot(view, "paraview_headsq_image_path")
# Same reduction settings on the same image: the same grid, so the same picture.
pvs.compare(shot_img, shot, 0.5, "image_path_vs_filter_path")
assert pvs.number_of_reductions(img_disp) == 1

view.CameraPosition = [p * 1.05 for p in view.CameraPosition]
img_disp.TetraCastEarlyRayTermination = 0.9
img_disp.TetraCastIntegrationMode = "Trapezoid (paper)"
pvs.set_iso(img_disp, scalar_range)
Render(view)
assert pvs.number_of_reductions(img_disp) == 1, "a render setting re-ran the reduction"

img_disp.TetraCastTargetNumberOfTetrahedra = pvs.TARGET // 2
Render(view)
Render(view)
assert pvs.number_of_reductions(img_disp) == 2, pvs.number_of_reductions(img_disp)
Hide(reader, view)

# 3. Cell data on the unstructured grid.
from paraview.simple import PointDatatoCellData  # noqa: E402

p2c = PointDatatoCellData(Input=reduction)
p2c.UpdatePipeline()
cell_disp = pvs.show_tetracast(p2c, view, scalar_range, bounds, association="CELLS")
pvs.set_head_camera(view, bounds)
Render(view)
shot_cells = pvs.screenshot(view, "paraview_headsq_cells")
cells_rgb, points_rgb = pvs.read_png(shot_cells), pvs.read_png(shot)
difference = pvs.rmse(cells_rgb, points_rgb)
print("cell data vs point data RMSE %.2f (8-bit levels)" % difference)
assert cells_rgb.max() > 100, "the cell-data picture is empty"
assert 0.5 < difference < 12.0, difference
Hide(p2c, view)

# The image's values averaged per voxel cell: the representation reduces the cell array as
# samples at the cell centres (the filter's rule) and renders the fitted point values.
img_cells = PointDatatoCellData(Input=reader)
img_cells.UpdatePipeline()
img_cell_disp = pvs.show_tetracast(img_cells, view, scalar_range, bounds, association="CELLS")
img_cell_disp.TetraCastTargetNumberOfTetrahedra = pvs.TARGET
Render(view)
shot_img_cells = pvs.screenshot(view, "paraview_headsq_image_cells")
img_cells_rgb = pvs.read_png(shot_img_cells)
difference = pvs.rmse(img_cells_rgb, points_rgb)
print("image cell data vs point data RMSE %.2f (8-bit levels)" % difference)
assert img_cells_rgb.max() > 100, "the image cell-data picture is empty"
assert difference < 12.0, difference
assert pvs.number_of_reductions(img_cell_disp) == 1
print("ok")
