"""Pictures of drapes (matplotlib, no screen needed)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def _figure(width: float, height: float):
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt, plt.figure(figsize=(width, height), dpi=110)


def _surface(ax, x, faces, elev, azim, title):
    from matplotlib import cm
    from matplotlib.colors import LightSource

    tri = ax.plot_trisurf(x[:, 0], x[:, 1], x[:, 2], triangles=faces, cmap=cm.viridis,
                          linewidth=0, antialiased=True, shade=True, lightsource=LightSource(315, 45))
    tri.set_array(x[faces].mean(1)[:, 2])
    span = np.ptp(x, axis=0).max() / 2
    centre = (x.max(0) + x.min(0)) / 2
    for set_lim, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        set_lim(c - span, c + span)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=elev, azim=azim)
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("x (m)", fontsize=7)
    ax.set_ylabel("y (m)", fontsize=7)
    ax.set_zlabel("z (m)", fontsize=7)
    ax.tick_params(labelsize=6)


def _fabric_line(drape) -> str:
    f = drape.fabric
    s, b = np.asarray(f.stretch), np.asarray(f.bend)
    return (f"ρ = {float(f.density):.3g} kg/m²   stretch = {s[0]:.3g}/{s[1]:.3g} N/m   "
            f"shear = {float(f.shear):.3g} N/m   bend = {b[0]:.3g}/{b[1]:.3g} N·m (warp/weft)")


def render(drape, path: str | Path) -> None:
    """Write a PNG picture of the drape: several views for a Cusick drape, a side view for
    a cantilever, a perspective view otherwise."""
    from . import lab

    x, faces = np.asarray(drape.positions), np.asarray(drape.faces)
    if drape.kind == "cusick":
        plt, fig = _figure(12, 4.4)
        g = drape.geometry_dict()
        theta, r = (np.asarray(a) for a in lab.shadow_profile(drape))
        m = drape.measures()
        ax = fig.add_subplot(131)
        ax.fill(np.r_[r * np.cos(theta), r[0]], np.r_[r * np.sin(theta), 0], color="0.25", label="shadow")
        t = np.linspace(0, 2 * math.pi, 200)
        for radius, style, label in ((g["specimen_diameter"] / 2, "--", "specimen"),
                                     (g["support_diameter"] / 2, "-", "support disc")):
            ax.plot(radius * np.cos(t), radius * np.sin(t), style, color="tab:orange" if label == "support disc" else "0.5",
                    lw=1, label=label)
        ax.set_aspect("equal")
        ax.set_title(f"shadow: DC = {m['drape_coefficient']:.3f}, {m['node_count']} nodes", fontsize=9)
        ax.legend(fontsize=6, loc="upper right")
        ax.tick_params(labelsize=6)
        _surface(fig.add_subplot(132, projection="3d"), x, faces, 28, -60, "perspective")
        _surface(fig.add_subplot(133, projection="3d"), x, faces, 0, -90, "side (x–z)")
    elif drape.kind == "cantilever":
        plt, fig = _figure(8, 4.6)
        ax = fig.add_subplot(111)
        v = np.asarray(drape.uv)[:, 1]
        middle = np.isclose(v, v[np.argmin(np.abs(v - np.median(v)))])
        order = np.argsort(np.asarray(drape.uv)[middle, 0])
        line = x[middle][order]
        ax.plot(line[:, 0], line[:, 2], "-", color="tab:blue", lw=2, label="strip (centre line)")
        held = np.asarray(drape.held)[middle][order]
        ax.plot(line[held, 0], line[held, 2], "-", color="0.2", lw=5, label="clamp")
        ax.plot([0, line[-1, 0]], [0, line[-1, 2]], ":", color="tab:red", lw=1, label="chord")
        m = drape.measures()
        ax.set_title(f"cantilever: chord angle {m['chord_angle_deg']:.2f}°, bending length "
                     f"{100 * m['bending_length_m']:.2f} cm", fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.legend(fontsize=8)
    elif drape.kind in ("tensile", "bias"):
        plt, fig = _figure(9, 4.2)
        ax = fig.add_subplot(111)
        gamma = np.asarray(lab.shear_angle(drape, "triangles"))
        shading = ax.tripcolor(x[:, 0], x[:, 1], faces, facecolors=gamma, cmap="viridis", edgecolors="none")
        fig.colorbar(shading, ax=ax, label="shear angle, degrees")
        held = np.asarray(drape.held)
        ax.plot(x[held, 0], x[held, 1], "s", color="0.2", ms=2, label="clamped")
        m = drape.measures()
        angle = f", central shear angle {m['shear_angle_deg']:.2f}°" if "shear_angle_deg" in m else ""
        ax.set_title(f"{drape.kind}: clamp force {m['force_N']:.4g} N at {1e3 * m['extension_m']:.3g} mm{angle}",
                     fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=8, loc="upper right")
    else:
        plt, fig = _figure(6, 5)
        _surface(fig.add_subplot(111, projection="3d"), x, faces, 25, -60, "drape")
    fig.text(0.5, 0.01, _fabric_line(drape), ha="center", fontsize=7)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    fig.savefig(path, format="png")
    plt.close(fig)


def _shaded(x: np.ndarray, faces: np.ndarray, rgb: np.ndarray, light=(0.3, -0.8, 0.5)) -> np.ndarray:
    """(F, 3) face colours: `rgb` (F, 3) lit by a headlight-like lamp (two-sided Lambert)."""
    n = np.cross(x[faces[:, 1]] - x[faces[:, 0]], x[faces[:, 2]] - x[faces[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    light = np.asarray(light) / np.linalg.norm(light)
    return np.clip(rgb * (0.35 + 0.65 * np.abs(n @ light))[:, None], 0.0, 1.0)


def _facing(skin, azim: float, elev: float) -> np.ndarray:
    """(F,) which of a closed mesh's triangles (`trimesh.Trimesh`) a view from `azim`,
    `elev` (degrees, matplotlib's) can see: those not facing away from it. Most of a
    garment picture's time is matplotlib's work per polygon, and the skin's far side is
    hidden behind its near side. A mesh whose winding is inconsistent or points inward
    (negative volume) keeps every triangle."""
    if not (skin.is_winding_consistent and skin.volume > 0):
        return np.ones(len(skin.faces), bool)
    a, e = np.radians(azim), np.radians(elev)
    towards_camera = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    # -0.15, not 0: the perspective's rays reach ~6° off the view axis
    return skin.face_normals @ towards_camera > -0.15


def render_garment(garment, path: str | Path, report: dict | None = None) -> None:
    """Write a PNG of a sewn garment on its body: front, side and back views, the panels
    in different colours, the body grey (`garment.SewnGarment`; `report`: its `report()`,
    if already computed)."""
    import trimesh
    from matplotlib import colormaps
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    x, faces = np.asarray(garment.positions), np.asarray(garment.mesh.cloth.faces)
    bx, bf = np.asarray(garment.body_vertices), np.asarray(garment.body_faces)
    # The cloth lies within millimetres of the skin, where the painter's ordering of the
    # triangles cannot tell which is in front: draw the skin 6 mm inside.
    skin = trimesh.Trimesh(bx, bf, process=False)
    bx = bx - 6e-3 * skin.vertex_normals
    panel = np.asarray(garment.mesh.panel)[faces[:, 0]]
    cloth_rgb = np.asarray(colormaps["tab10"](np.arange(10)))[panel % 10, :3]
    body_rgb = np.full((len(bf), 3), 0.78)
    points = np.concatenate([bx, x])
    tris = np.concatenate([bf, faces + len(bx)])
    # the body only from a little above to a little below the garment
    z = bx[bf].mean(1)[:, 2]
    near = (z >= x[:, 2].min() - 0.15) & (z <= x[:, 2].max() + 0.1)
    elev = 8
    plt, fig = _figure(12, 5.2)
    report = garment.report() if report is None else report
    for k, (azim, title) in enumerate(((-90, "front"), (0, "side (wearer's left)"), (90, "back"))):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        keep = np.concatenate([near & _facing(skin, azim, elev), np.ones(len(faces), bool)])
        rgb = np.concatenate([body_rgb, cloth_rgb])
        a = np.radians(azim)
        colours = _shaded(points, tris, rgb, light=(np.cos(a) * 0.6, np.sin(a) * 0.6, 0.5))
        ax.add_collection3d(Poly3DCollection(points[tris[keep]], facecolors=colours[keep], edgecolors="none",
                                             antialiased=False))  # no hairline gaps between triangles
        span = np.ptp(x, axis=0).max() / 2 + 0.05
        centre = (x.max(0) + x.min(0)) / 2
        for set_lim, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
            set_lim(c - span, c + span)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_axis_off()
        ax.set_title(title, fontsize=9)
    fig.suptitle(f"{garment.name}: {report['particles']} particles, largest seam gap "
                 f"{1e3 * report['largest_seam_gap_m']:.1f} mm, {report['newton_steps']} Newton steps", fontsize=10)
    fig.text(0.5, 0.01, _fabric_line(garment), ha="center", fontsize=7)
    # fixed margins, not tight_layout: that draws every polygon once more to measure the
    # axes (the views have no tick labels to fit)
    fig.subplots_adjust(left=0.01, right=0.99, bottom=0.05, top=0.9, wspace=0.02)
    fig.savefig(path, format="png")
    plt.close(fig)
