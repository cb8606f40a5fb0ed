"""The report's tiled reference (report.slab_reference): rendering the tetrahedralized volume
slab by slab and compositing the slabs' premultiplied images front to back must give the image
of the whole mesh. Checked on the full-resolution headsq (64x64x93, 1.8 M tetrahedra) from three
cameras, one of them level with the middle of the slab stack (slabs on both sides of the
camera), along the default and a second axis; plus a check that the test can fail: the same
slabs composited in the wrong order are far off."""

import numpy as np
import pytest

from tetracast import data, report, scene

SIZE = (120, 120)
# Premultiplied float RGBA; the mapper renders in float, so slab seams cost rounding only
# (measured: at most 8e-8 at 160x160).
TOLERANCE = 1e-5


@pytest.fixture(scope="module")
def headsq():
    image = data.load("headsq")
    prop = scene.make_property(image.GetScalarRange(), "ct", bounds=image.GetBounds())
    return image, prop


def _whole(image, prop, camera, conventions=("exponential",)):
    """The whole mesh's reference images, one mapper (one preprocessing) for all conventions."""
    grid, _ = report.tetrahedralize(image)
    mapper = report.make_tetracast(grid, "reference", 1.0, conventions[0])
    out = {}
    for c in conventions:
        report.configure_tetracast(mapper, "reference", 1.0, c)
        out[c] = report.render_rgba(mapper, prop, camera, SIZE)[0]
    return out, grid.GetNumberOfCells()


def test_slab_extents_even_offsets_shared_planes():
    axis, ranges = report.slab_extents((64, 64, 93), 8000000, slabs=4)
    assert axis == 2
    assert ranges[0][0] == 0 and ranges[-1][1] == 92
    for (a0, a1), (b0, b1) in zip(ranges, ranges[1:]):
        assert a1 == b0  # one shared voxel plane
    assert all(k0 % 2 == 0 for k0, _ in ranges)
    # By size: 5 * 63 * 63 tetrahedra per layer, at most 200000 per slab -> 10 layers.
    _, ranges = report.slab_extents((64, 64, 93), 200000)
    assert all(5 * 63 * 63 * (k1 - k0) <= 200000 for k0, k1 in ranges)


@pytest.mark.parametrize("view,axis,slabs", [
    (report.VIEWS["headsq"], None, 4),
    ({"azimuth": 30.0, "elevation": 60.0}, None, 3),
    ({"azimuth": 0.0, "elevation": 0.0, "view_up": (0.0, 0.0, 1.0)}, None, 5),
    ({"azimuth": 20.0, "elevation": 35.0}, 0, 3),
])
def test_slab_reference_matches_whole_mesh(headsq, view, axis, slabs):
    image, prop = headsq
    camera = scene.make_camera(image.GetBounds(), **view)
    tiled, info = report.slab_reference(image, prop, camera, SIZE, slabs=slabs, axis=axis,
                                        conventions=("exponential", "linear"))
    assert len(info["slabs"]) >= 2
    assert info["lost_rays"] == 0
    wholes, tets = _whole(image, prop, camera, ("exponential", "linear"))
    assert info["tets"] == tets
    for convention, whole in wholes.items():
        assert whole[..., 3].max() > 0.5  # something opaque is in view
        diff = np.abs(tiled[convention] - whole).max()
        assert diff < TOLERANCE, (convention, diff)
        err = report.image_error(scene.rgba_to_rgb(tiled[convention]),
                                 scene.rgba_to_rgb(whole))
        assert err["rmse255"] < 0.05, err


def test_wrong_order_is_detected(headsq):
    """Compositing back to front instead gives a clearly different image: the check above
    would catch a wrong visibility order."""
    image, prop = headsq
    camera = scene.make_camera(image.GetBounds(), **report.VIEWS["headsq"])
    whole = _whole(image, prop, camera)[0]["exponential"]
    axis, ranges = report.slab_extents(image.GetDimensions(), 8000000, slabs=3)
    right, _ = report.slab_reference(image, prop, camera, SIZE, slabs=3)
    # Render each slab alone (one slab per call) and composite in reverse visibility order.
    parts = []
    for k0, k1 in ranges:
        from vtkmodules.vtkImagingCore import vtkExtractVOI

        ex = vtkExtractVOI()
        ex.SetInputData(image)
        e = list(image.GetExtent())
        e[2 * axis], e[2 * axis + 1] = k0, k1
        ex.SetVOI(*e)
        ex.Update()
        grid, _ = report.tetrahedralize(ex.GetOutput())
        mapper = report.make_tetracast(grid, "reference", 1.0, "exponential")
        parts.append(report.render_rgba(mapper, prop, camera, SIZE)[0])
    forward = parts[0]
    for p in parts[1:]:
        forward = report.over(forward, p)
    backward = parts[-1]
    for p in reversed(parts[:-1]):
        backward = report.over(backward, p)
    d_right = np.abs(right["exponential"] - whole).max()
    d_fwd = np.abs(forward - whole).max()
    d_bwd = np.abs(backward - whole).max()
    assert d_right < TOLERANCE
    # Exactly one of the two orders is the visibility order; the other is far off.
    assert min(d_fwd, d_bwd) < TOLERANCE
    assert max(d_fwd, d_bwd) > 0.05, (d_fwd, d_bwd)
