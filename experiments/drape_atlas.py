"""The drape atlas: Cusick drape coefficient and fold count over bending length × density
for each specimen size, from a sweep file, and a test of the similarity law.

    clothjax sweep experiments/sweeps/cusick-atlas.toml --out atlas.h5      # ~12 min, 2 cores
    clothjax sweep experiments/sweeps/cusick-similarity.toml --out similarity.h5   # ~5 min
    python experiments/drape_atlas.py atlas.h5 [--control similarity.h5] [--out experiments/out]

The sweep's tasks need `specimen_diameter`, `bending_length` and `density` (axes or fixed)
and the outputs `drape_coefficient` and `node_count`.

Similarity law. A Cusick specimen is a heavy plate that barely stretches: its shape
depends on the fabric only through the bending length c = (B / ρ g)^(1/3), and on the
geometry through the ratios R/c and r/R (specimen radius R, support radius r). The law
says that at fixed geometry DC is a function of R/c alone, whatever the density. The
script tests it two ways:

1. within each specimen size, the scatter of DC between densities at the same c (the
   spread over the density axis, per bending length), against the spread of DC over c;
2. across specimen sizes (same support, so r/R differs), whether DC(R/c) collapses onto
   one curve, and whether it collapses better on the overhang ratio (R − r)/c: the RMS
   deviation of all drapes from one smooth curve (a cubic in log of the ratio) for
   each choice.

The law holds only if the fabric's other dimensionless groups are the same at every
density: the membrane's ρ g R / shear and ρ g R / stretch are not, when the stiffnesses are
fixed and the density varies. `--control` takes a sweep (`cusick-similarity.toml`) of one
specimen size whose stretch and shear stiffnesses scale with the density, so R/c is the
only group that varies along its density axis: its spread over density at one c is the
drape's own scatter (its fold pattern), and what the atlas's spread has beyond it is the
membrane's effect.

Outputs (written atomically): drape_atlas.png (DC and node-count maps per specimen size;
DC against R/c and (R − r)/c), drape_atlas.md and drape_atlas.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from clothjax.sweep import read_results
from provenance import source_fingerprint, write_text  # experiments/provenance.py


def _values(r: dict, name: str, default: float | None = None) -> np.ndarray:
    """A parameter's value per task, from the sweep's axes, its fixed values or `default`."""
    if name in r["parameters"]:
        return np.asarray(r["parameters"][name], float)
    fixed = json.loads(r["attrs"]["spec"])["fixed"]
    if name in fixed or default is not None:
        return np.full(len(r["status"]), float(fixed.get(name, default)))
    raise SystemExit(f"drape_atlas: the sweep has no {name!r} (an axis or fixed value is needed)")


def collapse(ratio: np.ndarray, dc: np.ndarray) -> float:
    """RMS deviation of DC from a cubic in log(ratio) fitted to all points."""
    x = np.log(ratio)
    coeffs = np.polyfit(x, dc, 3)
    return float(np.sqrt(np.mean((dc - np.polyval(coeffs, x)) ** 2)))


def _size_summary(d: float, c, dc, nodes) -> dict:
    """One specimen size's drapes (arrays over its drapes)."""
    spread_density, same_nodes = [], []
    for ci in np.unique(c):
        at = np.isclose(c, ci)
        spread_density.append(float(np.ptp(dc[at])))
        for n in np.unique(nodes[at]):  # the same, among drapes that also have one node count
            group = at & (nodes == n)
            if group.sum() > 1:
                same_nodes.append(float(np.ptp(dc[group])))
    return {"specimen_diameter": float(d), "drapes": int(len(dc)),
            "dc_range": [float(dc.min()), float(dc.max())],
            "nodes_range": [int(nodes.min()), int(nodes.max())],
            "dc_spread_over_density_max": max(spread_density),
            "dc_spread_over_density_median": float(np.median(spread_density)),
            "dc_spread_same_nodes_median": float(np.median(same_nodes)) if same_nodes else float("nan"),
            "dc_spread_over_bending_length": float(np.ptp(dc))}


