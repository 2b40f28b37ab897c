"""A garment fit: the bend of a skirt's fabric from a synthetic scan of the sewn skirt.

Issue 15's fit goal ("bend recovered within 5 % from a synthetic scan of the skirt (1 mm
noise), starting 3× off"). The shipped skirt is sewn onto the mannequin in the true
fabric; its scan is every particle's position plus `--noise` of Gaussian noise on each
coordinate (a registered scan: one point per particle, see `fitting.garments`), or with
`--cloud K` an unregistered one: K points per particle spread over the skirt's surface
(`fitting.garments.surface_points`), registered to the start's skirt by the fit. The fit
sews the skirt in the start fabric (the bend `--start` × the true one), then
`fitting.fit("garment", scan, garment=sewn, free=("bend",))`: every evaluation settles the
garment from the scan, tethered to it and the tethers loosened to 1 N/m³ (on the scan's
fold pattern, its turn on the body held), and the loss is the scan's robust
point-to-surface distances.

Outputs (written atomically): garment_fit.md and .json in --out (garment_fit_cloud.* with --cloud).

    .venv/bin/python experiments/garment_fit.py                        # skirt, 2 cm, ~3 min
    .venv/bin/python experiments/garment_fit.py --resolution 0.01         # ~20 min
    .venv/bin/python experiments/garment_fit.py --cloud 20                # an unregistered scan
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
from clothjax import garment
from fitting.garments import surface_points
from provenance import source_fingerprint, write_text  # experiments/provenance.py


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pattern", choices=list(garment.SHIPPED), default="skirt")
    p.add_argument("--fabric", default="cotton")
    p.add_argument("--resolution", type=float, default=0.02)
    p.add_argument("--start", type=float, default=3.0, help="the start bend, × the true one")
    p.add_argument("--noise", type=float, default=0.001, help="the scan's noise, m (each coordinate)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scan's noise")
    p.add_argument("--cloud", type=float, default=0.0,
                   help="an unregistered scan of this many points per particle over the surface (0: registered)")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    true = cj.named_fabrics()[args.fabric]
    start_fabric = true.replace(bend=args.start * true.bend)
    pattern = garment.shipped(args.pattern)
    t = time.perf_counter()
    truth = garment.sew(pattern, true, resolution=args.resolution)
    if args.cloud > 0:
        scan = surface_points(truth.positions, truth.mesh.cloth.faces, round(args.cloud * len(truth.positions)),
                              args.noise, seed=args.seed)
    else:
        scan = truth.positions + np.random.default_rng(args.seed).normal(0.0, args.noise, truth.positions.shape)
    print(time.strftime("%H:%M"), f"scan: {len(scan)} points, sewn in {time.perf_counter() - t:.0f} s",
          file=sys.stderr, flush=True)
    t = time.perf_counter()
    sewn = garment.sew(pattern, start_fabric, resolution=args.resolution)
    sew_seconds = time.perf_counter() - t
    apart = float(np.sqrt(np.mean(np.sum((sewn.positions - truth.positions) ** 2, 1))))
    print(time.strftime("%H:%M"), f"sewn in the start fabric in {sew_seconds:.0f} s, {1e3 * apart:.1f} mm RMS from "
          "the true skirt", file=sys.stderr, flush=True)
    t = time.perf_counter()
    result = fitting.fit("garment", scan, fabric=start_fabric, free=("bend",), garment=sewn, noise=args.noise,
                         progress=lambda r: print(json.dumps({k: v for k, v in r.items()
                                                              if isinstance(v, (int, float, str))}),
                                                  file=sys.stderr, flush=True))
    fit_seconds = time.perf_counter() - t
    fitted = float(result.fabric.bend[0] / true.bend[0])
    stderr = float(np.ravel(result.relative_stderr()["bend"])[0])
    summary = {"pattern": args.pattern, "fabric": args.fabric, "resolution_m": args.resolution,
               "particles": int(sewn.mesh.n_particles), "noise_m": args.noise, "seed": args.seed,
               "scan_points": int(len(scan)), "registered_scan": not args.cloud > 0,
               "start_factor": args.start, "start_drape_rms_from_truth_m": apart,
               "fitted_factor": fitted, "error": fitted - 1.0, "relative_stderr": stderr,
               "converged": bool(result.converged), "evaluations": int(result.n_evals), "message": result.message,
               "sew_seconds": round(sew_seconds, 1), "fit_seconds": round(fit_seconds, 1), **source_fingerprint()}
    name = "garment_fit_cloud" if args.cloud > 0 else "garment_fit"
    write_text(args.out / f"{name}.json", json.dumps(summary, indent=1))
    lines = [f"# A garment fit: the {args.pattern}'s bend from a scan ({args.fabric}, {args.resolution * 100:g} cm, "
             f"{summary['particles']} particles)", "",
             f"Scan: the {args.pattern} sewn in {args.fabric}, "
             + (f"{len(scan)} points spread over its surface (unregistered), " if args.cloud > 0 else "")
             + f"{1e3 * args.noise:g} mm noise on every {'point' if args.cloud > 0 else 'particle'}'s "
             f"coordinates (seed {args.seed}). Start: bend {args.start:g}× the true one, sewn in {sew_seconds:.0f} s, "
             f"{1e3 * apart:.1f} mm RMS from the true {args.pattern}.", "",
             "| fitted bend / true | error | reported standard error | converged | evaluations | fit time |",
             "|---|---|---|---|---|---|",
             f"| {fitted:.4f} | {100 * (fitted - 1):+.2f} % | {100 * stderr:.2f} % | {summary['converged']} | "
             f"{summary['evaluations']} | {fit_seconds:.0f} s |"]
    write_text(args.out / f"{name}.md", "\n".join(lines) + "\n")
    print(time.strftime("%H:%M"), "wrote", args.out / f"{name}.md", file=sys.stderr)


if __name__ == "__main__":
    main()
