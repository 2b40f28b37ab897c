"""The Cusick drape settled by clothjax and by MuJoCo's flex elasticity, timed in one run.

    python benchmarks/mujoco_cusick.py                 # cotton-like isotropic fabric, seed 0
    python benchmarks/mujoco_cusick.py --json --seed 3
    python benchmarks/mujoco_cusick.py --timestep 5e-3 --damping 10

Both simulators drape the same specimen: clothjax's 30 cm disc mesh (6 mm spacing, 2,142
particles) on an 18 cm support, the particles on the support held, the same particle
masses (areal density × each particle's rest area), the same start shape (`lab.cusick_start`
with the seed's ripple) and gravity.

- **clothjax**: `lab.cusick` (static equilibrium by Newton's method, default tolerance: every
  free particle's net force below 10⁻⁹ of its weight), and the reverse-mode gradient of the
  drape coefficient with respect to the bending rigidity through it (implicit function theorem).
- **MuJoCo** (`pip install mujoco`): `flexcomp type="direct"` with the same points and
  triangles, `elasticity young=E thickness=t poisson="0" elastic2d="both"` with t and E chosen
  so that E·t is the stretch stiffness and B = E t³/12 the bending rigidity, the held points
  pinned, a cylinder as the support, the `discrete` integrator (implicit, Newton solver), a
  mass-proportional velocity damping (the `--damping` rate, 1/s) to let it come to rest, and
  steps until max |v| < 1e-3 m/s. The points' masses are set to clothjax's particle masses
  after compilation (flexcomp gives every point the same mass).

The fabric is isotropic (MuJoCo's flex is): shear stiffness = stretch / 2, as Poisson 0 implies.
The defaults `--timestep 2e-2 --damping 5` were MuJoCo's fastest honest settle in a sweep here
(timestep 5e-3 … 0.5 s, damping 2 … 50 /s). Longer steps stop sooner, but there the velocity
test no longer means rest: at 0.1 s the cloth still moved 8.7 mm after "settling" (its DC
went from 0.753 to 0.720), at 0.2 s it stopped after 6 steps with DC 0.97. The benchmark
therefore runs 300 more steps after the stop and reports how far the cloth still moved
(`mujoco_remaining_move_m`; 1.1 mm with the defaults). Times exclude compilation (clothjax:
a warm-up call; MuJoCo: model compilation, reported separately). Fold positions, and often
their number, depend on the path to equilibrium, so the two drapes need not have the same
folds; `clothjax_from_mujoco_*` settles clothjax from MuJoCo's drape to compare the models on
one fold pattern.
"""

from __future__ import annotations

import argparse
import sys
import time

from _common import emit, peak_rss_mb, pin_cores, timed

if __name__ == "__main__":
    pin_cores(sys.argv)

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import clothjax as cj  # noqa: E402
from clothjax import lab  # noqa: E402

SPECIMEN, SUPPORT = 0.30, 0.18


def cusick_geometry(seed: int):
    """clothjax's Cusick cloth and scene for `seed` (the mesh rotation `lab.cusick` uses)."""
    return lab.cusick_scene(SPECIMEN, SUPPORT, None, lab.cusick_rotation(seed))


def shell(fabric: cj.Fabric) -> tuple[float, float]:
    """Thickness t (m) and Young's modulus E (Pa) of the Kirchhoff shell with Poisson 0
    whose stretch stiffness E·t and bending rigidity E t³ / 12 are the fabric's."""
    stretch, bend = float(fabric.stretch[0]), float(fabric.bend[0])
    t = (12.0 * bend / stretch) ** 0.5
    return t, stretch / t


def mujoco_model(cloth, scene, fabric: cj.Fabric, timestep: float):
    import mujoco

    uv, faces, held = np.asarray(cloth.uv), np.asarray(cloth.faces), np.asarray(scene.held)
    points = np.c_[uv, np.zeros(len(uv))]
    t, young = shell(fabric)
    margin = lab.CONTACT_MARGIN
    fmt = lambda a: " ".join(f"{v:.10g}" for v in np.ravel(a))
    xml = f"""<mujoco>
  <option timestep="{timestep}" integrator="discrete" solver="Newton" gravity="0 0 {-cj.GRAVITY}"/>
  <worldbody>
    <geom name="support" type="cylinder" size="{SUPPORT / 2 - margin} 0.01" pos="0 0 {-margin - 0.01}"/>
    <flexcomp name="cloth" type="direct" dim="2" radius="{margin}" mass="1"
              point="{fmt(points)}" element="{' '.join(map(str, faces.ravel()))}">
      <contact selfcollide="none"/>
      <edge equality="false"/>
      <elasticity young="{young}" thickness="{t}" poisson="0" elastic2d="both"/>
      <pin id="{' '.join(map(str, np.flatnonzero(held)))}"/>
    </flexcomp>
  </worldbody>
</mujoco>"""
    t0 = time.perf_counter()
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    free = np.flatnonzero(~held)
    bodies = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"cloth_{i}") for i in free])
    if np.any(bodies < 0):
        raise RuntimeError("unexpected flexcomp body names: MuJoCo's naming changed")
    mass = np.asarray(scene.mass(fabric))
    model.body_mass[bodies] = mass[free]
    mujoco.mj_setConst(model, data)
    return model, data, free, bodies, time.perf_counter() - t0


