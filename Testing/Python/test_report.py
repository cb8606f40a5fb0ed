"""The benchmark report's quick mode (``python3 -m tetracast report --quick``): it runs end to
end and writes a report whose structure and numbers are sane. Needs an X server for VTK's window
mappers (ctest runs it under xvfb-run). No assertion on times beyond "positive": the machine is
shared and noisy."""

import csv
import json
import math
import os
import subprocess
import sys

import tetracast


def _run_quick_report(out):
    env = dict(os.environ)
    pkg_parent = os.path.dirname(os.path.dirname(os.path.abspath(tetracast.__file__)))
    env["PYTHONPATH"] = pkg_parent + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-m", "tetracast", "report", "--quick", "--output",
                           str(out)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          universal_newlines=True, timeout=900, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_quick_report_structure_and_sanity(tmp_path):
    out = tmp_path / "report"
    proc = _run_quick_report(out)
    assert "[report" in proc.stderr  # progress lines

    for name in ("results.json", "results.csv", "table1.csv", "ratios.csv", "error_vs_time.png",
                 "time_vs_tets.png", "approximation.png", "scaling.png", "plate.png"):
        path = out / name
        assert path.is_file() and path.stat().st_size > 0, name
    with open(out / "results.json") as f:
        res = json.load(f)
    for key in ("meta", "reference", "table1", "runs", "ratios", "scaling",
                "early_termination_factor"):
        assert key in res, key
    with open(out / "results.csv") as f:
        assert len(list(csv.DictReader(f))) == len(res["runs"])

    # The reference has zero error against itself.
    assert res["reference"]["self_error"]["rmse"] == 0.0
    assert res["reference"]["self_error"]["ssim"] == 1.0
    ref_rows = [r for r in res["runs"] if r["method"] == "reference"]
    assert len(ref_rows) == 1 and ref_rows[0]["rmse"] == 0.0

    methods = {r["method"] for r in res["runs"]}
    for m in ("tetracast adaptive", "tetracast adaptive (linear)", "tetracast full mesh",
              "fixed-point", "fixed-point fine", "uniform + tetracast", "bunyk",
              "projected tetrahedra"):
        assert m in methods, m

    for r in res["runs"]:
        assert r["render_s"] > 0.0, r
        assert 0.0 <= r["rmse"] <= 1.0 and math.isfinite(r["rmse"]), r
        assert -1.0 <= r["ssim"] <= 1.0, r
        if r["method"].startswith("tetracast"):
            assert r["lost_rays"] == 0, r

    # Table 1: one row per level, tetrahedra growing, error falling from the coarsest to the
    # finest level (first against last, so small noise between neighbours is allowed).
    levels = [r for r in res["table1"] if r["method"] == "tetracast adaptive"]
    assert len(levels) == len(res["meta"]["config"]["levels"]) >= 2
    cells = [r["cells"] for r in levels]
    assert cells == sorted(cells)
    assert levels[-1]["rmse255"] < levels[0]["rmse255"]
    assert levels[-1]["approximation_rmse255"] < levels[0]["approximation_rmse255"]
    assert levels[-1]["l2_relative_rms"] < levels[0]["l2_relative_rms"]
    for r in levels:
        assert r["reduction_s"] > 0.0 and r["render_s"] > 0.0 and r["vertices"] > 0
    assert any(r["method"] == "fixed-point 2 samples/voxel" for r in res["table1"])

    # Integration error (against the same mesh's reference) is the small part for the default
    # options; early termination at 0.8 adds error by design.
    for r in res["runs"]:
        if r["method"] == "tetracast adaptive" and r["variant"] == "stiff/1":
            assert r["rmse255_vs_mesh_reference"] < r["approximation_rmse255"] + 1.0

    # Ratios exist for every baseline render and say where TetraCast stands.
    baselines = [r for r in res["runs"] if r["method"] not in
                 ("reference", "tetracast adaptive", "tetracast adaptive (linear)")]
    assert len(res["ratios"]) == len(baselines)
    for q in res["ratios"]:
        assert q["verdict"]
        if q["frame_ratio"] is not None:
            assert q["frame_ratio"] > 0.0 and q["tetracast_rmse255"] <= q["baseline_rmse255"]
        if q.get("same_mesh_ratio"):
            assert q["same_mesh_rmse255"] <= q["baseline_rmse255"] and q["same_mesh_ratio"] > 0
    # Issue 3's comparison, voxel RMS level by level: the adaptive mesh is the better one on
    # the CT head at every level of the quick report.
    ap = res["approximation"]
    assert len(ap) == len(res["meta"]["config"]["levels"])
    for a in ap:
        assert 0.0 < a["adaptive_relative_rms"] < a["uniform_relative_rms"] <= 1.0, a
        assert abs(a["uniform_tets"] - a["adaptive_tets"]) <= 0.2 * a["adaptive_tets"], a
        assert a["ratio"] < 1.0, a
    # Both meshing strategies at every level, near the target; the summary follows the rows.
    ms = res["meshing_strategies"]
    assert ms["default"] == "bisection" and ms["other"] == "tetgen delaunay", ms
    assert [lv["target"] for lv in ms["levels"]] == sorted(res["meta"]["config"]["levels"])
    for lv in ms["levels"]:
        for side in ("default", "other"):
            assert 0.9 * lv["target"] <= lv[side + "_tets"] <= 1.02 * lv["target"], lv
            assert 0.0 < lv[side + "_relative_rms"] <= lv[side + "_relative_max"], lv
            assert lv[side + "_s"] > 0.0 and 0.0 < lv[side + "_uniform_ratio"] < 1.0, lv
        assert lv["lower_rms"] == (lv["default"] if lv["default_relative_rms"]
                                   <= lv["other_relative_rms"] else lv["other"]), lv
    assert ms["default_lower_rms_levels"] == sum(lv["lower_rms"] == "bisection"
                                                 for lv in ms["levels"])
    assert (out / "strategies.csv").is_file()
    # The bisection mesh of the table-1 level is the one compared here.
    t1 = {r["cells"]: r for r in levels}
    assert all(lv["default_tets"] in t1 for lv in ms["levels"]), (t1, ms)
    # Omitting empty cells at the same count target: the kept mesh has about the target's
    # cells, covers every voxel the transfer function shows and approximates them better.
    om = res["omit_empty_cells"]
    assert [r["mesh"] for r in om] == ["whole box", "kept region (OmitEmptyCells)"]
    whole, kept = om
    assert 0.85 * kept["target"] <= kept["tets"] <= 1.02 * kept["target"], kept
    assert kept["uncovered_in_range_voxels"] == 0 and kept["lost_rays"] == 0, kept
    assert 0.0 < kept["in_range_relative_rms"] < whole["in_range_relative_rms"], om
    # The comparison (same mesh, lower error) exists for VTK's unstructured mappers,
    # and the paper's settings (trapezoid, early termination 0.8) are among the options.
    assert any(q.get("same_mesh_ratio") for q in res["ratios"] if q["baseline"] == "bunyk")
    assert any(r["method"] == "tetracast adaptive (linear)" and r["variant"] == "trapezoid/0.8"
               for r in res["runs"])

    s = res["scaling"]
    assert all(r["tetracast_s"] > 0.0 for r in s["image_size"]["rows"])
    assert [r["threads"] for r in s["threads"]["in_process"]] == [1, 2]
    assert [r["smp_estimated_threads"] for r in s["threads"]["subprocess"]] == [1, 2]
    assert all(r["seconds"] > 0.0 and r["tets"] > 0 for r in s["reduction"]["rows"])
    # The largest volume in several workers, its seconds their median; the others once.
    rows = s["reduction"]["rows"]
    big = max(rows, key=lambda r: r["n"])
    assert len(big["seconds_runs"]) == 2, big
    assert big["seconds"] == sorted(big["seconds_runs"])[0]
    assert all(len(r["seconds_runs"]) == 1 for r in rows if r is not big)
    assert s["reduction"]["exponent"] is not None
    # The largest size again on the report's real data, defaults, with every voxel and without
    # coarsening, each in volume_repeats workers: all reach the target, the defaults (with the
    # collapses) with a smaller error than without them.
    real = {r["variant"]: r for r in s["reduction_real"]}
    assert set(real) == {"defaults", "OptimizationVoxelStride 1", "CoarseningFraction 0"}, real
    for r in real.values():
        assert r["n"] == big["n"] and len(r["seconds_runs"]) == 2, r
        assert 0.9 * r["target"] <= r["tets"] <= 1.01 * r["target"], r
        assert r["seconds"] == sorted(r["seconds_runs"])[0] and r["peak_rss_mb"] > 0.0, r
    assert 0.0 < real["defaults"]["relative_rms_error"] \
        < real["CoarseningFraction 0"]["relative_rms_error"], real

    # Blend modes on one mesh (issue 5): every mode timed, gradients cost memory only where
    # used (shaded composite, smooth iso-surfaces).
    bm = {r["mode"]: r for r in res["blend_modes"]}
    assert set(bm) >= {"composite", "composite shaded", "maximum intensity",
                       "iso-surfaces, smooth gradients", "iso-surfaces, flat gradients"}
    assert all(r["render_s"] > 0.0 and r["lost_rays"] == 0 for r in bm.values())
    assert bm["composite shaded"]["memory_mb"] > bm["composite"]["memory_mb"]
    assert bm["iso-surfaces, smooth gradients"]["memory_mb"] > bm["composite"]["memory_mb"]
    # Cell scalars (the values averaged per cell): close to the point-scalar picture, not equal.
    assert 0.0 < bm["composite, cell scalars"]["rmse255_vs_point_composite"] < 20.0

    # Empty-space skipping on the adaptive and the full mesh: same image (rounding), fewer
    # cell steps, nothing lost.
    sk = res["empty_space_skipping"]
    assert {r["mesh"] for r in sk} == {"adaptive", "full mesh"}
    for on in (r for r in sk if r["skip"]):
        off = [r for r in sk if not r["skip"] and r["mesh"] == on["mesh"]
               and r["variant"] == on["variant"]][0]
        assert on["max_difference"] <= 1e-5, on
        assert on["cell_steps"] < off["cell_steps"] and on["lost_rays"] == 0, on
        assert on["visible_tets"] < off["visible_tets"] == off["tets"], on

    # The stability suite's summary (issue 7) comes from the build tree's TestStability.
    st = res["stability"]
    assert st and st["cases"]
    assert all(c["pass"] for c in st["cases"])


