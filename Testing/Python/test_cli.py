"""The command line: `python3 -m tetracast` lists its commands, runs them on bundled data, and
answers bad arguments with a clear one-line error (exit status 2), never a traceback."""

import os
import re
import subprocess
import sys

import pytest

COMMANDS = ["demo", "reduce", "render", "compare", "info", "report"]


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "tetracast", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=600)


def test_help_lists_every_command():
    out = run("--help")
    assert out.returncode == 0
    for command in COMMANDS:
        assert command in out.stdout


def test_no_command_prints_help_and_fails():
    out = run()
    assert out.returncode == 2
    assert "usage" in out.stdout


@pytest.mark.parametrize("args,message", [
    (["reduce", "no-such-file.vti", "out.vtu"], "no such data set"),
    (["reduce", "headsq", "out.vtu", "--tets", "-5"], "must be positive"),
    (["reduce", "headsq", "out.vtu", "--error", "2"], "must be in [0, 1]"),
    (["render", "headsq", "out.png", "--mode", "volume"], "invalid choice"),
    (["render", "headsq", "out.png", "--size", "0", "10"], "must be positive"),
    (["compare", "missing-a.png", "missing-b.png"], "no such image"),
    (["reduce", "combustion", "out.vtu"], "needs a volume"),
    (["demo", "--ert", "x"], "not a number"),
    (["reduce", "headsq", "out.vtu", "--flips", "-1"], "must be in 0..100"),
    (["reduce", "headsq", "out.vtu", "--sweeps", "x"], "not an integer"),
    (["reduce", "headsq", "out.vtu", "--coarsening", "1.5"], "must be in [0, 1]"),
    (["reduce", "headsq", "out.vtu", "--quality", "0"], "must be in [0.01, 1]"),
    (["reduce", "headsq", "out.vtu", "--quality", "1.5"], "must be in [0.01, 1]"),
    (["reduce", "headsq", "out.vtu", "--voxel-stride", "3"], "invalid choice"),
    (["render", "headsq", "out.png", "--refine", "-0.1"], "must be"),
    (["bogus"], "invalid choice"),
])
def test_bad_arguments_give_a_clear_error(args, message, tmp_path):
    out = run(*args, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    assert message in out.stderr
    assert "Traceback" not in out.stderr


def test_report_without_a_display_fails_at_once_with_a_clear_error(tmp_path):
    """VTK's X render window without DISPLAY only logs "bad X server connection" and the first
    render ends the process: the report checks before its minutes of reference renders, and
    scene.render_window() raises scene.WindowError."""
    from tetracast import scene

    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    out = subprocess.run([sys.executable, "-m", "tetracast", "report", "--quick", "--output",
                          str(tmp_path / "rep")], capture_output=True, text=True, env=env,
                         timeout=120)
    if out.returncode == 0:
        pytest.skip("this VTK opens render windows without an X display")
    assert out.returncode == 2, out.stderr
    assert "DISPLAY is not set" in out.stderr and "xvfb-run" in out.stderr
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "rep" / "results.csv").exists()
    code = ("import os; os.environ.pop('DISPLAY', None)\n"
            "from tetracast import scene\n"
            "try:\n    scene._shared_window((8, 8))\nexcept scene.WindowError as e:\n"
            "    print('WindowError', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and "WindowError" in out.stdout, out.stdout + out.stderr
    if os.environ.get("DISPLAY"):
        assert scene.window_problem() is None


def test_demo_writes_an_image_and_prints_a_summary(tmp_path):
    out = run("demo", "--tets", "8000", "--size", "96", "96", "--output", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert os.path.getsize(tmp_path / "demo.png") > 1000
    assert os.path.getsize(tmp_path / "demo-reduced.vtu") > 1000
    assert "tetrahedra" in out.stdout and "lost 0" in out.stdout


def test_reduce_render_compare_round_trip(tmp_path):
    vtu = str(tmp_path / "head.vtu")
    out = run("reduce", "headsq", vtu, "--tets", "5000")
    assert out.returncode == 0, out.stderr
    assert "tetrahedra" in out.stdout
    a, b = str(tmp_path / "a.png"), str(tmp_path / "b.png")
    for png, mode in ((a, "composite"), (b, "mip")):
        out = run("render", vtu, png, "--size", "64", "64", "--mode", mode)
        assert out.returncode == 0, out.stderr
    out = run("compare", a, a)
    assert out.returncode == 0 and "RMSE 0.000000" in out.stdout
    # Adaptive image refinement: fewer rays, nearly the same picture.
    c = str(tmp_path / "c.png")
    out = run("render", vtu, c, "--size", "64", "64", "--refine", "0.016")
    assert out.returncode == 0, out.stderr
    rays, interpolated = map(int, re.search(r"(\d+) rays, (\d+) pixels interpolated",
                                            out.stdout).groups())
    assert rays + interpolated == 64 * 64 and interpolated > 0
    out = run("compare", a, c)
    assert out.returncode == 0
    assert float(re.search(r"RMSE ([0-9.]+)", out.stdout).group(1)) < 2.0 / 255, out.stdout
    out = run("compare", a, b, "--diff", str(tmp_path / "d.png"))
    assert out.returncode == 0 and os.path.exists(tmp_path / "d.png")
    out = run("info", vtu)
    assert out.returncode == 0 and "tetrahedral mesh" in out.stdout
    assert "reduced from headsq, range (0.0, 3926.0)" in out.stdout, out.stdout


def test_reduced_mesh_renders_like_its_volume(tmp_path):
    """A mesh written by `reduce` keeps its volume's name and range (field data), so `render`
    uses the same transfer function range, preset and view as rendering the volume directly
    (the L2 fit overshoots the data range; the CT head's view is upright only by name)."""
    vtu = str(tmp_path / "head.vtu")
    assert run("reduce", "headsq", vtu, "--tets", "5000").returncode == 0
    a, b = str(tmp_path / "mesh.png"), str(tmp_path / "volume.png")
    out = run("render", vtu, a, "--size", "64", "64")
    assert out.returncode == 0, out.stderr
    out = run("render", "headsq", b, "--size", "64", "64", "--tets", "5000")
    assert out.returncode == 0, out.stderr
    out = run("compare", a, b)
    assert out.returncode == 0
    assert float(re.search(r"RMSE ([0-9.]+)", out.stdout).group(1)) < 1e-6, out.stdout


@pytest.mark.parametrize("extra", [
    # --coarsening 0 turns the edge collapses off (measured 0.0231 against 0.0262)
    ["--coarsening", "0"],
    # --quality 0.5 keeps rounder cells than the default 0.1 (measured 0.0231 against 0.0265)
    ["--quality", "0.5"],
])
def test_reduce_option_against_the_defaults(extra, tmp_path):
    """Each of these options gives the same count as the defaults at 20,000 tetrahedra, and a
    larger error."""
    import re

    errors = []
    for args in ([], extra):
        out = run("reduce", "headsq", str(tmp_path / "h.vtu"), "--tets", "20000", *args)
        assert out.returncode == 0, out.stderr
        m = re.search(r"(\d+) tetrahedra, .*relative RMS error ([0-9.]+)", out.stdout)
        assert m, out.stdout
        errors.append((int(m.group(1)), float(m.group(2))))
    assert abs(errors[0][0] - errors[1][0]) <= 20000 // 50, errors
    assert errors[0][1] < 0.95 * errors[1][1], errors


def test_reduce_error_target_searches_for_the_count(tmp_path):
    """--error alone searches for a count that meets the target (measured on the CT head at
    0.02: 31,601 cells at 0.0187); --no-error-search refines to the target and optimises that
    mesh, ending far below the target with several times the cells (145,923 at 0.0079)."""
    import re

    found = []
    for extra in ([], ["--no-error-search"]):
        out = run("reduce", "headsq", str(tmp_path / "h.vtu"), "--error", "0.02", *extra)
        assert out.returncode == 0, out.stderr
        m = re.search(r"(\d+) tetrahedra, .*relative RMS error ([0-9.]+)", out.stdout)
        assert m, out.stdout
        found.append((int(m.group(1)), float(m.group(2)), "error target search" in out.stdout))
    (n_on, e_on, said_on), (n_off, e_off, said_off) = found
    assert e_on <= 0.02 and e_off <= 0.02, found
    assert n_on < 0.4 * n_off and e_on > e_off, found
    assert said_on and not said_off, found


def test_reduce_flips_and_sweeps_options(tmp_path):
    """--flips 0 --sweeps 0 turns off the two optimisations of the final mesh: about the same
    cell count (the relocation keeps it, the flips change it by their 2-3 and 3-2 flips, never
    past the larger of the target and the refinement's count), larger error than the defaults."""
    import re

    errors = []
    for extra in ([], ["--flips", "0", "--sweeps", "0"]):
        out = run("reduce", "headsq", str(tmp_path / "h.vtu"), "--tets", "5000", *extra)
        assert out.returncode == 0, out.stderr
        m = re.search(r"(\d+) tetrahedra, .*relative RMS error ([0-9.]+)", out.stdout)
        assert m, out.stdout
        errors.append((int(m.group(1)), float(m.group(2))))
    assert abs(errors[0][0] - errors[1][0]) <= errors[1][0] // 100, errors
    assert errors[0][0] <= max(5000, errors[1][0]), errors
    assert errors[0][1] < 0.95 * errors[1][1], errors


def test_render_and_info_of_a_mesh_with_cell_scalars(tmp_path):
    """A .vtu whose only scalars are cell data (a CFD/FE export) renders them constant per cell;
    `info` says they are cell scalars; iso-surfaces ask for point scalars."""
    from vtkmodules.vtkFiltersCore import vtkPointDataToCellData
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader, vtkXMLUnstructuredGridWriter

    vtu = str(tmp_path / "head.vtu")
    assert run("reduce", "headsq", vtu, "--tets", "5000").returncode == 0
    reader = vtkXMLUnstructuredGridReader()
    reader.SetFileName(vtu)
    p2c = vtkPointDataToCellData()
    p2c.SetInputConnection(reader.GetOutputPort())
    p2c.PassPointDataOff()
    cells = str(tmp_path / "cells.vtu")
    writer = vtkXMLUnstructuredGridWriter()
    writer.SetInputConnection(p2c.GetOutputPort())
    writer.SetFileName(cells)
    assert writer.Write() == 1
    out = run("info", cells)
    assert out.returncode == 0 and "cell scalars" in out.stdout, out.stdout
    a, b = str(tmp_path / "points.png"), str(tmp_path / "cells.png")
    assert run("render", vtu, a, "--size", "64", "64").returncode == 0
    out = run("render", cells, b, "--size", "64", "64")
    assert out.returncode == 0, out.stderr
    out = run("compare", a, b)
    rmse = float(re.search(r"RMSE ([0-9.]+)", out.stdout).group(1))
    assert 0.0 < rmse < 20.0 / 255, out.stdout  # close to the point-data picture, not equal
    out = run("render", cells, b, "--size", "32", "32", "--mode", "iso")
    assert out.returncode != 0 and "point scalars" in (out.stderr + out.stdout)


def test_corrupt_image_header_gives_an_error_not_a_crash(tmp_path):
    """A PNG whose header declares 200000 x 200000 pixels (a corrupt or hostile baseline) is
    refused with a message by the comparator, in process and through `compare`, instead of
    ending the process on a failed allocation."""
    import struct
    import zlib

    def chunk(kind, data):
        return (struct.pack(">I", len(data)) + kind + data +
                struct.pack(">I", zlib.crc32(kind + data) & 0xffffffff))

    huge = tmp_path / "huge.png"
    huge.write_bytes(b"\x89PNG\r\n\x1a\n" +
                     chunk(b"IHDR", struct.pack(">IIBBBBB", 200000, 200000, 8, 6, 0, 0, 0)) +
                     chunk(b"IDAT", zlib.compress(b"\0" * 100)) + chunk(b"IEND", b""))
    code = ("import tetracast\n"
            "from vtkmodules.vtkCommonDataModel import vtkImageData\n"
            "im = vtkImageData()\n"
            "assert not tetracast.vtkTetraCastImageComparator.ReadImage(%r, im)\n"
            "assert im.GetNumberOfPoints() == 0\n"
            "print('refused')\n" % str(huge))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and "refused" in out.stdout, out.stderr
    assert "declares 200000 x 200000 pixels" in out.stderr
    small = tmp_path / "small.png"
    assert run("render", "headsq", str(small), "--size", "32", "32", "--tets",
               "3000").returncode == 0
    out = run("compare", str(small), str(huge))
    assert out.returncode != 0 and out.returncode != -6, out.stderr
    assert "declares 200000 x 200000 pixels" in out.stderr


def test_render_with_gradient_opacity(tmp_path):
    """--gradient-opacity fades the flat parts of the volume: fewer opaque pixels, same image
    without it."""
    plain, faded = str(tmp_path / "plain.png"), str(tmp_path / "faded.png")
    for path, extra in ((plain, []), (faded, ["--gradient-opacity", "0.5"])):
        out = run("render", "headsq", path, "--tets", "20000", "--size", "64", "64", *extra)
        assert out.returncode == 0, out.stderr
    out = run("compare", plain, faded)
    rmse255 = float(re.search(r"\(([0-9.]+)/255\)", out.stdout).group(1))
    assert rmse255 > 2.0, out.stdout  # measured 19/255
    assert run("render", "headsq", faded, "--gradient-opacity", "2").returncode != 0
