"""pvbatch: the README's ParaView example runs as written (plugin path and data folder filled
in from the test environment) and its filter produces a tetrahedral grid."""
import os
import re

source = os.environ["TETRACAST_SOURCE_DIR"]
with open(os.path.join(source, "README.md")) as f:
    blocks = re.findall(r"```python\n(.*?)```", f.read(), re.S)
examples = [b for b in blocks if "paraview.simple" in b]
assert len(examples) == 1, "the README should hold one ParaView example"
code = examples[0].replace('".../TetraCast.so"', repr(os.environ["TETRACAST_PLUGIN"]))
code = code.replace('"Testing/Data/', repr(os.path.join(source, "Testing", "Data")) + ' + "/')
namespace = {}
exec(compile(code, "README.md (ParaView example)", "exec"), namespace)
reduced = namespace["reduced"]
reduced.UpdatePipeline()
cells = reduced.GetDataInformation().GetNumberOfCells()
print("README ParaView example: %d tetrahedra" % cells)
assert 0.9 * 200000 <= cells <= 1.05 * 200000, cells
print("ok")