def test_uniform_voxel_error_matches_vtk_interpolation():
    """The report's numpy evaluation of the 5-tetrahedra split equals what VTK interpolates on
    vtkDataSetTriangleFilter's output (vtkProbeFilter at every voxel), on odd and even grid
    sizes, so its uniform voxel errors are those of the VTK pipeline."""
    import numpy as np
    from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
    from vtkmodules.vtkCommonDataModel import vtkImageData
    from vtkmodules.vtkFiltersCore import vtkProbeFilter

    from tetracast import report

    rng = np.random.default_rng(3)
    fine = vtkImageData()
    d = (23, 17, 12)
    fine.SetDimensions(*d)
    fine.SetSpacing(0.7, 1.1, 1.9)
    fine.SetOrigin(-3.0, 2.0, 0.5)
    vals = rng.normal(size=d[0] * d[1] * d[2])
    arr = numpy_to_vtk(vals, deep=True)
    arr.SetName("v")
    fine.GetPointData().SetScalars(arr)
    for dims in ((6, 5, 4), (7, 4, 3), (23, 17, 12)):
        coarse = report.resample(fine, dims)
        grid, _ = report.tetrahedralize(coarse)
        probe = vtkProbeFilter()
        probe.SetInputData(fine)
        probe.SetSourceData(grid)
        probe.Update()
        out = probe.GetOutput().GetPointData()
        want = vtk_to_numpy(out.GetScalars()).reshape(d[::-1])
        # the probe finds no cell for some points on the boundary faces (its tolerance)
        valid = vtk_to_numpy(out.GetArray("vtkValidPointMask")).reshape(d[::-1]) == 1
        assert valid.sum() > 0.8 * valid.size, dims
        c = vtk_to_numpy(coarse.GetPointData().GetScalars()).astype(float).reshape(dims[::-1])
        got = report.five_tet_voxel_values(c, d)
        # VTK's cell interpolation goes through parametric coordinates: equal to ~1e-6
        assert np.abs(got - want)[valid].max() < 1e-5, dims
        rms, mx = report.uniform_voxel_error(fine, coarse)
        err = got - vals.reshape(d[::-1])
        span = vals.max() - vals.min()
        assert abs(rms - np.sqrt(np.mean(err * err)) / span) < 1e-12
        assert abs(mx - np.abs(err).max() / span) < 1e-12
        assert dims != d or rms < 1e-6  # same grid: the function interpolates the data
