"""Writes the reduced CT heads the CT head's regression images render (headsq_reduced_*.vtu).

The images test the ray caster; rendering a mesh stored here instead of one reduced afresh keeps
them independent of the reduction (any change of it moves the facets of an iso-surface and the
image by several 8-bit levels). Run from the source folder with the VTK build's environment:

    . scripts/env.sh && /usr/bin/python3 Testing/Data/make_reduced_headsq.py

Each mesh is vtkAdaptiveTetrahedralReduction's output for the bundled CT head (Testing/Data/
headsq) with the default settings and the target in its name, point scalars only, points as
the filter outputs them, zlib-compressed binary.
"""
import os
import sys

import tetracast
from tetracast import data
from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridWriter

HERE = os.path.dirname(os.path.abspath(__file__))


def write(target):
    red = tetracast.vtkAdaptiveTetrahedralReduction()
    red.SetInputData(data.load("headsq"))
    red.SetTargetNumberOfTetrahedra(target)
    red.Update()
    grid = red.GetOutput()
    grid.GetCellData().Initialize()
    path = os.path.join(HERE, "headsq_reduced_%dk.vtu" % (target // 1000))
    w = vtkXMLUnstructuredGridWriter()
    w.SetInputData(grid)
    w.SetFileName(path)
    w.SetDataModeToAppended()
    w.EncodeAppendedDataOff()
    w.SetCompressorTypeToZLib()
    w.SetHeaderTypeToUInt64()
    if not w.Write():
        sys.exit("could not write " + path)
    print("%s: %d tetrahedra, %d points, %d bytes" % (path, grid.GetNumberOfCells(),
                                                      grid.GetNumberOfPoints(),
                                                      os.path.getsize(path)))


if __name__ == "__main__":
    for t in (30000, 60000):
        write(t)
