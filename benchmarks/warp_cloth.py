"""NVIDIA Warp's cloth benchmark scene, run by clothjax and (when installed) by Warp itself.

    python benchmarks/warp_cloth.py --dim 64 --frames 60 --json
    python benchmarks/warp_cloth.py --dim 64 --frames 60 --grad --json
    python benchmarks/warp_cloth.py --dim 32 --frames 60 --dump final.npy
    python benchmarks/warp_cloth.py --dim 32 --frames 60 --batch 64 --json   # vmap over 64 fabrics

The scene is `warp/examples/benchmarks/benchmark_cloth.py` from the `warp-lang` package: a
dim × dim grid of 0.1 kg particles 0.1 m apart in the x–z plane, the two corners of row 0
held, stretch, shear and skip-one bend springs (k = 1000 N/m, dashpot 10 N·s/m) in Warp's
order, gravity −9.81 m/s² along y, semi-implicit Euler with 16 substeps per 1/60 s frame,
float32. clothjax runs it through its public API: `Springs` → `Scene.build(membrane=False)`
→ `simulate` with `SymplecticEuler` (diffrax), the code path users' dynamics take.

Timings exclude compilation (one untimed warm-up run of the same length). With Warp
installed (`pip install warp-lang`), its CPU kernels run the same frames; `--grad` also
times reverse mode through all frames: `jax.grad` for clothjax, `wp.Tape` for Warp (over
kernels that write one state array per substep, so that the tape is valid).
"""

from __future__ import annotations

import argparse
import sys
import time


from _common import emit, peak_rss_mb, pin_cores  # noqa: E402

if __name__ == "__main__":
    pin_cores(sys.argv)

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import clothjax as cj

FPS, SUBSTEPS = 60, 16
SPACING, MASS, STIFFNESS, DAMPING = 0.1, 0.1, 1000.0, 10.0
GRAVITY_Y = -9.81


def warp_grid(dim: int):
    """Warp's particles and springs: positions (N, 3), springs (E, 2) in Warp's order,
    rest lengths (E,), held mask (N,), triangles (F, 3)."""
    y, x = np.divmod(np.arange(dim * dim), dim)
    positions = np.stack([SPACING * x, np.zeros_like(x), SPACING * y], 1).astype(np.float64)
    g = lambda xx, yy: yy * dim + xx
    pairs = []
    for yy in range(dim):  # row springs (with bend and shear) particle by particle, as Warp does
        for xx in range(dim):
            i = g(xx, yy)
            if xx > 0:
                pairs.append((i, g(xx - 1, yy)))
            if xx > 1:
                pairs.append((i, g(xx - 2, yy)))
            if yy > 0 and xx < dim - 1:
                pairs.append((i, g(xx + 1, yy - 1)))
            if yy > 0 and xx > 0:
                pairs.append((i, g(xx - 1, yy - 1)))
    for xx in range(dim):  # then the column springs
        for yy in range(dim):
            i = g(xx, yy)
            if yy > 0:
                pairs.append((i, g(xx, yy - 1)))
            if yy > 1:
                pairs.append((i, g(xx, yy - 2)))
    pairs = np.array(pairs, np.int32)
    rest = np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1)
    held = np.zeros(dim * dim, bool)
    held[[0, dim - 1]] = True
    cx, cy = np.meshgrid(np.arange(1, dim), np.arange(1, dim))
    cx, cy = cx.ravel(), cy.ravel()
    faces = np.concatenate([np.stack([g(cx - 1, cy - 1), g(cx, cy - 1), g(cx, cy)], 1),
                            np.stack([g(cx - 1, cy - 1), g(cx, cy), g(cx - 1, cy)], 1)])
    return positions, pairs, rest, held, faces


def clothjax_scene(dim: int):
    """Warp's scene in clothjax, float32: (scene, fabric, springs (E, 2), rest (E,))."""
    positions, pairs, rest, held, faces = warp_grid(dim)
    # the flat pattern is the grid itself (u, v) = (x, z); masses are density × area
    cloth = cj.Cloth(positions[:, [0, 2]], faces)
    springs = cj.Springs(pairs, rest, STIFFNESS, DAMPING)
    scene = cj.Scene.build(cloth, positions=positions, held=held, springs=springs, membrane=False,
                           area=SPACING**2, gravity=(0.0, GRAVITY_Y, 0.0))
    # density × area = 0.1 kg; a spring net has no continuum stiffness (the values are unused)
    fabric = cj.Fabric(MASS / SPACING**2, 1.0, 1.0, 1.0, damping=0.0)
    to32 = lambda tree: jax.tree.map(lambda a: a.astype(jnp.float32) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)
    return scene.astype(jnp.float32), to32(fabric), pairs, rest


