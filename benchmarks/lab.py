"""Speed, memory and accuracy of the lab scenes, as JSON (one object per line).

    python benchmarks/lab.py                 # everything below but the slow items
    python benchmarks/lab.py --big           # also a vmapped batch of 64 Cusick drapes (slow)
    python benchmarks/lab.py --refinement    # also Cusick at 2x finer resolution (slow)
    python benchmarks/lab.py --only batch-cusick:8   # one item
    python benchmarks/lab.py --sheets        # also the sheet on a sphere (slow)

Items: cantilever and Cusick settle and gradient (Cusick also on an irregular disc,
`cusick-delaunay`); chord-angle errors against the heavy elastica on the grid and on
jittered Delaunay strips (`elastica-delaunay[:SEED]`, 5 and 2.5 mm); with --sheets, a 1 m
cotton sheet pinned on a 30 cm sphere (`sheet:SPACING[:SOLVER[:BENDING[:PRECONDITIONER]]]`, 10⁴ and 4·10⁴ particles); vmapped batches of 1, 8 and 64 fabrics (cantilever; Cusick 1 and 8, 64 with
--big) with their per-fabric time and throughput relative to one fabric at a time; a full
fit (a warp strip scan, free bend, from a 2.5x wrong start). Each item runs in its own
process, so its `peak_rss_mb` is its own peak resident memory (including JAX and its
compiled code).

Times are wall-clock seconds on this machine after compilation (median of --repeat runs);
compile times are reported separately (first call minus a warm call). The fit's time
includes compilation, as a user's first fit does.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import clothjax as cj
from clothjax import lab

from _common import emit, peak_rss_mb, timed


def cantilever(repeat):
    gamma, length = 8.0, 0.15
    fabric = cj.Fabric(density=0.2, stretch=5000.0, shear=50.0, bend=0.2 * cj.GRAVITY * length**3 / gamma)
    drape, settle_s, compile_s = timed(lambda: lab.cantilever(fabric), repeat)
    grad = jax.grad(lambda b: lab.tip_drop(lab.cantilever(fabric.replace(bend=b))))
    _, grad_s, grad_compile_s = timed(lambda: grad(fabric.bend), repeat)
    emit({"scene": "cantilever", "particles": int(drape.positions.shape[0]), "gamma": gamma,
          "newton_steps": int(drape.steps), "settle_s": settle_s, "settle_compile_s": compile_s,
          "gradient_s": grad_s, "gradient_compile_s": grad_compile_s, "peak_rss_mb": peak_rss_mb()})


def elastica(resolution=None, mesh="grid", mesh_seed=0):
    errors = {}
    for gamma in (1.0, 2.0, 4.0, 8.0, 16.0, 30.0):
        fabric = cj.Fabric(density=0.2, stretch=5000.0, shear=50.0, bend=0.2 * cj.GRAVITY * 0.15**3 / gamma)
        angle = float(lab.chord_angle(lab.cantilever(fabric, resolution=resolution, mesh=mesh, mesh_seed=mesh_seed)))
        nodes = np.asarray(lab.heavy_elastica(jnp.asarray(gamma), n=2000))
        exact = float(np.degrees(np.arctan2(nodes[-1, 1], nodes[-1, 0])))
        errors[str(gamma)] = angle - exact
    emit({"scene": "cantilever-vs-heavy-elastica", "mesh": mesh, "mesh_seed": mesh_seed,
          "resolution_m": resolution or lab.CANTILEVER_SPACING,
          "chord_angle_error_deg": errors, "max_abs_error_deg": max(abs(e) for e in errors.values())})


def sheet(spacing: float, solver: str, bending: str = "consistent", gradient: bool = True, preconditioner: str = "auto"):
    """A 1 m × 1 m cotton sheet pinned at its centre on top of a 30 cm-radius sphere.

    Settled once (too long to repeat): `settle_s` runs from the first Newton step to the end,
    `settle_incl_compile_s` from the call. The gradient is the implicit one of the settled
    drape (`settle(x0=drape, max_steps=0)`), timed warm. Progress goes to stderr."""
    cotton = cj.named_fabrics()["cotton"]
    cloth = cj.mesh.rectangle(1.0, 1.0, spacing)
    uv = cloth.uv - 0.5
    cloth = cj.Cloth(uv, cloth.faces)
    held = np.linalg.norm(uv, axis=1) < 1e-9
    sphere = cj.Sphere((0.0, 0.0, -0.3 - 5e-4), 0.3)
    t0 = time.perf_counter()
    scene = cj.Scene.build(cloth, held=held, colliders=(sphere,), solver=solver, bending=bending,
                           preconditioner=preconditioner)
    build_s = time.perf_counter() - t0
    first = []

    def progress(step, residual, energy, damping):
        now = time.perf_counter()
        first.append(now) if not first else None
        if int(step) % 25 == 0:
            print(f"  step {int(step)}: residual {float(residual):.3g} N  [{now - t0:.0f} s]", file=sys.stderr,
                  flush=True)

    t0 = time.perf_counter()
    drape = jax.block_until_ready(cj.settle(scene, cotton, max_steps=1000, throw=False, progress=progress))
    total = time.perf_counter() - t0
    record = {"scene": "sheet-on-sphere", "spacing_m": spacing, "solver": solver, "bending": bending,
              "preconditioner": "exact" if scene.bending_preconditioner is None else "structured",
              "particles": cloth.n_particles,
              "layout": type(scene.layout).__name__, "build_s": build_s, "newton_steps": int(drape.steps),
              "converged": bool(drape.converged), "settle_s": time.perf_counter() - first[0] if first else total,
              "settle_incl_compile_s": total}
    if gradient:
        x_star = drape.positions
        grad = jax.jit(jax.grad(lambda b: jnp.mean(
            cj.settle(scene, cotton.replace(bend=b), x_star, max_steps=0, throw=False).positions[:, 2])))
        _, grad_s, grad_compile_s = timed(lambda: grad(cotton.bend), 1)
        record.update(gradient_s=grad_s, gradient_compile_s=grad_compile_s,
                      gradient_over_settle=grad_s / record["settle_s"])
    record["peak_rss_mb"] = peak_rss_mb()
    emit(record)


def cusick(repeat, resolution=None, seeds=(0,), fabric_name="cotton", gradient=True, mesh="polar"):
    fabric = cj.named_fabrics()[fabric_name]
    for seed in seeds:
        drape, settle_s, compile_s = timed(lambda: lab.cusick(fabric, resolution=resolution, seed=seed, mesh=mesh),
                                           repeat)
        record = {"scene": "cusick", "mesh": mesh, "fabric": fabric_name, "seed": seed,
                  "resolution_m": resolution or lab.CUSICK_SPACING,
                  "particles": int(drape.positions.shape[0]), "free_particles": int((~drape.held).sum()),
                  "newton_steps": int(drape.steps), "settle_s": settle_s, "settle_compile_s": compile_s,
                  "drape_coefficient": float(lab.drape_coefficient(drape)), "node_count": lab.node_count(drape)}
        if gradient:
            grad = jax.grad(lambda b: lab.drape_coefficient(lab.cusick(fabric.replace(bend=b), resolution=resolution,
                                                                         seed=seed, mesh=mesh)))
            _, grad_s, grad_compile_s = timed(lambda: grad(fabric.bend), repeat)
            record.update(gradient_s=grad_s, gradient_compile_s=grad_compile_s,
                          gradient_over_settle=grad_s / settle_s)
        record["peak_rss_mb"] = peak_rss_mb()
        emit(record)


def fabric_batch(base: cj.Fabric, size: int) -> cj.Fabric:
    """`size` fabrics whose bending rigidities span ×0.7 … ×1.4 of `base`'s."""
    factors = np.geomspace(0.7, 1.4, size) if size > 1 else np.ones(1)
    return cj.Fabric.stack([base.replace(bend=base.bend * f) for f in factors])


