"""Fitting the simulator to the exact heavy elastica: how close is the plate strip to the beam?

For Γ = ρ g L³ / B in (2, 8, 20) this script takes the exact clamped inextensible heavy
elastica (`clothjax.lab.heavy_elastica`, 2000 segments) of a 15 cm strip, turns its
centre line into a noise-free point cloud of the strip's mid-surface (the curve
x(s), z = −drop(s) every 1 mm along s, replicated at 11 positions across the 25 mm width),
and fits the bending rigidity B of the simulated cantilever strip to it
(`fitting.fit`, free = ("bend",), start 2× the true B, density 0.2 kg/m²,
stretch 5000 N/m, shear 50 N/m), at the default 5 mm particle spacing and at 2.5 mm.

The plate strip (Poisson ratio 0, nearly inextensible) should reproduce the beam: the
fitted B should approach the true B = ρ g L³ / Γ as the mesh is refined, and the chord
angle of the fitted drape should match the exact one. For reference the chord angle of
the strip simulated at the true B (no fit) is reported too.

Outputs (written atomically): elastica_fit.md, elastica_fit.json in --out.

    /tmp/venv/bin/python experiments/elastica_fit.py      # ~4 min on 2 cores
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

import clothjax as cj
from clothjax import lab
from fitting import fit
from provenance import source_fingerprint, write_text  # experiments/provenance.py

GAMMAS = (2.0, 8.0, 20.0)
LENGTH = 0.15  # m
WIDTH = 0.025  # m
DENSITY = 0.2  # kg/m²
STRETCH = 5000.0  # N/m
SHEAR = 50.0  # N/m
ELASTICA_SEGMENTS = 2000
ALONG_STEP = 0.001  # m, point spacing along the strip
ACROSS = 11  # point rows across the width
START_FACTOR = 2.0
RESOLUTIONS = (None, 0.0025)  # m particle spacing; None = the default (lab.CANTILEVER_SPACING)


def true_bend(gamma: float) -> float:
    """B = ρ g L³ / Γ, N·m."""
    return DENSITY * cj.GRAVITY * LENGTH**3 / gamma


def elastica_curve(gamma: float) -> np.ndarray:
    """The exact centre line, (n + 1, 2): (x, drop) in m at uniform arc length from the clamp."""
    return np.asarray(lab.heavy_elastica(gamma, n=ELASTICA_SEGMENTS)) * LENGTH


def chord_deg(curve: np.ndarray) -> float:
    """Angle below the horizontal of the chord from the clamp edge to the tip, degrees."""
    x, drop = curve[-1]
    return math.degrees(math.atan2(drop, x))


def mid_surface_points(curve: np.ndarray) -> np.ndarray:
    """The curve sampled every ALONG_STEP of arc length, replicated across the width: (M, 3) m."""
    s_nodes = np.linspace(0.0, LENGTH, len(curve))
    s = np.linspace(0.0, LENGTH, round(LENGTH / ALONG_STEP) + 1)
    x, drop = np.interp(s, s_nodes, curve[:, 0]), np.interp(s, s_nodes, curve[:, 1])
    y = np.linspace(0.0, WIDTH, ACROSS)
    X, Y = np.meshgrid(x, y, indexing="ij")
    Z = -np.meshgrid(drop, y, indexing="ij")[0]
    return np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)


def fabric(bend: float) -> cj.Fabric:
    return cj.Fabric(density=DENSITY, stretch=STRETCH, shear=SHEAR, bend=bend)


def scene_kwargs(resolution: float | None) -> dict:
    kwargs = {"length": LENGTH, "width": WIDTH, "direction": "warp"}
    if resolution is not None:
        kwargs["resolution"] = resolution
    return kwargs


def best_evaluated_bend(result) -> float | None:
    """The B of the lowest loss the optimiser evaluated (from `FitResult.history`)."""
    good = [h for h in result.history if np.isfinite(h["loss"]) and h["loss"] < 1e12]
    return min(good, key=lambda h: h["loss"])["bend_warp_N_m"] if good else None


def fit_with_retry(points: np.ndarray, start_bend: float, kwargs: dict):
    """Fit B; if the fit does not converge, fit again from the best point it evaluated.

    (A failed BFGS line search can leave `fit` at a point worse than its best evaluation;
    see experiments/README.md.) Returns the result and, if retried, the first attempt's
    B, loss and message (else None)."""
    result = fit("cantilever", points, fabric=fabric(start_bend), free=("bend",), **kwargs)
    if result.converged:
        return result, None
    first = {"bend_fit": float(np.asarray(result.values["bend"])[0]), "loss": float(result.loss),
             "message": result.message, "best_evaluated_loss": float(min(h["loss"] for h in result.history)),
             "n_evals": int(result.n_evals), "seconds": float(result.seconds)}
    restart = best_evaluated_bend(result)
    if restart is None:
        return result, first
    return fit("cantilever", points, fabric=fabric(restart), free=("bend",), **kwargs), first


def fit_case(gamma: float, curve: np.ndarray, resolution: float | None) -> dict:
    """Fit B to the exact elastica at one resolution; returns a flat record."""
    b_true = true_bend(gamma)
    kwargs = scene_kwargs(resolution)
    forward = lab.cantilever(fabric(b_true), **kwargs)
    points = mid_surface_points(curve)
    result, first = fit_with_retry(points, START_FACTOR * b_true, kwargs)
    b_fit = float(np.asarray(result.values["bend"])[0])
    exact = chord_deg(curve)
    return {
        "gamma": gamma, "resolution_m": resolution if resolution is not None else lab.CANTILEVER_SPACING,
        "bend_true": b_true, "bend_fit": b_fit, "stderr": float(np.asarray(result.stderr["bend"])[0]),
        "relerr": b_fit / b_true - 1.0, "chord_exact_deg": exact,
        "chord_fit_deg": float(lab.chord_angle(result.drapes[0])),
        "chord_true_B_deg": float(lab.chord_angle(forward)), "true_B_settled": bool(forward.converged),
        "rms_m": float(result.rms[0]), "converged": bool(result.converged), "message": result.message,
        "n_points": len(points),
        "n_evals": int(result.n_evals) + (first["n_evals"] if first else 0),
        "seconds": float(result.seconds) + (first["seconds"] if first else 0.0),
        "retried": first is not None, "first_attempt": first,
    }


def retry_note(r: dict) -> str:
    f = r["first_attempt"]
    if f is None:
        return "no"
    return f"yes (1st: B {f['bend_fit']:.3e}, loss {f['loss']:.3g})"


def markdown(records: list[dict], summary: list[str]) -> str:
    head = ("| Γ | spacing mm | B true N·m | B fit N·m | rel. err % | chord exact ° | chord fit ° | "
            "chord @ true B ° | rms µm | conv | retried | evals | s |")
    rows = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in records:
        rows.append(
            f"| {r['gamma']:g} | {1e3 * r['resolution_m']:g} | {r['bend_true']:.4e} | {r['bend_fit']:.4e} | "
            f"{100 * r['relerr']:+.3f} | {r['chord_exact_deg']:.3f} | {r['chord_fit_deg']:.3f} | "
            f"{r['chord_true_B_deg']:.3f} | {1e6 * r['rms_m']:.1f} | {'yes' if r['converged'] else '**no**'} | "
            f"{retry_note(r)} | {r['n_evals']} | {r['seconds']:.0f} |")
    return ("# Cantilever strip vs the exact heavy elastica\n\n"
            f"Noise-free mid-surface points of the exact inextensible heavy elastica (L = {100 * LENGTH:g} cm, "
            f"{ELASTICA_SEGMENTS} segments; every {1e3 * ALONG_STEP:g} mm along, {ACROSS} rows across "
            f"{1e3 * WIDTH:g} mm), fitted with `fitting.fit(\"cantilever\", ..., free=(\"bend\",))` from "
            f"{START_FACTOR:g}× the true B. ρ = {DENSITY} kg/m², stretch {STRETCH:g} N/m, shear {SHEAR:g} N/m. "
            "rel. err = B_fit / B_true − 1; rms = residual point-to-surface distance of the fit; "
            "\"chord @ true B\" is the simulated strip at the true B (no fit); s includes compilation. "
            "retried: the first fit did not converge and was re-run from its best evaluated point "
            "(the first attempt's result is shown).\n\n"
            + "\n".join(rows) + "\n\n## Summary\n\n" + "\n".join(summary) + "\n")


def summarise(records: list[dict], total_seconds: float) -> list[str]:
    lines = []
    for gamma in GAMMAS:
        rs = [r for r in records if r["gamma"] == gamma]
        errs = ", ".join(f"{100 * r['relerr']:+.3f} % at {1e3 * r['resolution_m']:g} mm" for r in rs)
        chords = ", ".join(f"{r['chord_fit_deg'] - r['chord_exact_deg']:+.3f}°" for r in rs)
        lines.append(f"- Γ = {gamma:g}: B error {errs}; fitted − exact chord angle {chords}")
    coarse = [abs(r["relerr"]) for r in records if r["resolution_m"] == lab.CANTILEVER_SPACING]
    fine = [abs(r["relerr"]) for r in records if r["resolution_m"] != lab.CANTILEVER_SPACING]
    if coarse and fine:
        lines.append(f"- max |B error|: {100 * max(coarse):.3f} % at 5 mm → {100 * max(fine):.3f} % at 2.5 mm "
                     f"(ratio {max(coarse) / max(max(fine), 1e-300):.1f})")
    retried = [r for r in records if r["retried"]]
    if retried:
        lines.append("- first fit did not converge (re-run from its best evaluated point) for "
                     + ", ".join(f"Γ = {r['gamma']:g} at {1e3 * r['resolution_m']:g} mm "
                                 f"(ended at B = {r['first_attempt']['bend_fit']:.3e}, loss "
                                 f"{r['first_attempt']['loss']:.3g}; best evaluated loss "
                                 f"{r['first_attempt']['best_evaluated_loss']:.3g})" for r in retried))
    lines.append(f"- fits converged: {sum(r['converged'] for r in records)}/{len(records)}; "
                 f"total time {total_seconds:.0f} s")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out", help="output folder")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    records = []
    for gamma in GAMMAS:
        curve = elastica_curve(gamma)
        for resolution in RESOLUTIONS:
            r = fit_case(gamma, curve, resolution)
            records.append(r)
            print(f"Γ={gamma:g} spacing={1e3 * r['resolution_m']:g} mm: B true {r['bend_true']:.4e} fit "
                  f"{r['bend_fit']:.4e} ({100 * r['relerr']:+.3f} %), chord exact {r['chord_exact_deg']:.3f}° "
                  f"fit {r['chord_fit_deg']:.3f}° @true-B {r['chord_true_B_deg']:.3f}°, "
                  f"{'converged' if r['converged'] else 'NOT converged'}, {r['seconds']:.0f} s", flush=True)
    summary = summarise(records, time.perf_counter() - t0)
    source = source_fingerprint()
    summary.append(f"- code: git {source['git_head']} + working tree (clothjax, fitting sources sha256 "
                   f"{source['sources_sha256']}), run {source['utc']}")
    meta = {"length_m": LENGTH, "width_m": WIDTH, "density": DENSITY, "stretch": STRETCH, "shear": SHEAR,
            "elastica_segments": ELASTICA_SEGMENTS, "along_step_m": ALONG_STEP, "across": ACROSS,
            "start_factor": START_FACTOR, **source}
    write_text(args.out / "elastica_fit.md", markdown(records, summary))
    write_text(args.out / "elastica_fit.json",
               json.dumps({"meta": meta, "summary": summary, "records": records}, indent=1))
    print("\n".join(summary))
    print("wrote", args.out / "elastica_fit.md", args.out / "elastica_fit.json")
    return 0 if all(r["converged"] for r in records) else 1


if __name__ == "__main__":
    sys.exit(main())
