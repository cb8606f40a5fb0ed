"""Plots and the image plate of the benchmark report (see tetracast.report).

Every function takes the report's result dictionary (as written to results.json) and a PNG path.
"""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import NullFormatter  # noqa: E402
import numpy as np  # noqa: E402

# One style per method family, so the two plots and the plate read alike.
STYLES = {
    "tetracast adaptive": dict(color="C0", marker="o"),
    "tetracast adaptive (linear)": dict(color="C0", marker="o"),
    "tetracast full mesh": dict(color="C9", marker="D"),
    "uniform + tetracast": dict(color="C2", marker="s"),
    "fixed-point": dict(color="C3", marker="^"),
    "fixed-point fine": dict(color="C3", marker="v"),
    "bunyk": dict(color="C1", marker="P"),
    "projected tetrahedra": dict(color="C4", marker="X"),
}


def _rows(result, method, variant=None):
    return [r for r in result["runs"] if r["method"] == method
            and (variant is None or r["variant"] == variant)]


def _floor(v):
    """Errors are drawn on a log axis; zero (identical images) sits at a visible floor."""
    return max(v, 0.01)


def error_vs_time(result, path):
    """RMSE against frame time for every method: exponential convention on the left, VTK's
    linear convention (Bunyk, projected tetrahedra) on the right."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 6.4))
    ax = axes[0]
    variants = sorted({r["variant"] for r in _rows(result, "tetracast adaptive")})
    for k, v in enumerate(variants):
        rs = sorted(_rows(result, "tetracast adaptive", v), key=lambda r: r["tets"])
        ax.plot([r["render_s"] for r in rs], [_floor(r["rmse255"]) for r in rs],
                marker="o", ls="-" if v.startswith("stiff") else "--",
                color=plt.cm.Blues(0.45 + 0.1 * k), label="TetraCast adaptive " + v)
    for method in ("uniform + tetracast", "fixed-point", "fixed-point fine",
                   "tetracast full mesh"):
        rs = sorted(_rows(result, method), key=lambda r: r["render_s"])
        if rs:
            ax.plot([r["render_s"] for r in rs], [_floor(r["rmse255"]) for r in rs],
                    ls="-" if method != "tetracast full mesh" else "none", label=method,
                    **STYLES[method])
    ax.set_title("exponential opacity (vtkVolumeProperty / image ray casters)")
    ax = axes[1]
    for method in ("tetracast adaptive (linear)", "bunyk", "projected tetrahedra"):
        for k, v in enumerate(sorted({r["variant"] for r in _rows(result, method)})):
            rs = sorted(_rows(result, method, v), key=lambda r: r["tets"])
            style = dict(STYLES[method])
            if method == "tetracast adaptive (linear)":
                # One shade per option; adaptive image refinement in greens.
                style["color"] = (plt.cm.Greens if "+refine" in v else plt.cm.Blues)(
                    0.5 + 0.08 * k)
                style["marker"] = "s" if "+refine" in v else style.get("marker", "o")
            ax.plot([r["render_s"] for r in rs], [_floor(r["rmse255"]) for r in rs],
                    ls="-" if "trapezoid" not in v else "--",
                    label=method + ("" if v == "vtk" else " " + v), **style)
    ax.set_title("linear opacity (VTK's unstructured mappers), same meshes")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("frame time [s] (render only)")
        ax.set_ylabel("RMSE against the converged reference [1/255]")
        ax.grid(True, which="both", alpha=0.3)
        # Below the axes: inside, the legend hid points (the fixed-point fine one on colin27).
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2)
    m = result["meta"]
    fig.suptitle("Error against run time: %s %s, %dx%d images, %s" % (
        m["dataset"], "x".join(str(d) for d in m["dimensions"]), m["image_size"][0],
        m["image_size"][1], m["date"]), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def time_vs_tets(result, path):
    """The paper's Figure 5 generalised: frame time against tetrahedra, full-resolution image
    ray casting as horizontal lines."""
    fig, ax = plt.subplots(figsize=(7, 5))
    for v, ls in (("stiff/0.99", "-"), ("stiff/1", "-."), ("stiff/0.8", ":"),
                  ("trapezoid/0.99", "--")):
        rs = sorted(_rows(result, "tetracast adaptive", v), key=lambda r: r["tets"])
        ax.plot([r["tets"] for r in rs], [r["render_s"] for r in rs], ls=ls,
                label="TetraCast adaptive " + v, **STYLES["tetracast adaptive"])
    for method in ("uniform + tetracast", "bunyk", "projected tetrahedra"):
        rs = sorted(_rows(result, method), key=lambda r: r["tets"])
        ax.plot([r["tets"] for r in rs], [r["render_s"] for r in rs], label=method,
                **STYLES[method])
    for r in _rows(result, "tetracast full mesh", "stiff/0.99"):
        ax.plot([r["tets"]], [r["render_s"]], ls="none", label="TetraCast full mesh",
                **STYLES["tetracast full mesh"])
    for k, r in enumerate(sorted(_rows(result, "fixed-point"),
                                 key=lambda r: -r["samples_per_voxel"])):
        ax.axhline(r["render_s"], color="C3", ls=":", alpha=1.0 - 0.2 * k,
                   label="fixed point, full volume, %g samples/voxel" % r["samples_per_voxel"])
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("tetrahedra")
    ax.set_ylabel("frame time [s]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("Time against tetrahedra (%s, %dx%d)" % (result["meta"]["dataset"],
                                                          *result["meta"]["image_size"]),
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def approximation(result, path):
    """Issue 3's curves: the voxel error (RMS and maximum, relative to the data range) against
    tetrahedra of the adaptive L2 mesh (each meshing strategy) and of uniform downsampling +
    vtkDataSetTriangleFilter; the RMS ratio adaptive / uniform beside them."""
    ap = sorted(result["approximation"], key=lambda a: a["target"])
    ms = result.get("meshing_strategies")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    ax = axes[0]
    for key, ls, marker_fill in (("rms", "-", "full"), ("max", "--", "none")):
        ax.plot([a["uniform_tets"] for a in ap], [a["uniform_relative_" + key] for a in ap],
                ls=ls, fillstyle=marker_fill, label="uniform + triangle filter, " + key,
                **STYLES["uniform + tetracast"])
        ax.plot([a["adaptive_tets"] for a in ap], [a["adaptive_relative_" + key] for a in ap],
                ls=ls, fillstyle=marker_fill, label="adaptive L2 (default), " + key,
                **STYLES["tetracast adaptive"])
        if ms:
            lv = ms["levels"]
            ax.plot([r["other_tets"] for r in lv], [r["other_relative_" + key] for r in lv],
                    ls=ls, fillstyle=marker_fill, color="C5", marker="d",
                    label="adaptive L2 (%s), %s" % (ms["other"], key))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("tetrahedra")
    ax.set_ylabel("voxel error, relative to the data range")
    ax.set_title("approximation error against tetrahedra", fontsize=10)
    ax.legend(fontsize=7)
    ax = axes[1]
    ax.plot([a["adaptive_tets"] for a in ap], [a["ratio"] for a in ap],
            label="adaptive L2 (default) / uniform", **STYLES["tetracast adaptive"])
    if ms:
        lv = [r for r in ms["levels"] if r["other_uniform_ratio"] is not None]
        ax.plot([r["other_tets"] for r in lv], [r["other_uniform_ratio"] for r in lv],
                color="C5", marker="d", label="adaptive L2 (%s) / uniform" % ms["other"])
    ax.axhline(0.5, color="k", ls=":", label="issue 3's target (0.5)")
    ax.set_xscale("log")
    ax.set_ylim(0.0, 1.0)
    ax.set_xlabel("tetrahedra")
    ax.set_ylabel("RMS ratio at about equal count")
    ax.set_title("RMS error against uniform downsampling", fontsize=10)
    ax.legend(fontsize=7)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(result["meta"]["dataset"], fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def scaling(result, path):
    """Render time against image size and threads; reduction time against volume size."""
    s = result["scaling"]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
    ax = axes[0]
    rows = s["image_size"]["rows"]
    px = [r["pixels"] for r in rows]
    ax.plot(px, [r["tetracast_s"] for r in rows], label="TetraCast, %d tets (exponent %.2f)"
            % (s["image_size"]["tets"], s["image_size"]["tetracast_exponent"] or float("nan")),
            **STYLES["tetracast adaptive"])
    ax.plot(px, [r["fixed_point_2spv_s"] for r in rows], label="fixed point 2 samples/voxel",
            **STYLES["fixed-point"])
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(px)
    ax.set_xticklabels(["%d²" % r["size"] for r in rows])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("pixels")
    ax.set_ylabel("frame time [s]")
    ax.set_title("render time against image size", fontsize=10)
    ax.legend(fontsize=7)
    ax = axes[1]
    t = s["threads"]
    for key, marker in (("in_process", "o"), ("subprocess", "s")):
        rs = t[key]
        ax.plot([r["threads"] for r in rs], [r["render_s"] for r in rs], marker=marker,
                label="%s (speed-up %.2f)" % (key.replace("_", " "),
                                              t.get(key + "_speedup") or float("nan")))
    ax.set_xticks([r["threads"] for r in t["in_process"]])
    ax.set_xlabel("threads (vtkSMPTools, %s)" % t["backend"])
    ax.set_ylabel("frame time [s]")
    ax.set_title("TetraCast render time against threads", fontsize=10)
    ax.legend(fontsize=7)
    ax = axes[2]
    red = s["reduction"]
    vx = np.array([r["voxels"] for r in red["rows"]], dtype=float)
    ts = np.array([r["seconds"] for r in red["rows"]])
    ax.plot(vx, ts, "o-", color="C0", label="reduction to %d tets" % red["target"])
    if red["exponent"] is not None and len(vx) >= 2:
        b = red["exponent"]
        a = np.exp(np.mean(np.log(ts) - b * np.log(vx)))
        ax.plot(vx, a * vx ** b, "k--", label="fit: time ~ voxels^%.2f" % b)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(vx)
    ax.set_xticklabels(["%d³" % r["n"] for r in red["rows"]])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("synthetic smooth volume")
    ax.set_ylabel("reduction time [s]")
    ax.set_title("reduction time against volume size", fontsize=10)
    ax.legend(fontsize=7)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _caption(result, key):
    """The numbers under one image of the plate."""
    def row(method, variant=None, pred=lambda r: True):
        rs = [r for r in _rows(result, method, variant) if pred(r)]
        return rs[0] if rs else None

    if key == "reference":
        ref = result["reference"]
        return "converged reference\n%d tets (full volume%s)\nReference mode, %.2f s" % (
            ref["tets"], ", %d slabs" % len(ref["slabs"]) if ref.get("tiled") else "",
            ref["render_s"])
    if key.startswith("level "):
        target = int(key.split()[1])
        r = row("tetracast adaptive", "stiff/0.99", lambda r: r["target"] == target)
        label = "TetraCast %d tets, %d verts" % (r["tets"], r["vertices"])
    elif key == "fixed-point 2 samples/voxel":
        r = row("fixed-point", None, lambda r: r["samples_per_voxel"] == 2.0)
        label = "fixed point, full volume, 2 samples/voxel"
    elif key == "tetracast full mesh":
        r = row("tetracast full mesh", "stiff/0.99")
        label = "TetraCast full mesh, %d tets" % r["tets"]
    else:
        method = {"uniform": "uniform + tetracast"}.get(key, key)
        rs = sorted(_rows(result, method), key=lambda r: -(r.get("tets") or 0))
        r = rs[0]
        label = "%s, %d tets" % (method, r["tets"])
    if r is None:
        return key
    return "%s\n%.3f s, RMSE %.2f/255, SSIM %.3f%s" % (
        label, r["render_s"], r["rmse255"], r["ssim"],
        " (linear opacity)" if r["convention"] == "linear" else "")


def plate(result, images, path, panel_inches=2.6):
    """The paper's Figure 6: each level's image with its numbers, beside the reference and the
    baselines."""
    keys = ["reference", "fixed-point 2 samples/voxel", "tetracast full mesh"]
    keys += sorted((k for k in images if k.startswith("level ")), key=lambda k: int(k.split()[1]))
    keys += [k for k in ("uniform", "bunyk", "projected tetrahedra") if k in images]
    keys = [k for k in keys if k in images]
    cols = 4
    rows = (len(keys) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(cols * panel_inches, rows * (panel_inches + 0.5)))
    axes = np.atleast_1d(axes).ravel()
    for ax in axes:
        ax.axis("off")
    for ax, key in zip(axes, keys):
        ax.imshow(np.clip(images[key][::-1], 0.0, 1.0), interpolation="nearest")
        ax.set_title(_caption(result, key), fontsize=6.5)
    m = result["meta"]
    fig.suptitle("%s %s, %dx%d images (errors against the converged reference)" % (
        m["dataset"], "x".join(str(d) for d in m["dimensions"]), *m["image_size"]),
        fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
