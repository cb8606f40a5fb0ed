"""Scene for the GUI screenshots (run by make_screenshots.sh inside the paraview GUI)."""
import os
from paraview.simple import *
LoadPlugin(os.environ["TETRACAST_PLUGIN"], remote=False, ns=globals())
src = os.environ["TETRACAST_SOURCE_DIR"]
reader = OpenDataFile(os.path.join(src, "Testing", "Data", "headsq", "quarter.nhdr"))
RenameSource("headsq", reader)
red = AdaptiveTetrahedralReduction(Input=reader)
red.TargetNumberOfTetrahedra = 60000
view = GetActiveViewOrCreate("RenderView")
view.OrientationAxesVisibility = 1
disp = Show(red, view)
disp.SetRepresentationType("TetraCast Volume")
ColorBy(disp, ("POINTS", "ImageFile"))
lut = GetColorTransferFunction("ImageFile")
pwf = GetOpacityTransferFunction("ImageFile")
lo, hi = reader.PointData["ImageFile"].GetRange()
s = hi - lo
pwf.Points = [lo, 0, .5, 0, lo + .2 * s, 0, .5, 0, lo + .3 * s, .08, .5, 0, lo + .42 * s, .08, .5, 0,
              lo + .5 * s, .6, .5, 0, hi, .9, .5, 0]
disp.ScalarOpacityFunction = pwf
lut.RGBPoints = [lo, 0, 0, 0, lo + .3 * s, .85, .45, .3, lo + .5 * s, 1, .95, .85, hi, 1, 1, 1]
lut.ColorSpace = "RGB"
disp.TetraCastScalarOpacityUnitDistance = 3.2
disp.SetScalarBarVisibility(view, True)
view.CameraPosition = [100.8, -507.6, 176.3]
view.CameraFocalPoint = [100.8, 100.8, 69.0]
view.CameraViewUp = [0, 0, -1]
SetActiveSource(red)
Render(view)
