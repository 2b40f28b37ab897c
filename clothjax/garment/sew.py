"""Sewing: the placed panels and their seams as a `Scene` (the seed paper's 2D → 3D step).

The seam force is the seed paper's penalty f_penalty: each pair of matched seam particles
is joined by a spring of zero rest length, ½ k |x_a − x_b|², whose constant is the seam
stiffness (N/m per metre of seam, i.e. N/m²) times the length of seam the pair stands for,
so the pull along a seam is the same at any mesh resolution. Settling the scene
(`clothjax.settle`) with the body's colliders draws the flat panels together around the
body and drapes the garment in the same solve: f = f_grav + f_elast(X) + f_penalty(X).
"""

from __future__ import annotations

import contextlib
import functools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import equinox as eqx
import jax
import numpy as np

from ..collision import crossings
from ..contact import compiled_distance
from ..elements import Springs
from ..fabric import GRAVITY
from ..scene import Scene
from .arrange import arrange
from .meshing import GarmentMesh, mesh_pattern, transfer
from .pattern import Pattern, PatternError

SEAM_STIFFNESS = 3e4
"""Default seam stiffness, N/m²: a 1 cm stretch of seam pulls with 3 N per 1 cm of gap (far
stiffer than gravity on a garment, softer than the fabric's membrane). Measured: GarmentCode's
flare skirt sewn onto the mannequin keeps a largest gap of 1.4 mm (3.8 mm at 1e4 N/m², where
the eased waistband seam holds the membrane's push), in 321 Newton steps (373 at 1e4)."""


SEAM_TOLERANCE = 1e-3
"""Widest seam gap that sewing leaves, m. Where the membrane pulls hard on a seam (the
corners where three or four seams meet: underarms, the waist's side seams) the penalty at
`SEAM_STIFFNESS` holds a gap of 3–5 mm at 1 cm spacing; sewing then stiffens the seams (and
the body's contact, which they pull the garment against) `SEAM_STIFFENING`-fold and settles
again from where the garment is, at most `SEAM_ROUNDS` times, as a tailor pulls a stitch
tight after the fabric has found its place."""

SEAM_STIFFENING = 10.0
SEAM_ROUNDS = 2

COARSE_SPACING = 0.02
"""Spacing (m) a garment is sewn at first when it is to be draped at half that or finer
(`sew`'s `coarse`). Most Newton steps of sewing go to drawing the panels together and
forming the folds; on a 2 cm mesh a step costs about a tenth of a 1 cm step, and the 1 cm
solve that starts from the sewn coarse garment takes 40–60 % of the steps of sewing it from
flat. Measured on the shipped garments at 1 cm (`benchmarks/garments.py`: a new process
on an empty compiled-program cache each; Newton steps coarse + fine): skirt 168 s (261 +
181) against 295 s (414) from flat, shirt 183 s (223 + 158) against 209 s (263), dress
232 s (198 + 180) against 258 s (289), with the same or smaller seam gaps. A 3 cm start
was quicker for the skirt and shirt but slower for the dress (its bodice's narrow strips
are one triangle wide there)."""

FRICTION_ROUND = 40
"""Newton steps between anchorings of the body's friction while sewing (`sew`'s
`friction`): friction is lagged (`clothjax.Friction`), so a settle holds the particles
touching the body where it started; sewn from its placement, a garment settles in rounds of
at most this many steps, each anchoring the cloth that reached the body since the last.
Without friction, the skirt with bending seams sewn at 2 cm turned 31° about the waist in
898 Newton steps (201 with free seams); with it, the 1 cm skirt took 180 coarse + 97 fine
steps (`benchmarks/garments.py`, 2026-12-22)."""

MAX_MOVE = 0.01
"""Default farthest move of a particle in one Newton step while sewing, m: less than half
the thinnest body part (an arm or a leg, ~6 cm across), so no step tunnels through one."""


def seam_springs(mesh: GarmentMesh, stiffness: float = SEAM_STIFFNESS) -> Springs:
    """The seams as zero-length springs (the seam penalty), N/m per pair."""
    if not (np.isfinite(stiffness) and stiffness > 0):
        raise ValueError(f"seam stiffness must be a positive number of N/m², got {stiffness}")
    return Springs(mesh.seams, 0.0, stiffness * mesh.seam_length)


