"""How well does one Cusick drape determine the bending rigidity?

A Cusick specimen is multistable: the same fabric forms 6-9 folds at angles set by tiny
imperfections, and its shadow (hence its drape coefficient) depends on which pattern it
fell into. This script measures what that costs a calibration, in two parts.

1. **Fold patterns at the true fabric.** The cotton of `clothjax.named_fabrics()` is
   draped with K start ripples (seeds 0..K-1): node count, drape coefficient and mean
   shadow radius of each, and the mean radius's slope in B (from drapes at B × 0.9 and
   × 1.1 of the same seeds), which turns the pattern-to-pattern spread into the spread in
   B it would cause.
2. **Fits.** The shadow of each of those drapes, with 1 mm noise on 360 radii and a random
   rotation, is fitted by `fitting.fit("cusick", ...)` (free bend, starts at 0.5× and
   2× the truth; the fit's own fold seed is 0, so only target seed 0 shares its start
   ripple). Recorded: relative error, reported stderr, z = (fit − true) / stderr.

Outputs (written atomically) in --out: cusick_repeatability.md (tables and a summary)
and cusick_repeatability.json (raw records).

    /tmp/venv/bin/python experiments/cusick_repeatability.py           # K = 6, ~23 min on one core
    /tmp/venv/bin/python experiments/cusick_repeatability.py --k 3     # ~12 min
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

import clothjax as cj
import fitting
from clothjax import lab
from provenance import source_fingerprint, write_text  # experiments/provenance.py

NOISE = 1e-3  # m, on each shadow radius
N_ANGLES = 360
STARTS = (0.5, 2.0)  # start bend = factor × truth
SLOPE_FACTORS = (0.9, 1.1)  # B factors for the mean radius's slope in log B


def fold_patterns(fabric: cj.Fabric, k: int, first: int = 0) -> list[dict]:
    """Node count, drape coefficient and mean shadow radius of K seeds, and d(mean r)/d ln B."""
    records = []
    for seed in range(first, first + k):
        drape = lab.cusick(fabric, seed=seed)
        theta, radius = (np.asarray(a) for a in lab.shadow_profile(drape, N_ANGLES))
        mean_at = {f: float(np.mean(lab.shadow_profile(lab.cusick(fabric.replace(bend=fabric.bend * f), seed=seed),
                                                        N_ANGLES)[1])) for f in SLOPE_FACTORS}
        records.append({"seed": seed, "nodes": lab.count_nodes(radius), "dc": float(lab.drape_coefficient(drape)),
                        "mean_radius_m": float(radius.mean()),
                        "dr_dlnB_m": (mean_at[SLOPE_FACTORS[1]] - mean_at[SLOPE_FACTORS[0]])
                                     / np.log(SLOPE_FACTORS[1] / SLOPE_FACTORS[0]),
                        "theta": theta.tolist(), "radius": radius.tolist()})
        print(f"seed {seed}: {records[-1]['nodes']} nodes, DC {records[-1]['dc']:.3f}, mean r "
              f"{1e3 * records[-1]['mean_radius_m']:.2f} mm", flush=True)
    return records


def fit_one(fabric: cj.Fabric, pattern: dict, factor: float, rng: np.random.Generator) -> dict:
    theta = np.asarray(pattern["theta"]) + rng.uniform(0, 2 * np.pi)
    contour = fitting.ShadowContour(theta, np.asarray(pattern["radius"]) + rng.normal(0, NOISE, N_ANGLES))
    t0 = time.perf_counter()
    result = fitting.fit("cusick", contour, fabric=fabric.replace(bend=fabric.bend * factor), free=("bend",),
                         noise=NOISE)
    true, fitted, stderr = float(fabric.bend[0]), float(result.values["bend"][0]), float(result.stderr["bend"][0])
    fitted_nodes = int(lab.node_count(result.drapes[0]))
    return {"target_seed": pattern["seed"], "target_nodes": pattern["nodes"], "start": factor,
            "fitted_nodes": fitted_nodes, "relerr": fitted / true - 1, "rel_stderr": stderr / fitted,
            "z": (fitted - true) / stderr, "converged": bool(result.converged), "n_evals": int(result.n_evals),
            "seconds": time.perf_counter() - t0}


def summarise(patterns: list[dict], fits: list[dict]) -> list[str]:
    r = np.array([p["mean_radius_m"] for p in patterns])
    slope = np.mean([p["dr_dlnB_m"] for p in patterns])
    err = np.array([f["relerr"] for f in fits])
    z = np.array([f["z"] for f in fits])
    se = np.array([f["rel_stderr"] for f in fits])
    lines = [
        f"- {len(patterns)} fold patterns of one fabric: {min(p['nodes'] for p in patterns)}–"
        f"{max(p['nodes'] for p in patterns)} nodes, DC {min(p['dc'] for p in patterns):.3f}–"
        f"{max(p['dc'] for p in patterns):.3f}, mean shadow radius sd {1e3 * np.std(r, ddof=1):.2f} mm",
        f"- mean radius vs B: {1e3 * slope:.2f} mm per unit ln B, so the pattern spread alone is worth "
        f"{100 * np.std(r, ddof=1) / abs(slope):.1f} % of B (1 sd)",
        f"- {len(fits)} fits ({sum(f['converged'] for f in fits)} converged): |error| median "
        f"{100 * np.median(np.abs(err)):.1f} %, max {100 * np.max(np.abs(err)):.1f} %, within 5 % for "
        f"{np.mean(np.abs(err) <= 0.05):.0%}, rms {100 * np.sqrt(np.mean(err**2)):.1f} %",
        f"- reported relative stderr: median {100 * np.median(se):.1f} %; z = (fit − true)/stderr: mean "
        f"{np.mean(z):+.2f}, rms {np.sqrt(np.mean(z**2)):.2f}, |z| < 2 for {np.mean(np.abs(z) < 2):.0%}",
    ]
    return lines


def markdown(patterns, fits, summary, meta) -> str:
    out = ["# One Cusick drape vs the bending rigidity", "",
           f"cotton (ρ {meta['density']} kg/m², B {meta['bend']} N·m), 30 cm specimen on an 18 cm disc; "
           f"shadow noise {1e3 * NOISE:g} mm on {N_ANGLES} radii; {meta['utc']}, git {meta['git_head']} "
           f"(sources {meta['sources_sha256']}).", "", *summary, "",
           "## Fold patterns at the true fabric", "",
           "| seed | nodes | DC | mean radius mm | d r̄ / d ln B mm |", "|---|---|---|---|---|"]
    out += [f"| {p['seed']} | {p['nodes']} | {p['dc']:.3f} | {1e3 * p['mean_radius_m']:.2f} | "
            f"{1e3 * p['dr_dlnB_m']:.2f} |" for p in patterns]
    out += ["", "## Fits of each pattern's shadow", "",
            "| target seed | target nodes | start | fitted nodes | error % | stderr % | z | converged | evals | s |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    out += [f"| {f['target_seed']} | {f['target_nodes']} | {f['start']:g}× | {f['fitted_nodes']} | "
            f"{100 * f['relerr']:+.1f} | {100 * f['rel_stderr']:.1f} | {f['z']:+.2f} | {f['converged']} | "
            f"{f['n_evals']} | {f['seconds']:.0f} |" for f in fits]
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--k", type=int, default=6, help="fold patterns (target seeds 0..k-1)")
    p.add_argument("--first", type=int, default=0, help="first target seed (to split a run over processes)")
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "out")
    args = p.parse_args(argv)
    if args.k < 2:
        print("error: --k must be at least 2", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    fabric = cj.named_fabrics()["cotton"]
    t0 = time.perf_counter()
    patterns = fold_patterns(fabric, args.k, args.first)
    rng = np.random.default_rng([5, args.first])
    fits = []
    for pattern in patterns:
        for factor in STARTS:
            fits.append(fit_one(fabric, pattern, factor, rng))
            f = fits[-1]
            print(f"target seed {f['target_seed']} ({f['target_nodes']} nodes), start {factor:g}×: error "
                  f"{100 * f['relerr']:+.1f} % ± {100 * f['rel_stderr']:.1f} % (z {f['z']:+.2f}), "
                  f"{f['fitted_nodes']} nodes, {f['seconds']:.0f} s", flush=True)
    summary = summarise(patterns, fits)
    meta = {**source_fingerprint(), "density": float(fabric.density), "bend": float(fabric.bend[0]),
            "seconds": time.perf_counter() - t0}
    records = {"meta": meta, "patterns": [{k: v for k, v in p.items() if k not in ("theta", "radius")} for p in patterns],
               "fits": fits, "summary": summary}
    write_text(args.out / "cusick_repeatability.json", json.dumps(records, indent=1) + "\n")
    write_text(args.out / "cusick_repeatability.md", markdown(patterns, fits, summary, meta))
    print("\n".join(summary))
    return 0 if all(f["converged"] for f in fits) else 1


if __name__ == "__main__":
    sys.exit(main())