def batch(scene: str, size: int, repeat: int):
    """A vmapped batch of `size` fabrics, against the same fabrics one at a time."""
    if scene == "cantilever":
        base = cj.Fabric(density=0.2, stretch=5000.0, shear=50.0, bend=1.6e-5)
        one = lambda f: lab.cantilever(f).positions
    else:
        base = cj.named_fabrics()["cotton"]
        one = lambda f: lab.cusick(f).positions
    fabrics = fabric_batch(base, size)
    many = jax.jit(jax.vmap(one))
    _, batch_s, compile_s = timed(lambda: many(fabrics), repeat)
    singles = [jax.tree.map(lambda a: a[i], fabrics) for i in range(size)]
    _, loop_s, _ = timed(lambda: [one(f) for f in singles], max(1, repeat // 2))
    emit({"scene": f"batch-{scene}", "batch": size, "batch_s": batch_s, "per_fabric_s": batch_s / size,
          "one_at_a_time_s": loop_s, "throughput_vs_one_at_a_time": loop_s / batch_s,
          "compile_s": compile_s, "peak_rss_mb": peak_rss_mb()})


def fit_cantilever():
    """A full fit as a user runs it: a warp strip scan, free bend, from a 2.5× wrong start."""
    import fitting
    from fitting.examples import reference_strip, strip_scan

    cotton = cj.named_fabrics()["cotton"]
    scan = strip_scan(reference_strip(cotton, direction="warp"), np.random.default_rng(0), outliers=0)
    t0 = time.perf_counter()
    result = fitting.fit("cantilever", scan, fabric=cotton.replace(bend=cotton.bend * 2.5), free=("bend",))
    emit({"scene": "fit-cantilever", "free": ["bend"], "seconds_incl_compile": time.perf_counter() - t0,
          "n_evals": result.n_evals, "converged": bool(result.converged),
          "bend_relative_error": float(result.values["bend"][0] / cotton.bend[0] - 1),
          "peak_rss_mb": peak_rss_mb()})


def refinement():
    for seed in (0,):
        coarse = lab.cusick(cj.named_fabrics()["cotton"], seed=seed)
        fine = lab.cusick(cj.named_fabrics()["cotton"], resolution=lab.CUSICK_SPACING / 2, seed=seed,
                          max_steps=2000)
        emit({"scene": "cusick-refinement", "seed": seed,
              "resolutions_m": [lab.CUSICK_SPACING, lab.CUSICK_SPACING / 2],
              "drape_coefficient": [float(lab.drape_coefficient(coarse)), float(lab.drape_coefficient(fine))],
              "node_count": [lab.node_count(coarse), lab.node_count(fine)],
              "dc_difference": abs(float(lab.drape_coefficient(fine) - lab.drape_coefficient(coarse))),
              "peak_rss_mb": peak_rss_mb()})


def run_item(item: str, args) -> None:
    name, _, size = item.partition(":")
    if name == "cantilever":
        cantilever(args.repeat)
    elif name == "elastica":
        elastica()
    elif name == "elastica-delaunay":
        for resolution in (0.005, 0.0025):
            elastica(resolution, mesh="delaunay", mesh_seed=int(size or 0))
    elif name in ("cusick", "cusick-delaunay"):
        cusick(args.repeat, seeds=tuple(int(s) for s in args.seeds.split(",")),
               mesh="delaunay" if name == "cusick-delaunay" else "polar")
    elif name == "sheet":  # sheet:SPACING[:SOLVER[:BENDING[:PRECONDITIONER]]], e.g. sheet:0.01:sparse::exact
        spacing, solver, bending, preconditioner = (size.split(":") + ["", "", "", ""])[:4]
        sheet(float(spacing or 0.01), solver or "auto", bending or "consistent", preconditioner=preconditioner or "auto")
    elif name in ("batch-cantilever", "batch-cusick"):
        batch(name.removeprefix("batch-"), int(size or 1), args.repeat)
    elif name == "fit-cantilever":
        fit_cantilever()
    elif name == "refinement":
        refinement()
    else:
        sys.exit(f"lab.py: unknown item {item!r}")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--big", action="store_true", help="also a vmapped batch of 64 Cusick drapes")
    p.add_argument("--refinement", action="store_true", help="also Cusick at 2x finer resolution")
    p.add_argument("--seeds", default="0", help="Cusick seeds, comma separated")
    p.add_argument("--sheets", action="store_true", help="also the 1 m sheet on a sphere at 1 and 0.5 cm (slow)")
    p.add_argument("--only", metavar="ITEM", help="run one item in this process (e.g. cusick, batch-cusick:8)")
    args = p.parse_args()
    if args.only:
        run_item(args.only, args)
        return
    items = ["cantilever", "elastica", "elastica-delaunay", "cusick", "cusick-delaunay", "batch-cantilever:1", "batch-cantilever:8",
             "batch-cantilever:64", "batch-cusick:1", "batch-cusick:8", "fit-cantilever"]
    items += ["batch-cusick:64"] if args.big else []
    items += ["refinement"] if args.refinement else []
    items += ["sheet:0.01:sparse", "sheet:0.005:sparse"] + (["sheet:0.01:banded"] if args.big else []) \
        if args.sheets else []
    failed = []
    for item in items:
        command = [sys.executable, __file__, "--only", item, "--repeat", str(args.repeat), "--seeds", args.seeds]
        if subprocess.run(command).returncode != 0:
            failed.append(item)
    if failed:
        sys.exit(f"lab.py: failed: {', '.join(failed)}")


if __name__ == "__main__":
    main()