def garment_scene(mesh: GarmentMesh, *, colliders=(), held=None, positions=None,
                  seam_stiffness: float = SEAM_STIFFNESS, gravity=(0.0, 0.0, -GRAVITY),
                  solver: str = "sparse", **build) -> Scene:
    """The garment ready to sew and drape: its panels placed as in the pattern (or at
    `positions`, (N, 3) m), the seams (and the folds' joins) as zero-length springs, the
    folds' creases (`Creases`), the body as `colliders`.

    Other keyword arguments go to `Scene.build` (contact stiffness and margin, ...)."""
    springs = seam_springs(mesh, seam_stiffness) if len(mesh.seams) else None
    x0 = mesh.positions if positions is None else positions
    return Scene.build(mesh.cloth, positions=x0, held=held, colliders=tuple(colliders), springs=springs,
                       creases=mesh.creases,
                       gravity=gravity, solver=solver, **build)


def body_and_mesh(body=None, *, spacing: float = 0.01):
    """The body as a collider and as a closed mesh (for output and pictures), z up, m.

    `body`: None (the built-in `Mannequin` at its defaults), a `Mannequin`, or a mesh
    (`trimesh.Trimesh` from `load_body`), whose signed distance is sampled every `spacing` m."""
    collider, skin = _body(body, spacing)
    return collider, skin()


def _body(body, spacing: float):
    """`body_and_mesh`'s (collider, a function of no arguments that makes the skin): the
    mannequin's skin, a sampled isosurface (~1.8 s at 1.5 cm), is only needed for the
    output, so `sew` makes it in another thread during the solve."""
    from .body import body_collider
    from .mannequin import Mannequin

    if body is None:
        body = Mannequin.make()
    if isinstance(body, Mannequin):
        # The formula, not `Mannequin.to_grid`: the grid compiles and runs quicker, but sewn
        # on it the 3 cm skirt's garment fit from the shell found 1.66 × the bend and the
        # 2 cm fit's error exceeded 3 σ (2026-12-25; not yet analysed)
        return body, functools.partial(body.to_trimesh, max(spacing, 0.015))
    return body_collider(body, spacing=spacing), lambda: body


