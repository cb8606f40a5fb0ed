"""pvbatch: load the TetraCast plugin, find its filter proxy and run it on a real volume (the
bundled CT head), checking the output is a tetrahedral grid of about the requested size."""
import os
import sys

from paraview.simple import (LoadPlugin, OpenDataFile, UpdatePipeline,
                             servermanager)

plugin = os.environ["TETRACAST_PLUGIN"]
LoadPlugin(plugin, remote=False, ns=globals())
assert "AdaptiveTetrahedralReduction" in globals(), "the plugin's filter proxy is missing"

head = os.path.join(os.environ["TETRACAST_SOURCE_DIR"], "Testing", "Data", "headsq",
                    "quarter.nhdr")
reader = OpenDataFile(head)
reduction = AdaptiveTetrahedralReduction(Input=reader)  # noqa: F821 (defined by LoadPlugin)
reduction.TargetNumberOfTetrahedra = 20000
reduction.UpdatePipeline()

info = reduction.GetDataInformation()
cells = info.GetNumberOfCells()
points = info.GetNumberOfPoints()
print("AdaptiveTetrahedralReduction: %d tetrahedra, %d points" % (cells, points))
assert 0.9 * 20000 <= cells <= 1.05 * 20000, cells
grid = servermanager.Fetch(reduction)
assert grid.IsA("vtkUnstructuredGrid")
assert grid.IsHomogeneous() and grid.GetCellType(0) == 10  # VTK_TETRA
assert grid.GetPointData().GetScalars() is not None
assert grid.GetCellData().GetArray("RefinementLevel") is not None

# Vertex relocation (default two sweeps) is a filter property: off gives about the same cell
# count (the same up to the 2-3 and 3-2 flips of the second pass of flips the sweeps bring).
assert reduction.OptimizationSweeps == 2
reduction.OptimizationSweeps = 0
reduction.UpdatePipeline()
assert abs(reduction.GetDataInformation().GetNumberOfCells() - cells) <= cells // 100

# So are the edge collapses (default CoarseningFraction 0.5): off, the same count.
assert abs(reduction.CoarseningFraction - 0.5) < 1e-12
reduction.CoarseningFraction = 0.0
reduction.UpdatePipeline()
assert abs(reduction.GetDataInformation().GetNumberOfCells() - cells) <= cells // 50

# And the quality bound of the collapses, flips and relocation (default 0.1): rounder cells,
# about the same count.
assert abs(reduction.QualityFraction - 0.1) < 1e-12
reduction.QualityFraction = 0.5
reduction.UpdatePipeline()
assert abs(reduction.GetDataInformation().GetNumberOfCells() - cells) <= cells // 50
print("ok")
sys.exit(0)