def clothjax_final(scene, fabric, frames: int):
    """Final positions (N, 3) after `frames` frames from rest."""
    traj = cj.simulate(scene, fabric, frames / FPS, dt=1.0 / (FPS * SUBSTEPS), max_steps=frames * SUBSTEPS + 4)
    return traj.positions[-1]


def timed(fn, *args):
    out = jax.block_until_ready(fn(*args))
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def run_clothjax(dim: int, frames: int, grad: bool) -> dict:
    scene, fabric, _, _ = clothjax_scene(dim)
    forward = jax.jit(clothjax_final, static_argnums=2)
    t0 = time.perf_counter()
    jax.block_until_ready(forward(scene, fabric, frames))
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    final = jax.block_until_ready(forward(scene, fabric, frames))
    seconds = time.perf_counter() - t0
    out = {"particles": dim * dim, "springs": int(scene.springs.index.shape[0]),
           "spring_layout": type(scene.springs).__name__, "ms_per_frame": 1e3 * seconds / frames,
           "compile_s": compile_s - seconds, "final": np.asarray(final)}
    if grad:
        def loss(stiffness):
            stiffer = eqx.tree_at(lambda s: s.springs.stiffness, scene, stiffness)
            return jnp.sum(clothjax_final(stiffer, fabric, frames))

        g = jax.jit(jax.grad(loss))
        k = scene.springs.stiffness
        t0 = time.perf_counter()
        jax.block_until_ready(g(k))
        grad_compile = time.perf_counter() - t0
        _, seconds = timed(g, k)
        out.update(grad_ms_per_frame=1e3 * seconds / frames, grad_compile_s=grad_compile - seconds)
    return out


def run_batch(dim: int, frames: int, batch: int) -> dict:
    """Per-cloth cost of `batch` fabrics (densities 1–2× Warp's) in one vmapped simulate,
    against one cloth at a time."""
    scene, fabric, _, _ = clothjax_scene(dim)
    scale = jnp.geomspace(1.0, 2.0, batch).astype(jnp.float32)  # lighter ones need smaller steps
    fabrics = jax.vmap(lambda s: eqx.tree_at(lambda f: f.density, fabric, fabric.density * s))(scale)
    batched = eqx.filter_jit(jax.vmap(clothjax_final, in_axes=(None, 0, None)))
    _, seconds = timed(batched, scene, fabrics, frames)
    single = eqx.filter_jit(clothjax_final)
    _, one = timed(single, scene, fabric, frames)
    per_cloth = 1e3 * seconds / frames / batch
    return {"batch": batch, "batch_ms_per_frame": 1e3 * seconds / frames, "batch_ms_per_cloth_frame": per_cloth,
            "single_ms_per_frame": 1e3 * one / frames, "batch_speedup": 1e3 * one / frames / per_cloth}


# ------------------------------------------------------------------------------ Warp itself
def run_warp(dim: int, frames: int, grad: bool) -> dict | None:
    try:
        import warp as wp
    except ImportError:
        return None
    wp.config.quiet = True
    wp.init()
    from warp.examples.benchmarks import benchmark_cloth_warp as bw

    positions, pairs, rest, held, _ = warp_grid(dim)
    n, e = len(positions), len(pairs)
    cloth = type("Cloth", (), dict(
        positions=positions.astype(np.float32), inv_masses=np.where(held, 0.0, 1.0 / MASS).astype(np.float32),
        spring_indices=pairs.reshape(-1).astype(np.int32), spring_lengths=rest.astype(np.float32),
        spring_stiffness=np.full(e, STIFFNESS, np.float32), spring_damping=np.full(e, DAMPING, np.float32),
        num_particles=n, num_springs=e))
    dt = 1.0 / FPS
    # warm-up (kernel compilation / load), then the timed frames from rest
    bw.WpIntegrator(cloth, "cpu").simulate(dt, SUBSTEPS)
    integrator = bw.WpIntegrator(cloth, "cpu")
    t0 = time.perf_counter()
    for _ in range(frames):
        final = integrator.simulate(dt, SUBSTEPS)
    out = {"ms_per_frame": 1e3 * (time.perf_counter() - t0) / frames, "final": np.array(final)}
    if grad:
        out["grad_ms_per_frame"] = _warp_tape_ms_per_frame(wp, bw, cloth, frames)
    return out


