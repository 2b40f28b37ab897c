"""Can a garment's shape tell its fabric's bending rigidity? Issue 15's garment-fit question.

A skirt is sewn from flat onto the mannequin (`garment.sew`) at the bending rigidity of a
named fabric times each of several factors, everything else fixed. For each drape this
reports what a scan of the garment could be compared on without knowing its fold pattern:
the area of the skirt's shadow (vertical projection about the body's axis, m²), its sorted
radii in 12 blocks (as the Cusick fits compare, `fitting.terms.shadow_quantiles`), its
node (fold) count, and the hem's height; and, between each pair of drapes, the RMS distance
of corresponding particles.

If bend shapes the garment, the shadow should change steadily with the factor and by more
than between drapes of nearly the same fabric (whose fold patterns differ: a garment sewn
from flat is multistable like the Cusick drape). Measured 2026-12-17 (see the issue note):
it does not, at the resolutions a garment can be sewn at in minutes, so a garment scan is
not a calibration target for bend; the lab tests are.

Outputs (written atomically): garment_bend_sensitivity.md and .json in --out.

    .venv/bin/python experiments/garment_bend_sensitivity.py                       # skirt, 3 cm, ~5 min
    .venv/bin/python experiments/garment_bend_sensitivity.py --pattern flare --resolution 0.02 --factors 0.2 1 5
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

import clothjax as cj
from clothjax import garment, lab
from fitting.terms import N_ANGLES, NODE_SMOOTHING, shadow_quantiles
from provenance import source_fingerprint, write_text  # experiments/provenance.py

FLARE = Path(__file__).resolve().parent.parent / "tests" / "data" / "garmentcode" / "flare_skirt_specification.json"
PATTERNS = {"skirt": lambda: garment.shipped("skirt"), "flare": lambda: garment.read_garmentcode(FLARE)}


def measure(sewn: garment.SewnGarment) -> dict:
    """The fold-pattern-free figures of one sewn skirt (its shadow as `lab` measures a drape's)."""
    n = sewn.mesh.n_particles
    drape = cj.Drape(positions=jnp.asarray(sewn.positions), faces=jnp.asarray(sewn.mesh.cloth.faces),
                     uv=jnp.asarray(sewn.mesh.cloth.uv), fabric=sewn.fabric, held=jnp.zeros(n, bool),
                     steps=jnp.asarray(sewn.steps), residual=jnp.asarray(sewn.residual),
                     converged=jnp.asarray(sewn.converged), kind="garment")
    _, r = lab.shadow_profile(drape, N_ANGLES)
    return {"shadow_area_m2": float(lab.shadow_area(drape, N_ANGLES)),
            "shadow_quantiles_cm": [round(100 * float(q), 2) for q in np.asarray(shadow_quantiles(r))],
            "nodes": lab.count_nodes(np.asarray(r), smooth=NODE_SMOOTHING),
            "hem_height_m": float(sewn.positions[:, 2].min()),
            "newton_steps": int(sewn.steps), "seconds": round(float(sewn.seconds), 1)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pattern", choices=list(PATTERNS), default="skirt")
    p.add_argument("--fabric", default="cotton")
    p.add_argument("--resolution", type=float, default=0.03)
    p.add_argument("--factors", type=float, nargs="+", default=[0.33, 0.95, 1.0, 1.05, 3.0])
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    fabric = cj.named_fabrics()[args.fabric]
    pattern = PATTERNS[args.pattern]()
    records, shapes = [], []
    for factor in args.factors:
        sewn = garment.sew(pattern, fabric.replace(bend=factor * fabric.bend), resolution=args.resolution)
        records.append({"bend_factor": factor, **measure(sewn)})
        shapes.append(sewn.positions)
        print(json.dumps(records[-1]), file=sys.stderr, flush=True)
    rms = [[round(1e3 * float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1)))), 1) for b in shapes] for a in shapes]
    areas = np.array([r["shadow_area_m2"] for r in records])
    summary = {"pattern": args.pattern, "fabric": args.fabric, "resolution_m": args.resolution,
               "particles": int(shapes[0].shape[0]), "bend_N_m": [float(b) for b in np.asarray(fabric.bend)],
               "shadow_area_range_percent": round(100 * float(np.ptp(areas) / areas.mean()), 2),
               "rms_between_drapes_mm": rms, **source_fingerprint()}
    write_text(args.out / "garment_bend_sensitivity.json", json.dumps({"summary": summary, "records": records}, indent=1))
    lines = [f"# Bend and the shape of a sewn {args.pattern} ({args.fabric}, {args.resolution * 100:g} cm, "
             f"{summary['particles']} particles)", "",
             "| bend × | shadow area (m²) | nodes | hem height (m) | sorted shadow radii, 12 blocks (cm) | steps |",
             "|---|---|---|---|---|---|"]
    for r in records:
        lines.append(f"| {r['bend_factor']:g} | {r['shadow_area_m2']:.4f} | {r['nodes']} | {r['hem_height_m']:.4f} | "
                     f"{' '.join(f'{q:.1f}' for q in r['shadow_quantiles_cm'])} | {r['newton_steps']} |")
    lines += ["", f"Shadow area range over the factors: {summary['shadow_area_range_percent']} % of its mean.", "",
              "RMS distance between the drapes' particles (mm), rows and columns in the order above:", ""]
    lines += ["    " + " ".join(f"{v:6.1f}" for v in row) for row in rms]
    write_text(args.out / "garment_bend_sensitivity.md", "\n".join(lines) + "\n")
    print(time.strftime("%H:%M"), "wrote", args.out / "garment_bend_sensitivity.md", file=sys.stderr)


if __name__ == "__main__":
    main()