@dataclass(frozen=True, eq=False)
class SewnGarment:
    """A garment sewn and draped on a body (`sew`).

    Attributes:
        name: the pattern's name.
        mesh: the meshed pattern (particles, triangles, panels, seams).
        positions: (N, 3) the settled particles, m (z up).
        fabric: the fabric it was sewn in.
        body: the body's collider; body_vertices (V, 3) m and body_faces (F, 3): its skin.
        steps, residual, converged: the solver's statistics on `mesh` (residual: largest
            force, N).
        coarse_steps: Newton steps of the coarse mesh's sewing first (`sew`'s `coarse`), or 0.
        seconds: wall time of meshing, compiling and solving, s.
        seam_stiffness: the seams' stiffness at the end of sewing, N/m² (see `SEAM_TOLERANCE`).
        scene: the `Scene` the garment settled in last (its seams and contact as tightened):
            `clothjax.settle(sewn.scene, fabric, sewn.positions)` continues from the sewn
            drape on its fold branch, and its positions are differentiable in the fabric
            (a garment-shape loss's gradient; `max_steps=0` for the gradient alone).
    """

    name: str
    mesh: GarmentMesh
    positions: np.ndarray
    fabric: object
    body: object
    body_vertices: np.ndarray
    body_faces: np.ndarray
    steps: int
    residual: float
    converged: bool
    seconds: float
    seam_stiffness: float = SEAM_STIFFNESS
    coarse_steps: int = 0
    scene: Scene | None = None

    def seam_gaps(self) -> np.ndarray:
        """(S,) distance between the two particles of each seam pair, m."""
        return self.mesh.seam_gaps(self.positions)

    def layer_crossings(self) -> int:
        """How many mesh edges pierce a triangle of the garment that does not touch them
        (a seam's two particles count as one point)."""
        return int(len(crossings(self.positions, self.mesh.cloth.faces, self.mesh.seams)))

    def depth_inside(self) -> np.ndarray:
        """(N,) how deep each particle is inside the body, m (0 outside)."""
        return np.maximum(-np.asarray(compiled_distance(self.body, self.positions)), 0.0)

    def report(self) -> dict:
        """The quality figures: largest seam gap (m), share of particles more than 2 mm
        inside the body, mesh edges that pierce a layer of the garment (`crossings`: 0 when
        no layer passes through another), particles, Newton steps, seconds."""
        return dict(self._report)

    @functools.cached_property
    def _report(self) -> dict:
        # measured once (the body's distance and the crossings take ~2 s at 1 cm): `save`
        # writes it and the command line prints it
        gaps = self.seam_gaps()
        return {"particles": int(self.mesh.n_particles), "largest_seam_gap_m": float(gaps.max()) if len(gaps) else 0.0,
                "inside_2mm_fraction": float(np.mean(self.depth_inside() > 2e-3)),
                "layer_crossings": self.layer_crossings(),
                "newton_steps": int(self.steps), "coarse_newton_steps": int(self.coarse_steps),
                "converged": bool(self.converged), "seconds": float(self.seconds),
                "seam_stiffness_N_per_m2": float(self.seam_stiffness)}

    def save(self, folder: str | os.PathLike) -> list[Path]:
        """Write `<name>.h5`, `<name>.obj` and `<name>.png` into `folder` (see the README's
        "Garments" section for the HDF5 layout). Each is written under a temporary name and
        renamed only once all three are complete: a failure leaves none of them."""
        import h5py
        import trimesh

        from .. import __version__
        from ..drape import atomic_path, fabric_attributes
        from ..render import render_garment

        folder = Path(folder)
        if not folder.is_dir():
            raise FileNotFoundError(f"output folder {folder} does not exist")
        paths = [folder / f"{self.name}{suffix}" for suffix in (".h5", ".obj", ".png")]
        faces = np.asarray(self.mesh.cloth.faces)
        report = self.report()
        with contextlib.ExitStack() as stack:
            h5, obj, png = (stack.enter_context(atomic_path(p)) for p in paths)
            with h5py.File(h5, "w") as f:
                f.create_dataset("positions", data=self.positions)
                f.create_dataset("faces", data=faces)
                f.create_dataset("uv", data=np.asarray(self.mesh.cloth.uv))
                f.create_dataset("panel", data=self.mesh.panel)
                f.create_dataset("seams", data=self.mesh.seams)
                f.create_dataset("body_vertices", data=self.body_vertices)
                f.create_dataset("body_faces", data=self.body_faces)
                f.attrs["clothjax_version"] = __version__
                f.attrs["kind"] = "garment"
                f.attrs["name"] = self.name
                f.attrs["units"] = "SI: m, kg/m^2, N/m, N*m"
                f.attrs["panel_names"] = np.array(self.mesh.panel_names, dtype=h5py.string_dtype())
                for key, value in fabric_attributes(self.fabric).items():
                    f.attrs[f"fabric/{key}"] = value
                for key, value in report.items():
                    f.attrs[f"solver/{key}"] = value
            trimesh.Trimesh(self.positions, faces, process=False).export(obj, file_type="obj")
            render_garment(self, png, report)
        return paths


