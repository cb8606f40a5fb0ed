"""pvbatch: `import tetracast` inside ParaView's Python. The plugin build wraps the same VTK
modules for ParaView's VTK 9.2 (Wrapping/ParaView/CMakeLists.txt), so the package imported here
is the ParaView flavour, next to ParaView's own vtkmodules, and its classes work with ParaView's
VTK objects; the plugin's proxies are the ParaView-pipeline side of the same classes."""
import os

import vtkmodules
from vtkmodules.vtkCommonDataModel import vtkImageData

import tetracast
from tetracast import data, scene

# The package of the plugin build (<build>/lib/paraview-5.11/plugins/TetraCast/TetraCast.so ->
# <build>/lib/python3/...), on ParaView's VTK (not Debian's VTK 9.1).
build_lib = os.environ["TETRACAST_PLUGIN"]
for _ in range(4):
    build_lib = os.path.dirname(build_lib)
assert os.path.realpath(tetracast.__file__).startswith(os.path.realpath(build_lib)), \
    (tetracast.__file__, build_lib)
assert "paraview" in vtkmodules.__file__, vtkmodules.__file__
assert "L2-best" in tetracast.vtkAdaptiveTetrahedralReduction.__doc__  # wrapped docstrings

# The VTK-level classes: the adaptive mapper reduces and ray casts without a window.
img = data.load("headsq")
mapper = tetracast.vtkAdaptiveVolumeMapper()
mapper.SetInputData(img)
mapper.SetTargetNumberOfTetrahedra(5000)
prop = scene.make_property(img.GetScalarRange(), "ct", bounds=img.GetBounds())
cam = scene.make_camera(img.GetBounds(), azimuth=-90, elevation=10, view_up=(0, 0, -1))
out = vtkImageData()
assert mapper.RenderToImage(cam, scene.make_volume(mapper, prop), 64, 64, out)
rgba = scene.image_to_numpy(out)
assert rgba[..., 3].max() > 0.5 and mapper.GetNumberOfReductions() == 1
assert mapper.GetTetraMapper().GetNumberOfLostRays() == 0

# The proxies of the same plugin, in the same interpreter.
from paraview.simple import LoadPlugin, OpenDataFile  # noqa: E402

LoadPlugin(os.environ["TETRACAST_PLUGIN"], remote=False, ns=globals())
reader = OpenDataFile(data.resolve("headsq"))
reduction = AdaptiveTetrahedralReduction(Input=reader)  # noqa: F821 (defined by LoadPlugin)
reduction.TargetNumberOfTetrahedra = 5000
reduction.UpdatePipeline()
reduction.UpdatePropertyInformation()
assert 0.0 < reduction.GetProperty("RelativeRMSErrorInfo").GetData() < 0.2
print("ok")