def _done(r: dict):
    done = r["status"] == 1
    D = _values(r, "specimen_diameter", 0.30)[done]  # lab.cusick's defaults
    c, rho = (_values(r, k)[done] for k in ("bending_length", "density"))
    support = _values(r, "support_diameter", 0.18)[done]
    return done, D, c, rho, support, r["results"]["drape_coefficient"][done], r["results"]["node_count"][done]


def analyse(r: dict, control: dict | None = None) -> dict:
    done, D, c, rho, support, dc, nodes = _done(r)
    out = {"tasks": int(len(r["status"])), "done": int(done.sum()), "sizes": []}
    for d in np.unique(D):
        m = D == d
        out["sizes"].append(_size_summary(d, c[m], dc[m], nodes[m]))
    if control is not None:
        _, Dk, ck, rhok, _, dck, nodesk = _done(control)
        if len(np.unique(Dk)) != 1:
            raise SystemExit("drape_atlas: the control sweep must have one specimen size")
        out["control"] = _size_summary(Dk[0], ck, dck, nodesk)
        out["control_arrays"] = {"c": ck.tolist(), "rho": rhok.tolist(), "dc": dck.tolist()}
    R, rs = D / 2, support / 2
    out["collapse_rms_R_over_c"] = collapse(R / c, dc)
    out["collapse_rms_overhang_over_c"] = collapse((R - rs) / c, dc)
    out["arrays"] = {"D": D.tolist(), "c": c.tolist(), "rho": rho.tolist(), "dc": dc.tolist(),
                     "nodes": nodes.tolist(), "support": support.tolist()}
    return out


def _log_axis(ax, ticks) -> None:
    """A log x axis labelled at `ticks` in plain numbers."""
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    ax.set_xscale("log")
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xticks(ticks)