def sew(pattern: Pattern, fabric, *, body=None, resolution: float = 0.01, seam_stiffness: float = SEAM_STIFFNESS,
        seam_tolerance: float = SEAM_TOLERANCE, max_steps: int = 3000, max_move: float | None = MAX_MOVE,
        self_collision: float | None = None, coarse: float | None = COARSE_SPACING, wrap: bool = False,
        friction: float | None = None, seam_bending: bool = False, symmetric: bool = False,
        progress=None) -> SewnGarment:
    """Sew a pattern onto a body and drape it: the seed paper's 2D → 3D step in one solve.

    The panels start where the pattern places them (flat, or rolled onto cylinders around
    the body; unplaced panels are arranged first, `arrange`); the seams' zero-length springs
    pull them together around the body while gravity and the body's contact act, and the
    garment settles (`clothjax.settle`) into its static drape. At 1 cm and finer this is
    done on a `coarse` mesh first, and the fine mesh settles from that drape.

    Args:
        pattern: the sewing pattern (e.g. `read_garmentcode(...)` or `library.shipped(...)`).
        fabric: the `Fabric` (one for every panel).
        body: see `body_and_mesh` (default: the built-in mannequin).
        resolution: particle spacing, m.
        seam_stiffness: the seams' penalty at first, N/m² (`SEAM_STIFFNESS`).
        seam_tolerance: the widest seam gap to leave, m: while one is wider, the seams are
            stiffened and the garment settled again (see `SEAM_TOLERANCE`).
        max_steps: Newton steps at most in each settle (the first and each tightening).
        max_move: the farthest a particle moves in one Newton step, m (`settle`'s): the seams
            pull with hundreds of newtons at first, and unchecked steps carry panels
            through the arms and torso.
        self_collision: the fabric's thickness (m) to keep the garment's layers apart by
            (`clothjax.SelfCollision`, its candidates reaching 2 × max_move beyond it), or
            None for none.
        coarse: a coarser spacing (m) to sew at first (`COARSE_SPACING`), or None: the
            garment is sewn, tightened and draped on that mesh, carried onto the
            `resolution` mesh (`meshing.transfer`) and settled there with the tightened
            seams, so the fine solve starts sewn (the built-in mannequin is its sampled
            distance there, `COARSE_BODY_SPACING`). Used only where it is at least 2 ×
            `resolution` (a mesh less than twice as coarse saves less than its compile)
            and the pattern can be meshed at it (else the fine mesh is sewn from flat).
        wrap: roll every placed panel onto a cylinder around a body part first, the one
            its name says, else the nearest (`arrange(..., wrap=True)`), `arrange.OFFSET`
            from the skin.
        friction: the body's friction coefficient μ on the garment (`clothjax.Friction`,
            e.g. `FRICTION`; sewn from the placement, the cloth that reached the body is
            anchored every `FRICTION_ROUND` Newton steps), or None (the default):
            frictionless, the garment free to turn about the body. Off by default: with it a
            drape depends on its history, and a garment fit started from a drape sewn in
            another fabric is held near that drape (the 3 cm skirt's fit found 0.66 × the
            bend; see the README).
        seam_bending: the seams bend like the cloth (`mesh_pattern`'s `seam_bending`; use
            it with friction: without, the skirt turns about the waist), or (False, the
            default) are free hinges.
        symmetric: mesh symmetric panels symmetrically and congruent ones alike
            (`mesh_pattern`'s `symmetric`). Off by default: a symmetric pattern on the
            symmetric mannequin then sews symmetric (Triangle's meshes make it turn about
            the body by a few degrees, and the 1 cm skirt's fine solve took 201 steps,
            against 77), but the symmetric drape is one of many within 10⁻⁴ J of each
            other, and the skirt's garment fits and its gradient check, measured on the
            default meshes, do not hold on it (see the README).
        progress: optional callback(step, residual_N, energy_J, damping).

    Raises `PatternError` for a pattern that cannot be sewn, `RuntimeError` (saying what to
    change) if the solve diverges or does not settle."""
    import time

    if not (np.isfinite(seam_tolerance) and seam_tolerance > 0):
        raise ValueError(f"seam tolerance must be a positive length in metres, got {seam_tolerance}")
    if coarse is not None and not (np.isfinite(coarse) and coarse > 0):
        raise ValueError(f"the coarse spacing must be a positive length in metres, got {coarse}")
    start = time.perf_counter()
    pattern = arrange(pattern, body, wrap=wrap)  # the pattern itself if nothing is to arrange
    collider, make_skin = _body(body, min(resolution, 0.01))
    mesh = mesh_pattern(pattern, resolution, seam_bending=seam_bending, symmetric=symmetric)
    options = dict(seam_stiffness=seam_stiffness, seam_tolerance=seam_tolerance, max_steps=max_steps,
                   max_move=max_move, self_collision=self_collision, friction=friction, progress=progress)
    mesh_c, x0, coarse_steps, tightened, fine = None, None, 0, 0, {}
    if coarse is not None and coarse >= 2.0 * resolution:
        try:
            mesh_c = mesh_pattern(pattern, coarse, seam_bending=seam_bending, symmetric=symmetric)
        except PatternError:
            pass  # a part narrower than the coarse spacing: the fine mesh is sewn from flat
    # Work the solve does not wait for runs in a second thread, one task after another:
    # XLA compiles on one core and the solve leaves the other mostly idle. With a coarse
    # mesh, first the fine mesh's scene and solver's compile (the two solvers' compiles
    # took ~25 s of the 1 cm skirt's 60–70 s one after the other); then the body's skin
    # and the body distance's compile for the report (`depth_inside`, ~0.8 s).
    # Leaving the block waits for them, also on an error: a process that ends while XLA
    # compiles in a thread may abort.
    with ThreadPoolExecutor(max_workers=1) as helper:
        prepared = None if mesh_c is None else helper.submit(_prepare, fine, mesh, fabric, collider, **options)
        later = [helper.submit(make_skin), helper.submit(compiled_distance, collider, np.zeros((mesh.n_particles, 3)))]
        try:
            if mesh_c is not None:
                # the coarse garment is sewn tight, and the fine one starts at that stiffness:
                # it starts sewn, so the stiff seams pull it nowhere
                xc, coarse_steps, _, tightened, _ = _settle_sewn(mesh_c, fabric, _coarse_body(collider), None,
                                                                 **options)
                x0 = transfer(mesh_c, xc, mesh)
                prepared.result()
            x, steps, eq, tightening, scene = _settle_sewn(mesh, fabric, collider, x0, tightened=tightened,
                                                           scene=fine.get("scene"), **options)
        except BaseException:
            for task in later:  # a failed sewing needs neither (a task already running is waited for)
                task.cancel()
            raise
        skin = later[0].result()
    return SewnGarment(pattern.name, mesh, x, fabric, collider, np.asarray(skin.vertices),
                       np.asarray(skin.faces), steps, float(eq.residual), bool(eq.converged),
                       time.perf_counter() - start, seam_stiffness * SEAM_STIFFENING**tightening, coarse_steps,
                       scene)