def mujoco_settle(model, data, free, bodies, start, rest, damping: float, max_time: float, tol: float = 1e-3):
    """Step from `start` until max |v| < tol m/s; returns (positions (N, 3), steps, seconds)."""
    import mujoco

    qadr = model.jnt_qposadr[model.body_jntadr[bodies]]
    for k in range(3):  # the three slide joints of a point, offsets from its reference position
        data.qpos[qadr + k] = start[free, k] - rest[free, k]
    data.qvel[:] = 0.0
    mujoco.mj_forward(model, data)
    decay = 1.0 / (1.0 + damping * model.opt.timestep)
    max_steps = int(max_time / model.opt.timestep)
    t0, step, speed = time.perf_counter(), 0, 0.0
    for step in range(1, max_steps + 1):
        mujoco.mj_step(model, data)
        data.qvel *= decay
        speed = float(np.max(np.abs(data.qvel)))
        if not np.isfinite(speed):
            raise RuntimeError("MuJoCo's drape blew up: lower --timestep")
        if speed < tol:
            break
    seconds = time.perf_counter() - t0
    return data.flexvert_xpos.copy(), step, seconds, step > 0 and speed < tol


def remaining_move(model, data, damping: float, steps: int = 300) -> float:
    """How far any point still moves in `steps` more damped steps, m: the check that the
    velocity test really meant rest."""
    import mujoco

    before = data.flexvert_xpos.copy()
    decay = 1.0 / (1.0 + damping * model.opt.timestep)
    for _ in range(steps):
        mujoco.mj_step(model, data)
        data.qvel *= decay
    return float(np.max(np.linalg.norm(data.flexvert_xpos - before, axis=1)))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--density", type=float, default=0.2, help="kg/m² (default 0.2)")
    p.add_argument("--stretch", type=float, default=4000.0, help="N/m (default 4000)")
    p.add_argument("--bend", type=float, default=1.3e-5, help="N·m (default 1.3e-5, cotton)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timestep", type=float, default=2e-2, help="MuJoCo step, s")
    p.add_argument("--damping", type=float, default=5.0, help="MuJoCo velocity damping rate, 1/s")
    p.add_argument("--max-time", type=float, default=30.0, help="MuJoCo: give up after this much simulated time, s")
    p.add_argument("--repeat", type=int, default=3, help="clothjax timing runs (median)")
    p.add_argument("--cores", type=int, default=1, help="CPUs for this process (both simulators), default 1")
    p.add_argument("--json", action="store_true", help="print one JSON line")
    args = p.parse_args(argv)
    for name in ("density", "stretch", "bend", "timestep", "damping", "max_time"):
        value = getattr(args, name)
        if not (np.isfinite(value) and value > 0):
            sys.exit(f"mujoco_cusick: --{name.replace('_', '-')} must be a positive number, got {value}")
    try:
        import mujoco  # noqa: F401
    except ImportError:
        sys.exit("mujoco_cusick: MuJoCo is not installed (pip install mujoco)")

    fabric = cj.Fabric(density=args.density, stretch=args.stretch, shear=args.stretch / 2, bend=args.bend)
    cloth, scene = cusick_geometry(args.seed)
    drape, settle_s, _ = timed(lambda: lab.cusick(fabric, seed=args.seed), args.repeat)
    grad = jax.grad(lambda b: lab.drape_coefficient(lab.cusick(fabric.replace(bend=b), seed=args.seed)))
    _, grad_s, _ = timed(lambda: grad(fabric.bend), args.repeat)

    model, data, free, bodies, compile_s = mujoco_model(cloth, scene, fabric, args.timestep)
    start = lab.cusick_start(cloth, SPECIMEN / 2, SUPPORT / 2, args.seed)
    rest = np.c_[np.asarray(cloth.uv), np.zeros(len(cloth.uv))]
    x_mj, steps_mj, mujoco_s, settled = mujoco_settle(model, data, free, bodies, start, rest, args.damping,
                                                      args.max_time)
    moved = remaining_move(model, data, args.damping)
    drape_mj = eqx.tree_at(lambda d: d.positions, drape, jnp.asarray(x_mj))
    from_mj = lab.cusick(fabric, seed=args.seed, start=jnp.asarray(x_mj), throw=False)

    t, young = shell(fabric)
    record = {
        "particles": int(scene.n_particles), "free_particles": int(len(free)), "cores": args.cores,
        "density": args.density, "stretch": args.stretch, "bend": args.bend,
        "shell_thickness_m": t, "young_Pa": young,
        "clothjax_settle_s": settle_s, "clothjax_newton_steps": int(drape.steps),
        "clothjax_gradient_s": grad_s, "clothjax_gradient_over_settle": grad_s / settle_s,
        "mujoco_settle_s": mujoco_s, "mujoco_steps": steps_mj, "mujoco_settled": bool(settled),
        "mujoco_remaining_move_m": moved,
        "mujoco_compile_s": compile_s, "mujoco_timestep": args.timestep, "mujoco_damping": args.damping,
        "ratio_settle": settle_s / mujoco_s,
        "clothjax_drape_coefficient": float(lab.drape_coefficient(drape)),
        "mujoco_drape_coefficient": float(lab.drape_coefficient(drape_mj)),
        "clothjax_nodes": lab.node_count(drape), "mujoco_nodes": lab.node_count(drape_mj),
        "clothjax_from_mujoco_drape_coefficient": float(lab.drape_coefficient(from_mj)),
        "clothjax_from_mujoco_nodes": lab.node_count(from_mj),
        "clothjax_from_mujoco_max_move_m": float(jnp.max(jnp.linalg.norm(from_mj.positions - x_mj, axis=1))),
        "peak_rss_mb": peak_rss_mb(),
    }
    emit(record, args.json)
    if not settled:
        sys.exit(f"mujoco_cusick: MuJoCo had not settled after {args.max_time} s of simulated time")


if __name__ == "__main__":
    main()
