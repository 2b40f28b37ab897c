"""Speed and accuracy of the lab scenes, as JSON (one object per line).

    python benchmarks/lab.py                 # cantilever + Cusick settle and gradient, elastica errors
    python benchmarks/lab.py --refinement    # also Cusick at 2x finer resolution (slow)

Times are wall-clock seconds on this machine after compilation (median of --repeat runs);
compile times are reported separately (first call minus a warm call).
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

import clothjax as cj
from clothjax import lab


def timed(fn, repeat):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    warm = statistics.median(runs)
    return out, warm, max(first - warm, 0.0)


def peak_rss_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def emit(record):
    print(json.dumps(record), flush=True)


def cantilever(repeat):
    gamma, length = 8.0, 0.15
    fabric = cj.Fabric(density=0.2, stretch=5000.0, shear=50.0, bend=0.2 * cj.GRAVITY * length**3 / gamma)
    drape, settle_s, compile_s = timed(lambda: lab.cantilever(fabric), repeat)
    grad = jax.grad(lambda b: lab.tip_drop(lab.cantilever(fabric.replace(bend=b))))
    _, grad_s, grad_compile_s = timed(lambda: grad(fabric.bend), repeat)
    emit({"scene": "cantilever", "particles": int(drape.positions.shape[0]), "gamma": gamma,
          "newton_steps": int(drape.steps), "settle_s": settle_s, "settle_compile_s": compile_s,
          "gradient_s": grad_s, "gradient_compile_s": grad_compile_s, "peak_rss_mb": peak_rss_mb()})


def elastica(resolution=None):
    errors = {}
    for gamma in (1.0, 2.0, 4.0, 8.0, 16.0, 30.0):
        fabric = cj.Fabric(density=0.2, stretch=5000.0, shear=50.0, bend=0.2 * cj.GRAVITY * 0.15**3 / gamma)
        angle = float(lab.chord_angle(lab.cantilever(fabric, resolution=resolution)))
        nodes = np.asarray(lab.heavy_elastica(jnp.asarray(gamma), n=2000))
        exact = float(np.degrees(np.arctan2(nodes[-1, 1], nodes[-1, 0])))
        errors[str(gamma)] = angle - exact
    emit({"scene": "cantilever-vs-heavy-elastica", "resolution_m": resolution or lab.CANTILEVER_SPACING,
          "chord_angle_error_deg": errors, "max_abs_error_deg": max(abs(e) for e in errors.values())})


def cusick(repeat, resolution=None, seeds=(0,), fabric_name="cotton", gradient=True):
    fabric = cj.named_fabrics()[fabric_name]
    for seed in seeds:
        drape, settle_s, compile_s = timed(lambda: lab.cusick(fabric, resolution=resolution, seed=seed), repeat)
        record = {"scene": "cusick", "fabric": fabric_name, "seed": seed,
                  "resolution_m": resolution or lab.CUSICK_SPACING,
                  "particles": int(drape.positions.shape[0]), "free_particles": int((~drape.held).sum()),
                  "newton_steps": int(drape.steps), "settle_s": settle_s, "settle_compile_s": compile_s,
                  "drape_coefficient": float(lab.drape_coefficient(drape)), "node_count": lab.node_count(drape)}
        if gradient:
            grad = jax.grad(lambda b: lab.drape_coefficient(lab.cusick(fabric.replace(bend=b), resolution=resolution,
                                                                         seed=seed)))
            _, grad_s, grad_compile_s = timed(lambda: grad(fabric.bend), repeat)
            record.update(gradient_s=grad_s, gradient_compile_s=grad_compile_s,
                          gradient_over_settle=grad_s / settle_s)
        record["peak_rss_mb"] = peak_rss_mb()
        emit(record)


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--refinement", action="store_true", help="Cusick at default and 2x finer resolution")
    p.add_argument("--seeds", default="0", help="Cusick seeds, comma separated")
    args = p.parse_args()
    seeds = tuple(int(s) for s in args.seeds.split(","))
    cantilever(args.repeat)
    elastica()
    cusick(args.repeat, seeds=seeds)
    if args.refinement:
        for seed in seeds:
            coarse = lab.cusick(cj.named_fabrics()["cotton"], seed=seed)
            fine = lab.cusick(cj.named_fabrics()["cotton"], resolution=lab.CUSICK_SPACING / 2, seed=seed,
                              max_steps=2000)
            emit({"scene": "cusick-refinement", "seed": seed,
                  "resolutions_m": [lab.CUSICK_SPACING, lab.CUSICK_SPACING / 2],
                  "drape_coefficient": [float(lab.drape_coefficient(coarse)), float(lab.drape_coefficient(fine))],
                  "node_count": [lab.node_count(coarse), lab.node_count(fine)],
                  "dc_difference": abs(float(lab.drape_coefficient(fine) - lab.drape_coefficient(coarse)))})


if __name__ == "__main__":
    main()