COARSE_BODY_SPACING = 0.01
"""Spacing (m) of the sampled distance (`Mannequin.to_grid`) the built-in mannequin is
replaced by while the coarse mesh sews (`sew`'s `coarse`); the fine mesh settles against
its formula. The coarse garment is only the fine one's start, and the formula is most of the
coarse solver's compile. The 1 cm symmetric skirt (2026-12-25, runs alternated) sewed in
40.0 and 40.9 s against 47.6 and 51.8 s with the formula (177 + 67 Newton steps against
180 + 68); sampling the grid takes ~1.6 s of that."""


def _coarse_body(collider):
    """The body the coarse mesh is sewn against: the mannequin's distance sampled every
    `COARSE_BODY_SPACING` m and interpolated by a C² B-spline (within 0.18 mm of the formula
    near the skin, 99th percentile; `Mannequin.to_grid`), which the 2 cm skirt's solver
    compiles in 5.8 s against 9.2 s with the formula; any other collider as it is."""
    from .mannequin import Mannequin

    return collider.to_grid(COARSE_BODY_SPACING) if isinstance(collider, Mannequin) else collider


def _sewing_scene(mesh: GarmentMesh, collider, *, seam_stiffness: float, max_move, self_collision, friction):
    """The scene `mesh` is sewn in, before any tightening."""
    layers = {} if self_collision is None else dict(
        self_collision=self_collision, self_collision_margin=2.0 * (max_move or MAX_MOVE))
    return garment_scene(mesh, colliders=(collider,), seam_stiffness=seam_stiffness, friction=friction, **layers)