def figure(a: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from clothjax.drape import atomic_path

    arr = {k: np.asarray(v) for k, v in a["arrays"].items()}
    sizes = np.unique(arr["D"])
    columns = max(len(sizes), 2)  # the bottom row has two panels
    fig, axes = plt.subplots(3, columns, figsize=(4.2 * columns, 11), squeeze=False)
    for j, d in enumerate(sizes):
        m = arr["D"] == d
        cs, rhos = np.unique(arr["c"][m]), np.unique(arr["rho"][m])
        grid = {name: np.full((len(rhos), len(cs)), np.nan) for name in ("dc", "nodes")}
        for ci, rho, dc, n in zip(arr["c"][m], arr["rho"][m], arr["dc"][m], arr["nodes"][m]):
            grid["dc"][np.searchsorted(rhos, rho), np.searchsorted(cs, ci)] = dc
            grid["nodes"][np.searchsorted(rhos, rho), np.searchsorted(cs, ci)] = n
        for i, (name, cmap, label) in enumerate((("dc", "viridis", "drape coefficient"),
                                                 ("nodes", "magma", "node count"))):
            ax = axes[i, j]
            im = ax.pcolormesh(100 * cs, rhos, grid[name], cmap=cmap, shading="nearest")
            _log_axis(ax, [1, 2, 3, 4])
            ax.set_xlabel("bending length c, cm")
            ax.set_ylabel("density ρ, kg/m²")
            ax.set_title(f"{label}, {100 * d:.0f} cm specimen")
            fig.colorbar(im, ax=ax)
    for j, (key, label) in enumerate((("R_over_c", "R / c"), ("overhang_over_c", "(R − r) / c"))):
        ax = axes[2, j]
        R, rs = arr["D"] / 2, arr["support"] / 2
        ratio = R / arr["c"] if key == "R_over_c" else (R - rs) / arr["c"]
        for d in sizes:
            m = arr["D"] == d
            ax.scatter(ratio[m], arr["dc"][m], s=12, label=f"{100 * d:.0f} cm")
        _log_axis(ax, [t for t in (0.5, 1, 2, 3, 5, 10, 20, 30) if ratio.min() <= t <= ratio.max()])
        ax.set_xlabel(label)
        ax.set_ylabel("drape coefficient")
        ax.set_title(f"collapse on {label}: RMS {a['collapse_rms_' + key]:.3f}")
        ax.legend()
    for j in range(len(sizes), columns):
        for i in (0, 1):
            axes[i, j].axis("off")
    if "control_arrays" in a and columns > 2:  # DC over c at each density, fixed vs scaled membrane
        ax, k = axes[2, 2], {name: np.asarray(v) for name, v in a["control_arrays"].items()}
        d = a["control"]["specimen_diameter"]
        m = np.isclose(arr["D"], d)
        for i, rho in enumerate(np.unique(k["rho"])):
            colour = plt.cm.cividis(i / max(len(np.unique(k["rho"])) - 1, 1))
            mk, ma = np.isclose(k["rho"], rho), m & np.isclose(arr["rho"], rho)
            ax.plot(100 * k["c"][mk], k["dc"][mk], "-", color=colour, lw=1)
            ax.plot(100 * arr["c"][ma], arr["dc"][ma], "o", color=colour, ms=3, label=f"ρ {rho:.2f}")
        _log_axis(ax, [1, 2, 3, 4])
        ax.set_xlabel("bending length c, cm")
        ax.set_ylabel("drape coefficient")
        ax.set_title(f"{100 * d:.0f} cm: fixed membrane (dots), ∝ ρ (lines)")
        ax.legend(fontsize=7)
    for j in range(2 if "control_arrays" not in a else 3, columns):
        axes[2, j].axis("off")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("results", help="a sweep results file (.h5) with the atlas's axes")
    p.add_argument("--control", help="a sweep of one size with stretch and shear ∝ density (cusick-similarity.toml)")
    p.add_argument("--out", default=str(Path(__file__).parent / "out"), help="output folder")
    args = p.parse_args(argv)
    out = Path(args.out)
    if not out.is_dir():
        sys.exit(f"drape_atlas: output folder {out} does not exist")
    try:
        r = read_results(args.results)
        control = read_results(args.control) if args.control else None
    except (ValueError, OSError) as e:
        sys.exit(f"drape_atlas: {e}")
    a = analyse(r, control)
    figure(a, out / "drape_atlas.png")
    lines = ["# Drape atlas", "", f"From `{Path(args.results).name}`: {a['done']} of {a['tasks']} drapes. "
             f"Code: {json.dumps(source_fingerprint())}", "",
             "| specimen | drapes | DC range | nodes | DC spread over density at one c (median / max) "
             "| the same, same node count (median) | DC spread over c |",
             "|---|---|---|---|---|---|---|"]
    rows = [(f"{100 * s['specimen_diameter']:.0f} cm", s) for s in a["sizes"]]
    if "control" in a:
        rows.append((f"{100 * a['control']['specimen_diameter']:.0f} cm, stretch and shear ∝ ρ "
                     f"(`{Path(args.control).name}`)", a["control"]))
    for label, s in rows:
        lines.append(f"| {label} | {s['drapes']} | {s['dc_range'][0]:.3f}–{s['dc_range'][1]:.3f} "
                     f"| {s['nodes_range'][0]}–{s['nodes_range'][1]} | {s['dc_spread_over_density_median']:.4f} / "
                     f"{s['dc_spread_over_density_max']:.4f} | {s['dc_spread_same_nodes_median']:.4f} "
                     f"| {s['dc_spread_over_bending_length']:.3f} |")
    lines += ["", f"Collapse of all sizes onto one curve (RMS deviation from a cubic in log ratio): "
              f"R/c {a['collapse_rms_R_over_c']:.4f}, (R − r)/c {a['collapse_rms_overhang_over_c']:.4f}.", ""]
    if "control" in a:
        k = a["control"]
        same = [s for s in a["sizes"] if np.isclose(s["specimen_diameter"], k["specimen_diameter"])]
        if same:
            lines += [f"Similarity at {100 * k['specimen_diameter']:.0f} cm: DC's spread over density at one bending "
                      f"length is {same[0]['dc_spread_over_density_median']:.4f} (median) with fixed stretch and "
                      f"shear stiffnesses and {k['dc_spread_over_density_median']:.4f} with both ∝ ρ; the part "
                      "the control removes comes from the membrane's compliance under the specimen's "
                      "weight (ρ g R over the stretch and shear stiffnesses), not from the bending.", ""]
    write_text(out / "drape_atlas.md", "\n".join(lines))
    write_text(out / "drape_atlas.json", json.dumps({k: v for k, v in a.items() if not k.endswith("arrays")}, indent=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
