"""Reading the data sets TetraCast works on: bundled real volumes and meshes, or any file VTK reads.

``load(name_or_path)`` returns a ``vtkImageData`` (volumes) or a ``vtkUnstructuredGrid``
(meshes). Bundled names: ``headsq`` (CT head, 64x64x93), ``ironProt`` (68^3), ``brainsmall``
(MRI, 128x128x84), ``combustion`` (PLOT3D combustion chamber, tetrahedralized), ``fire``
(unstructured CFD of a fire, tetrahedralized). Provenance: ``Testing/Data/README.md``.

System inputs (installed by a Debian package, not bundled): ``colin27``, the Colin27 MRI (see
``SYSTEM``). A missing one raises DataError naming the package to install.
"""

import os

from vtkmodules.vtkCommonDataModel import vtkImageData, vtkUnstructuredGrid

_HERE = os.path.dirname(os.path.abspath(__file__))

BUNDLED = {
    "headsq": "headsq/quarter.nhdr",
    "ironProt": "ironProt.vtk",
    "brainsmall": "brainsmall.den",
    "combustion": "combxyz.bin",
    "fire": "fire_ug.vtu",
}


# Named inputs that come from a Debian package rather than Testing/Data: name -> (path, package,
# description). colin27: MRIcron's "ch2" template, the Colin27 single-subject T1 MRI average
# (27 scans of one subject, Holmes et al., J Comput Assist Tomogr 22(2), 1998), 181x217x181
# voxels of 1 mm in MNI space, unsigned char 0..254, shipped in Debian's mricron-data package
# (upstream MRIcron by Chris Rorden; debian/copyright: BSD-3-clause).
SYSTEM = {
    "colin27": ("/usr/share/mricron/templates/ch2.nii.gz", "mricron-data",
                "Colin27 T1 MRI, 181x217x181, 1 mm"),
}


class DataError(ValueError):
    """A data set that cannot be found or read."""


def data_directory():
    """The folder of the bundled data: $TETRACAST_DATA, else the source tree's Testing/Data."""
    candidates = []
    if os.environ.get("TETRACAST_DATA"):
        candidates.append(os.environ["TETRACAST_DATA"])
    if os.environ.get("TETRACAST_SOURCE_DIR"):
        candidates.append(os.path.join(os.environ["TETRACAST_SOURCE_DIR"], "Testing", "Data"))
    # Build tree: <build>/lib/python3/dist-packages/tetracast -> the source is recorded by CMake
    # in _source_dir.txt; an install has the data under share/tetracast.
    marker = os.path.join(_HERE, "_source_dir.txt")
    if os.path.exists(marker):
        with open(marker) as f:
            candidates.append(os.path.join(f.read().strip(), "Testing", "Data"))
    candidates.append(os.path.join(_HERE, "..", "..", "..", "..", "share", "tetracast", "data"))
    candidates.append(os.path.join(_HERE, "..", "..", "..", "Testing", "Data"))
    for c in candidates:
        if os.path.isfile(os.path.join(c, "README.md")) and os.path.isdir(os.path.join(c, "headsq")):
            return os.path.abspath(c)
    raise DataError("cannot find the bundled data; set TETRACAST_DATA to the Testing/Data folder")


def resolve(name_or_path):
    """Path of a bundled data set name, or the path itself."""
    if name_or_path in BUNDLED:
        return os.path.join(data_directory(), BUNDLED[name_or_path])
    if name_or_path in SYSTEM:
        return SYSTEM[name_or_path][0]
    return name_or_path


def _read_with(reader, path):
    reader.SetFileName(path)
    reader.Update()
    return reader.GetOutput()


def _first_block(mb):
    from vtkmodules.vtkCommonDataModel import vtkDataSet

    it = mb.NewIterator()
    it.InitTraversal()
    while not it.IsDoneWithTraversal():
        obj = it.GetCurrentDataObject()
        if isinstance(obj, vtkDataSet):
            return obj
        it.GoToNextItem()
    return None


def _tetrahedralize(ds):
    from vtkmodules.vtkFiltersGeneral import vtkDataSetTriangleFilter

    tri = vtkDataSetTriangleFilter()
    tri.SetInputData(ds)
    tri.TetrahedraOnlyOn()
    tri.Update()
    grid = vtkUnstructuredGrid()
    grid.ShallowCopy(tri.GetOutput())
    return grid


def load(name_or_path, tetrahedralize=True):
    """Read a volume or mesh. Meshes with non-tetrahedral cells are tetrahedralized.

    Raises DataError with a clear message for a missing or unreadable file.
    """
    path = resolve(name_or_path)
    if name_or_path in SYSTEM and not os.path.exists(path):
        raise DataError("the %s input (%s) is not installed: %s is missing; install the Debian "
                        "package %s (apt-get install %s)"
                        % (name_or_path, SYSTEM[name_or_path][2], path, SYSTEM[name_or_path][1],
                           SYSTEM[name_or_path][1]))
    if not os.path.exists(path):
        raise DataError("no such data set or file: %r" % name_or_path)
    lower = path.lower()
    out = None
    if lower.endswith(".nhdr") or lower.endswith(".nrrd"):
        from vtkmodules.vtkIOImage import vtkNrrdReader

        out = _read_with(vtkNrrdReader(), path)
    elif lower.endswith(".den"):
        from vtkmodules.vtkIOImage import vtkImageReader2

        r = vtkImageReader2()
        r.SetFileName(path)
        r.SetHeaderSize(62)
        r.SetDataScalarTypeToUnsignedChar()
        r.SetDataExtent(0, 127, 0, 127, 0, 83)
        r.SetDataByteOrderToLittleEndian()
        r.SetFileDimensionality(3)
        r.Update()
        out = r.GetOutput()
    elif lower.endswith(".vtk"):
        from vtkmodules.vtkIOLegacy import vtkDataSetReader

        out = _read_with(vtkDataSetReader(), path)
    elif lower.endswith(".vti"):
        from vtkmodules.vtkIOXML import vtkXMLImageDataReader

        out = _read_with(vtkXMLImageDataReader(), path)
    elif lower.endswith(".vtu"):
        from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

        out = _read_with(vtkXMLUnstructuredGridReader(), path)
    elif lower.endswith(".mha") or lower.endswith(".mhd"):
        from vtkmodules.vtkIOImage import vtkMetaImageReader

        out = _read_with(vtkMetaImageReader(), path)
    elif lower.endswith(".nii") or lower.endswith(".nii.gz"):
        from vtkmodules.vtkIOImage import vtkNIFTIImageReader

        out = _read_with(vtkNIFTIImageReader(), path)
    elif lower.endswith("xyz.bin"):
        from vtkmodules.vtkIOParallel import vtkMultiBlockPLOT3DReader

        r = vtkMultiBlockPLOT3DReader()
        r.SetXYZFileName(path)
        r.SetQFileName(path.replace("xyz.bin", "q.bin"))
        r.SetScalarFunctionNumber(100)  # density
        r.SetVectorFunctionNumber(202)
        r.Update()
        out = _first_block(r.GetOutput())
    else:
        raise DataError("unknown file type: %r (.nhdr .nrrd .den .vtk .vti .vtu .mha .nii "
                        "PLOT3D *xyz.bin)" % path)
    if out is None or out.GetNumberOfPoints() == 0:
        raise DataError("could not read any data from %r" % path)
    if isinstance(out, vtkImageData):
        result = vtkImageData()
        result.ShallowCopy(out)
        return result
    if tetrahedralize:
        return _tetrahedralize(out)
    return out