def _prepare(out: dict, mesh: GarmentMesh, fabric, collider, *, seam_stiffness: float, max_steps: int, max_move,
             self_collision, friction, progress, seam_tolerance: float):
    """Build `mesh`'s sewing scene into `out["scene"]` and compile the solver of its settle
    from a given start (`_settle_sewn` with `x0`), for a thread. A failure here is left for
    that settle to meet (it builds the scene, and compiles, itself then)."""
    from ..solve import precompile_settle

    try:
        scene = out["scene"] = _sewing_scene(mesh, collider, seam_stiffness=seam_stiffness, max_move=max_move,
                                             self_collision=self_collision, friction=friction)
        start = np.asarray(scene.positions)
        precompile_settle(scene.with_friction(start), fabric, start, max_steps=max_steps,
                          progress=progress is not None, max_move=max_move)
    except Exception:
        pass


def _settle_sewn(mesh: GarmentMesh, fabric, collider, x0, *, seam_stiffness: float, max_steps: int, max_move,
                 self_collision, friction, progress, seam_tolerance: float, tightened: int = 0, scene=None):
    """Sew `mesh` from `x0` (default: its panels' placement) with seams and contact
    already `tightened` times stiffened: one settle, then tightenings (`SEAM_TOLERANCE`)
    up to `SEAM_ROUNDS` in all; with friction and from the placement (`x0` None), each in
    rounds of `FRICTION_ROUND` steps. `scene`: its sewing scene (`_sewing_scene`), if built.
    Returns (positions, Newton steps, the last `Equilibrium`, tightenings done in all, the
    scene as tightened, its friction anchored where the last settle started)."""
    from ..solve import settle

    if scene is None:
        scene = _sewing_scene(mesh, collider, seam_stiffness=seam_stiffness, max_move=max_move,
                              self_collision=self_collision, friction=friction)

    def stiffen(scene):
        # The body's contact stiffens with the seams: a tighter seam pulls the garment
        # harder against the body (parts of the dress sank 4 mm into it with the contact
        # left as it was). Same arrays and arguments, so the same compiled solve. Scaled in
        # NumPy and put on the device as it is: a jax product or `jnp.asarray` compiles a
        # small program, which waited 1.6-2.0 s for the fine solver's compile in the other
        # thread (the 1 cm skirt, between its coarse settles).
        stiffer = lambda a: jax.device_put(SEAM_STIFFENING * np.asarray(a))
        scene = eqx.tree_at(lambda s: s.springs.stiffness, scene, stiffer(scene.springs.stiffness))
        return eqx.tree_at(lambda s: s.contact.stiffness, scene, stiffer(scene.contact.stiffness))

    for _ in range(tightened):
        scene = stiffen(scene)
    x, steps = (scene.positions if x0 is None else x0), 0
    for tightening in range(tightened, SEAM_ROUNDS + 1):
        if tightening > tightened:
            scene = stiffen(scene)
        done = 0
        # the rounds' steps counted on from each other's
        report = None if progress is None else (lambda step, *rest: progress(done + step, *rest))
        # Sewn from the placement, in rounds, each anchoring the cloth that reached the body
        # since the last (all of FRICTION_ROUND steps: another step limit would compile
        # the solve again); from a start already on the body (the coarse garment carried
        # over), in one settle with the friction anchored at the start.
        limit = FRICTION_ROUND if scene.friction is not None and x0 is None else max_steps
        while True:
            scene = scene.with_friction(x)
            eq = settle(scene, fabric, x, max_steps=limit, throw=False, progress=report, max_move=max_move)
            x, done = eq.positions, done + int(eq.steps)
            if (limit == max_steps or bool(eq.converged) or done >= max_steps
                    or not np.all(np.isfinite(np.asarray(x)))):
                break
        steps += done
        if not np.all(np.isfinite(np.asarray(x))):
            raise RuntimeError("sewing diverged (NaN positions): check that the fabric parameters are finite and "
                               "realistic, or try a coarser --resolution")
        if not bool(eq.converged):
            raise RuntimeError(f"the garment did not settle within {max_steps} Newton steps (largest force "
                               f"{float(eq.residual):.2g} N): raise --max-steps, or check that the pattern's "
                               "panels are placed around the body")
        if not len(mesh.seams) or mesh.seam_gaps(np.asarray(x)).max() <= seam_tolerance:
            break
    return np.asarray(x), steps, eq, tightening, scene