def _warp_tape_ms_per_frame(wp, bw, cloth, frames: int) -> float:
    """Forward + backward through `frames` frames with wp.Tape (one state array per substep)."""

    @wp.kernel
    def integrate(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), f: wp.array(dtype=wp.vec3),
                  w: wp.array(dtype=float), dt: float, x_out: wp.array(dtype=wp.vec3), v_out: wp.array(dtype=wp.vec3)):
        tid = wp.tid()
        g = wp.vec3()
        if w[tid] > 0.0:
            g = wp.vec3(0.0, GRAVITY_Y, 0.0)
        v1 = v[tid] + (f[tid] * w[tid] + g) * dt
        v_out[tid] = v1
        x_out[tid] = x[tid] + v1 * dt

    @wp.kernel
    def total(x: wp.array(dtype=wp.vec3), out: wp.array(dtype=float)):
        tid = wp.tid()
        p = x[tid]
        wp.atomic_add(out, 0, p[0] + p[1] + p[2])

    steps = frames * SUBSTEPS
    h = 1.0 / (FPS * SUBSTEPS)
    n = cloth.num_particles

    def run_once():
        stiffness = wp.array(cloth.spring_stiffness, dtype=float, requires_grad=True)
        index = wp.array(cloth.spring_indices, dtype=int)
        rest = wp.array(cloth.spring_lengths, dtype=float)
        damping = wp.array(cloth.spring_damping, dtype=float)
        inv_mass = wp.array(cloth.inv_masses, dtype=float)
        xs = [wp.array(cloth.positions, dtype=wp.vec3, requires_grad=True)]
        vs = [wp.zeros(n, dtype=wp.vec3, requires_grad=True)]
        for _ in range(steps):
            xs.append(wp.zeros(n, dtype=wp.vec3, requires_grad=True))
            vs.append(wp.zeros(n, dtype=wp.vec3, requires_grad=True))
        fs = [wp.zeros(n, dtype=wp.vec3, requires_grad=True) for _ in range(steps)]
        loss = wp.zeros(1, dtype=float, requires_grad=True)
        t0 = time.perf_counter()
        tape = wp.Tape()
        with tape:
            for s in range(steps):
                wp.launch(bw.eval_springs, dim=cloth.num_springs,
                          inputs=[xs[s], vs[s], index, rest, stiffness, damping, fs[s]])
                wp.launch(integrate, dim=n, inputs=[xs[s], vs[s], fs[s], inv_mass, h, xs[s + 1], vs[s + 1]])
            wp.launch(total, dim=n, inputs=[xs[-1], loss])
        tape.backward(loss)
        wp.synchronize()
        seconds = time.perf_counter() - t0
        assert np.all(np.isfinite(stiffness.grad.numpy()))
        return seconds

    run_once()  # compiles the kernels
    return 1e3 * run_once() / frames


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dim", type=int, default=64)
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--grad", action="store_true", help="also time reverse-mode gradients through the frames")
    p.add_argument("--json", action="store_true", help="print one JSON line")
    p.add_argument("--dump", metavar="FILE.npy", help="save clothjax's final positions (dim², 3)")
    p.add_argument("--no-warp", action="store_true", help="do not run Warp even if it is installed")
    p.add_argument("--cores", type=int, default=1, help="CPUs for this process (both simulators), default 1")
    p.add_argument("--batch", type=int, default=0, metavar="B",
                   help="instead: per-cloth throughput of B fabrics vmapped in one simulate vs one at a time")
    args = p.parse_args(argv)
    if args.dim < 3 or args.frames < 1:
        sys.exit("warp_cloth: need --dim >= 3 and --frames >= 1")

    if args.batch:
        record = {"dim": args.dim, "frames": args.frames, "cores": args.cores,
                  **run_batch(args.dim, args.frames, args.batch),
                  "peak_rss_mb": peak_rss_mb()}
        emit(record, args.json)
        return
    ours = run_clothjax(args.dim, args.frames, args.grad)
    record = {"dim": args.dim, "frames": args.frames, "cores": args.cores,
              **{k: v for k, v in ours.items() if k != "final"},
              "peak_rss_mb": peak_rss_mb()}
    if args.dump:
        np.save(args.dump, ours["final"])
    warp = None if args.no_warp else run_warp(args.dim, args.frames, args.grad)
    if warp is not None:
        record["warp_ms_per_frame"] = warp["ms_per_frame"]
        record["ratio_forward"] = ours["ms_per_frame"] / warp["ms_per_frame"]
        record["max_position_difference_m"] = float(np.max(np.linalg.norm(ours["final"] - warp["final"], axis=1)))
        if args.grad:
            record["warp_grad_ms_per_frame"] = warp["grad_ms_per_frame"]
            record["ratio_grad"] = ours["grad_ms_per_frame"] / warp["grad_ms_per_frame"]
    if args.grad:
        record["grad_over_forward"] = ours["grad_ms_per_frame"] / ours["ms_per_frame"]
    emit(record, args.json)


if __name__ == "__main__":
    main()
