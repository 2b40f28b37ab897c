"""Convergence of the bending on irregular meshes: cantilever strips against the heavy elastica,
and the Cusick drape coefficient on an irregular disc against the polar one.

    python experiments/bending_convergence.py [--out experiments/out] [--no-cusick]

Strips: 15 cm × 2.5 cm, cotton-like (ρ = 0.2 kg/m², stretch 5000 N/m, shear 50 N/m), B set
by Γ = ρ g L³ / B ∈ {2, 5, 8, 15, 30}; meshes: the lab's grid (`StructuredBending`) and
constrained Delaunay triangulations of jittered lattice points (`lab.cantilever(mesh=
"delaunay", mesh_seed=k)`, `Bending`), at 10, 5 and 2.5 mm. The exact chord angle comes from
scipy's solve_bvp (tests/conftest.py). Writes bending_convergence.{json,md} atomically.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
sys.path.insert(0, os.path.dirname(__file__))

import clothjax as cj  # noqa: E402
from clothjax import lab  # noqa: E402
from conftest import heavy_elastica_chord_angle  # noqa: E402
from provenance import source_fingerprint, write_text  # noqa: E402

GAMMAS = (2.0, 5.0, 8.0, 15.0, 30.0)
SPACINGS = (0.01, 0.005, 0.0025)
L, RHO = 0.15, 0.2


def strip_errors(mesh: str, seed: int, h: float) -> list[float]:
    out = []
    for gamma in GAMMAS:
        fabric = cj.Fabric(density=RHO, stretch=5000.0, shear=50.0, bend=RHO * cj.GRAVITY * L**3 / gamma)
        drape = lab.cantilever(fabric, length=L, resolution=h, mesh=mesh, mesh_seed=seed)
        out.append(float(lab.chord_angle(drape)) - heavy_elastica_chord_angle(gamma))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    ap.add_argument("--no-cusick", action="store_true")
    args = ap.parse_args()
    t0 = time.time()
    rows = []
    for mesh, seeds in (("grid", (0,)), ("delaunay", (0, 1, 2))):
        for seed in seeds:
            for h in SPACINGS:
                errors = strip_errors(mesh, seed, h)
                rows.append({"mesh": mesh, "seed": seed, "spacing_m": h, "errors_deg": errors,
                             "max_abs_deg": max(abs(e) for e in errors)})
                print(json.dumps(rows[-1]), flush=True)
    cusick = []
    if not args.no_cusick:
        fabric = cj.named_fabrics()["cotton"]
        for seed in (0, 1, 2):
            entry = {"seed": seed}
            for mesh in ("polar", "delaunay"):
                t = time.time()
                d = lab.cusick(fabric, seed=seed, mesh=mesh)
                entry[mesh] = {"drape_coefficient": float(lab.drape_coefficient(d)), "nodes": lab.node_count(d),
                               "particles": int(d.positions.shape[0]), "seconds": time.time() - t}
            cusick.append(entry)
            print(json.dumps(entry), flush=True)
    lines = ["# Bending convergence", "", "Chord-angle error against the heavy elastica (degrees), max over "
             f"Γ = {', '.join(f'{g:g}' for g in GAMMAS)}:", "",
             "| mesh | seed | " + " | ".join(f"{1000 * h:g} mm" for h in SPACINGS) + " | order (last halving) |",
             "|---|---|" + "---|" * (len(SPACINGS) + 1)]
    for mesh, seed in sorted({(r["mesh"], r["seed"]) for r in rows}):
        errs = [r["max_abs_deg"] for r in rows if r["mesh"] == mesh and r["seed"] == seed]
        order = np.log2(errs[-2] / errs[-1]) if errs[-1] > 0 else float("nan")
        lines.append(f"| {mesh} | {seed} | " + " | ".join(f"{e:.3f}" for e in errs) + f" | {order:.2f} |")
    if cusick:
        lines += ["", "Cusick drape coefficient, cotton, 6 mm, polar vs irregular disc (same seed: same start folds):",
                  "", "| seed | polar DC (nodes) | delaunay DC (nodes) | difference |", "|---|---|---|---|"]
        for c in cusick:
            p, d = c["polar"], c["delaunay"]
            lines.append(f"| {c['seed']} | {p['drape_coefficient']:.4f} ({p['nodes']}) | "
                         f"{d['drape_coefficient']:.4f} ({d['nodes']}) | "
                         f"{d['drape_coefficient'] - p['drape_coefficient']:+.4f} |")
    lines += ["", f"Total time {time.time() - t0:.0f} s."]
    os.makedirs(args.out, exist_ok=True)
    write_text(os.path.join(args.out, "bending_convergence.json"),
               json.dumps({"provenance": source_fingerprint(), "strips": rows, "cusick": cusick}, indent=1))
    write_text(os.path.join(args.out, "bending_convergence.md"), "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
