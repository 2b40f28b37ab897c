"""The gradient of a garment-shape loss with respect to the fabric, against central differences.

Issue 15's gradient goal ("within 2 %, on the same fold branch: continue the perturbed
solves from the base drape"). A garment is sewn onto the mannequin (`garment.sew`); a
synthetic scan is the same garment settled in a stiffer, heavier fabric (continued from
the sewn drape, so on its fold branch) with 1 mm of noise on every particle; the loss is
the mean squared distance of the garment's particles to the scan's (a registered scan),
m². Its gradient with respect to every fabric parameter (bend warp and weft, stretch warp
and weft, shear, density) comes from one implicit-function solve through the sewn drape
(`settle(sewn.scene, fabric, sewn.positions, max_steps=0)`); each central difference
takes two solves from the sewn drape at ±`--step` relative.

Outputs (written atomically): garment_gradient.md and .json in --out.

    .venv/bin/python experiments/garment_gradient.py                         # skirt, 2 cm, ~3 min
    .venv/bin/python experiments/garment_gradient.py --pattern shirt --resolution 0.01
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import clothjax as cj
from clothjax import garment
from provenance import source_fingerprint, write_text  # experiments/provenance.py

PARAMETERS = (("bend", 0, "bend warp (N·m)"), ("bend", 1, "bend weft (N·m)"), ("stretch", 0, "stretch warp (N/m)"),
              ("stretch", 1, "stretch weft (N/m)"), ("shear", None, "shear (N/m)"), ("density", None, "density (kg/m²)"))


def _with(fabric, name, index, value):
    leaf = getattr(fabric, name)
    return fabric.replace(**{name: value if index is None else leaf.at[index].set(value)})


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pattern", choices=list(garment.SHIPPED), default="skirt")
    p.add_argument("--fabric", default="cotton")
    p.add_argument("--resolution", type=float, default=0.02)
    p.add_argument("--step", type=float, default=0.01, help="relative step of the central differences")
    p.add_argument("--noise", type=float, default=0.001, help="the scan's noise, m (each coordinate)")
    p.add_argument("--max-steps", type=int, default=3000)
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "out")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    fabric = cj.named_fabrics()[args.fabric]
    start = time.perf_counter()
    sewn = garment.sew(garment.shipped(args.pattern), fabric, resolution=args.resolution)
    sew_seconds = time.perf_counter() - start
    x_base = jnp.asarray(sewn.positions)
    target = fabric.replace(bend=1.5 * fabric.bend, density=1.2 * fabric.density)
    scan = np.asarray(cj.settle(sewn.scene, target, x_base, max_steps=args.max_steps).positions)
    scan = jnp.asarray(scan + np.random.default_rng(0).normal(0.0, args.noise, scan.shape))

    def loss(f, steps):
        x = cj.settle(sewn.scene, f, x_base, max_steps=steps).positions
        return jnp.mean(jnp.sum((x - scan) ** 2, axis=1))

    t = time.perf_counter()
    grad = jax.grad(lambda f: loss(f, 0))(fabric)
    grad_seconds = time.perf_counter() - t
    records = []
    for name, index, label in PARAMETERS:
        leaf = getattr(fabric, name)
        value = leaf if index is None else leaf[index]
        h = args.step * value
        t = time.perf_counter()
        up = float(loss(_with(fabric, name, index, value + h), args.max_steps))
        down = float(loss(_with(fabric, name, index, value - h), args.max_steps))
        fd = (up - down) / (2 * float(h))
        g = getattr(grad, name)
        g = float(g if index is None else g[index])
        records.append({"parameter": label, "value": float(value), "ift": g, "central_difference": fd,
                        "relative_error": abs(g - fd) / max(abs(fd), 1e-300),
                        "seconds": round(time.perf_counter() - t, 1)})
        print(json.dumps(records[-1]), file=sys.stderr, flush=True)
    summary = {"pattern": args.pattern, "fabric": args.fabric, "resolution_m": args.resolution,
               "particles": int(sewn.mesh.n_particles), "newton_steps_sewing": int(sewn.steps),
               "coarse_newton_steps": int(sewn.coarse_steps), "sew_seconds": round(sew_seconds, 1),
               "gradient_seconds": round(grad_seconds, 1), "step": args.step, "noise_m": args.noise,
               "loss_m2": float(loss(fabric, 0)),
               "largest_relative_error": max(r["relative_error"] for r in records), **source_fingerprint()}
    write_text(args.out / "garment_gradient.json", json.dumps({"summary": summary, "records": records}, indent=1))
    lines = [f"# Gradient of a garment-shape loss: the {args.pattern} ({args.fabric}, {args.resolution * 100:g} cm, "
             f"{summary['particles']} particles)", "",
             f"Loss: mean squared distance to a scan (the {args.pattern} settled at 1.5× bend and 1.2× density from "
             f"the sewn drape, {1e3 * args.noise:g} mm noise), {summary['loss_m2']:.3e} m². Sewn in "
             f"{summary['sew_seconds']} s; the implicit gradient (all parameters at once) in "
             f"{summary['gradient_seconds']} s; central differences at ±{100 * args.step:g} %, each solve continued "
             "from the sewn drape.", "",
             "| parameter | value | implicit gradient | central difference | relative error |", "|---|---|---|---|---|"]
    for r in records:
        lines.append(f"| {r['parameter']} | {r['value']:.4g} | {r['ift']:.6e} | {r['central_difference']:.6e} | "
                     f"{100 * r['relative_error']:.3f} % |")
    write_text(args.out / "garment_gradient.md", "\n".join(lines) + "\n")
    print(time.strftime("%H:%M"), "wrote", args.out / "garment_gradient.md", file=sys.stderr)


if __name__ == "__main__":
    main()
