"""TetraCast: implicit adaptive volume ray casting for VTK.

Lürig, Grosso, Ertl, "Implicit Adaptive Volume Ray-Casting": a regular volume becomes an
adaptively refined tetrahedral grid, the least-squares best linear approximation of the data
(:class:`vtkAdaptiveTetrahedralReduction`), which is ray cast from cell face to cell face through
the neighbour table (:class:`vtkTetraRayCastMapper`).

Example::

    import tetracast
    from vtkmodules.vtkIOImage import vtkNrrdReader

    reader = vtkNrrdReader()
    reader.SetFileName("Testing/Data/headsq/quarter.nhdr")
    reduce = tetracast.vtkAdaptiveTetrahedralReduction()
    reduce.SetInputConnection(reader.GetOutputPort())
    reduce.SetTargetNumberOfTetrahedra(200000)
    mapper = tetracast.vtkTetraRayCastMapper()
    mapper.SetInputConnection(reduce.GetOutputPort())

``vtkAdaptiveVolumeMapper`` does both for image data (a drop-in next to vtkSmartVolumeMapper);
:mod:`tetracast.scene` renders without a window and writes PNGs (``scene.write_png``).

The command line is ``python3 -m tetracast --help``.
"""

# The wrapped modules import their VTK dependencies themselves; importing the core here makes
# the error clear when the interpreter cannot see VTK at all.
import vtkmodules.vtkCommonCore  # noqa: F401

from .TetraCastFilters import *  # noqa: F401,F403
from .TetraCastRendering import *  # noqa: F401,F403

from .TetraCastFilters import vtkAdaptiveTetrahedralReduction
from .TetraCastRendering import vtkTetraRayCastMapper, vtkTetraCastImageComparator
from .TetraCastRendering import vtkAdaptiveVolumeMapper

__version__ = "0.1.0"

__all__ = [
    "vtkAdaptiveTetrahedralReduction",
    "vtkTetraRayCastMapper",
    "vtkTetraCastImageComparator",
    "vtkAdaptiveVolumeMapper",
]
