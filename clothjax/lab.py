"""Standard laboratory drape tests: the cantilever strip and the Cusick drape meter.

Conventions (a contract that checks rely on): z is up, gravity is −z (9.80665 m/s²),
lengths are in metres.

- `cantilever`: a strip whose rest state is x = u, y = v, z = 0 with u ∈ [−clamp, length],
  v ∈ [0, width]; particles with u ≤ 0 are held flat (the clamp edge is the row u = 0 at
  x = 0, z = 0) and the strip hangs under gravity. `direction` says which grain runs along
  the strip (Peirce's test, BS 3356 / ASTM D1388).
- `cusick`: a circular specimen centred on a horizontal support disc whose top is z = 0
  (uv centred on the origin), clamped between the support and an equal top disc as in the
  drape meter (BS 5058 / ISO 9073-9), draping over the rim.

Every function works under `jax.jit`, `jax.grad` and `jax.vmap` over the fabric: a batch
of 64 fabrics is `jax.vmap(lambda f: lab.cusick(f))(fabrics)`.
"""

from __future__ import annotations

import contextlib
import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Float

from . import mesh as meshing
from .compiled import lru_jit, to_device
from .contact import SupportDisc
from .drape import Drape
from .elements import StretchShear
from .fabric import GRAVITY, Fabric
from .scene import Scene
from .solve import settle

CANTILEVER_SPACING = 0.005
"""Coarsest default particle spacing along the cantilever strip, m."""

CANTILEVER_ELEMENTS = 32
"""Fewest elements along the cantilever's overhang by default. The strip's error is second
order in the element length along it and set by their number (the heavy elastica scales
with the length): 32 elements put the chord angle of Peirce's test (overhang 2.2 bending
lengths) within 0.06° of the exact elastica, 0.24 % in B, at any overhang; 8 miss by
0.8° (3.3 %). Strips of any length up to 32 × `CANTILEVER_SPACING` share one mesh
topology, and so one compiled solver and fit."""

CANTILEVER_PER_BENDING_LENGTH = 16
"""Elements per bending length c = (B / ρ g)^⅓ along an evenly spaced strip, where the
fabric is known (`cantilever_elements(bending_length=...)`). A strip much longer than c
bends in a boundary layer of about c at the clamp, which 32 even elements over the whole
strip do not resolve: on a 15 cm cotton strip (7.5 c) they put the B fitted to the exact
elastica 7 % off, 64 elements 2 %, 128 elements 0.5 %. A graded strip
(`cantilever_grading`) resolves the layer with the default 32."""

CANTILEVER_GRADING = 2.2
"""a / ln(L / c): how strongly `cantilever_grading` crowds a strip's elements towards the
clamp. Measured with 32 elements against the exact heavy elastica (chord angle, Γ =
(L/c)³): the best grading a is 1, 1.5, 2.5, 3, 4, 5, 5 at L/c = 1.5, 2.2, 3, 4, 6, 8, 10,
close to 2.2 ln(L/c); there the error is 0.019, 0.032, 0.027, 0.017, 0.012, 0.010, 0.008°
against 0.023, 0.056, 0.079, 0.095, 0.134, 0.180, 0.244° evenly spaced (64 even
elements: 0.015 at 2.2, 0.026 at 4; 128: 0.008 at 4.8)."""

CANTILEVER_ACROSS = 5
"""Elements across the cantilever strip by default (grid mesh). A hanging strip bends along
its length only: its chord angle is the same to 10⁻³° with 2 or 36 elements across."""

CUSICK_SPACING = 0.006
"""Default particle spacing of the Cusick specimen, m (2,142 particles for 30 cm)."""

CUSICK_PATTERN_SPACING = 0.012
"""Spacing of the coarse mesh on which the Cusick folds form before refinement, m."""

GRAINS = {"warp": 0.0, "weft": math.pi / 2, "bias": math.pi / 4}

MESH_JITTER = 0.3
"""How far the points of a "delaunay" lab mesh move from their lattice, in spacings."""


def _mesh_kind(mesh: str, kinds: tuple[str, ...]) -> str:
    if mesh not in kinds:
        raise ValueError(f"mesh must be one of {', '.join(repr(k) for k in kinds)}, got {mesh!r}")
    return mesh

CONTACT_MARGIN = 5e-4
"""Half the cloth thickness, m: how far the mid-surface stays from colliders."""


def _length(value, name: str) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a length in metres, got {value!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive length in metres, got {value}")
    return value


def _drape(scene: Scene, cloth: meshing.Cloth, fabric: Fabric, eq, kind: str, geometry: dict) -> Drape:
    return Drape(
        positions=eq.positions, faces=to_device(cloth.faces), uv=to_device(cloth.uv), fabric=fabric,
        held=scene.held, steps=eq.steps, residual=eq.residual, converged=eq.converged,
        kind=kind, geometry=tuple(sorted(geometry.items())),
    )


def _start(scene: Scene, start) -> Array:
    x0 = jnp.asarray(start, dtype=scene.positions.dtype)
    if x0.shape != scene.positions.shape:
        raise ValueError(f"start must have shape {scene.positions.shape} (this mesh), got {x0.shape}")
    return x0


# ------------------------------------------------------------------------------ cantilever
def cantilever_elements(length: float, width: float, resolution: float | None = None,
                        elements: tuple[int, int] | None = None,
                        bending_length: float | None = None) -> tuple[int, int]:
    """Element counts (along the overhang, across the strip) of a cantilever mesh.

    Default: `CANTILEVER_ELEMENTS` along (more if the strip is longer than 32 ×
    `CANTILEVER_SPACING`: never coarser than that spacing) and `CANTILEVER_ACROSS` across,
    so that the discretisation error is the same for every overhang of Peirce's test
    (about 2 bending lengths) and strips of any length share one mesh topology. Given the
    fabric's `bending_length` along the strip (m), also at least
    `CANTILEVER_PER_BENDING_LENGTH` elements per bending length, rounded up to a multiple
    of 16 (so that similar strips still share a topology). `resolution` (m) instead spaces
    the particles evenly both ways; `elements` gives both counts."""
    length, width = _length(length, "length"), _length(width, "width")
    if elements is not None:
        if resolution is not None:
            raise ValueError("give resolution or elements, not both")
        try:
            n_u, n_v = (int(n) for n in elements)
        except (TypeError, ValueError):
            raise ValueError(f"elements must be two counts (along, across), got {elements!r}") from None
        if n_u < 2 or n_v < 1:
            raise ValueError(f"elements must be at least 2 along the strip and 1 across, got {(n_u, n_v)}")
        return n_u, n_v
    if resolution is None:
        n_u = max(CANTILEVER_ELEMENTS, math.ceil(length / CANTILEVER_SPACING - 1e-9))
        if bending_length is not None:
            per_c = CANTILEVER_PER_BENDING_LENGTH * length / _length(bending_length, "bending_length")
            n_u = max(n_u, 16 * math.ceil(per_c / 16 - 1e-9))
        return n_u, CANTILEVER_ACROSS
    h = _length(resolution, "resolution")
    if h > length / 2:
        raise ValueError(f"resolution {h} m is too coarse for a {length} m strip (need at least 2 elements)")
    return max(2, round(length / h)), max(1, round(width / h))


MAX_GRADING = round(CANTILEVER_GRADING * math.log(10.0), 2)
"""The largest grading `cantilever_grading` gives (at L = 10 c, the longest strip measured)."""


def cantilever_grading(length: float, bending_length: float) -> float:
    """The grading a of a cantilever strip of this overhang (m) for a fabric of this
    bending length along it (m): its elements follow s(ξ) = L (e^{aξ} − 1) / (e^a − 1)
    for evenly spaced ξ ∈ [0, 1] (`cantilever_scene(grading=a)`), finest at the clamp,
    where a strip much longer than c bends. a = `CANTILEVER_GRADING` · ln(L / c), and 0
    (even spacing) for L ≤ c, and no more than `MAX_GRADING` (L = 10 c, the longest strip
    measured). The element count, and so the mesh topology, does not change."""
    ratio = _length(length, "length") / _length(bending_length, "bending_length")
    return min(max(0.0, CANTILEVER_GRADING * math.log(ratio)), MAX_GRADING)


def _graded(length: float, n: int, grading: float) -> np.ndarray:
    """(n + 1,) positions along a strip of this length, graded by a (see `cantilever_grading`)."""
    xi = np.linspace(0.0, 1.0, n + 1)
    if grading == 0.0:
        return length * xi
    return length * np.expm1(grading * xi) / np.expm1(grading)


def _concrete():
    """The context a cached scene is built in: `jax.ensure_compile_time_eval` when called
    under a trace (e.g. the first `jax.jit(lab.cantilever)`), so that the cache never holds
    tracers; none otherwise, where it would stage every array the scene holds through a
    program of its own (a compile of ~20 ms per array shape: about 1 s per new mesh)."""
    return jax.ensure_compile_time_eval() if isinstance(jnp.zeros(()), jax.core.Tracer) else contextlib.nullcontext()


@functools.lru_cache(maxsize=64)
def cantilever_scene(length: float = 0.15, width: float = 0.025, direction: str = "warp",
                     resolution: float | None = None, mesh: str = "grid",
                     mesh_seed: int = 0, elements: tuple[int, int] | None = None,
                     grading: float = 0.0) -> tuple[meshing.Cloth, Scene]:
    """The cloth and scene of the cantilever test (built once per geometry, then cached).

    `resolution`, `elements`: the mesh's fineness (`cantilever_elements`; default from the
    strip: `CANTILEVER_ELEMENTS` along its overhang). `mesh`: "grid" (a structured grid)
    or "delaunay" (a constrained Delaunay triangulation of lattice points jittered by
    ±`MESH_JITTER` spacings, seeded by `mesh_seed`, with the outline and the clamp line
    u = 0 as edges; its points are as far apart as the elements along the strip).
    `grading` (grid only): a ≥ 0, the elements along the strip crowded towards the clamp
    (`cantilever_grading`; 0: evenly spaced). Every grading of one element count shares
    the mesh topology, so the same compiled programs."""
    _mesh_kind(mesh, ("grid", "delaunay"))
    length, width = _length(length, "length"), _length(width, "width")
    if direction not in GRAINS:
        raise ValueError(f"direction must be one of {', '.join(GRAINS)}, got {direction!r}")
    if not (isinstance(grading, (int, float, np.floating)) and 0.0 <= grading < 50.0):
        raise ValueError(f"grading must be a number in [0, 50), got {grading!r}")
    grading = float(grading)
    if grading and mesh != "grid":
        raise ValueError("grading applies to the grid strip (mesh='grid') only")
    n_u, n_v = cantilever_elements(length, width, resolution, elements)
    h_u = length / n_u
    if mesh == "grid":
        s = _graded(length, n_u, grading)
        h_u = s[1]  # the first element's length: the clamped cell column, u ∈ [−h_u, 0]
        u = np.concatenate([[-h_u], s])
        v = np.linspace(0.0, width, n_v + 1)
        cloth = meshing.grid(u, v, GRAINS[direction])
    else:
        h = h_u if resolution is None else float(resolution)
        box = np.array([[-h_u, 0.0], [length, 0.0], [length, width], [-h_u, width]])
        points = meshing.jittered_points(box[0], box[2], h, MESH_JITTER, int(mesh_seed))
        cloth = meshing.triangulate(box, h, segments=[[[0.0, 0.0], [0.0, width]]], points=points,
                                    grain=GRAINS[direction])
    held = cloth.uv[:, 0] <= 1e-9 * h_u
    # a grid is ordered by its cell indices, so that strips of every length and width with
    # the same element counts get the same banded layout (and share compiled programs)
    index = None
    if mesh == "grid":
        i, j = np.meshgrid(np.arange(-1, n_u + 1), np.arange(n_v + 1), indexing="ij")  # `meshing.grid`'s order
        index = np.stack([i.ravel(), j.ravel()], 1).astype(float)
    with _concrete():
        # the grid strip keeps the compact stencils, exact to second order on it
        return cloth, Scene.build(cloth, held=held, ordering_uv=index,
                                  bending="structured" if mesh == "grid" else "consistent")


@functools.partial(jax.jit, static_argnames=("n", "continuation", "newton"))
def heavy_elastica(gamma: Float[Array, ""], n: int = 48, continuation: int = 12, newton: int = 4):
    """The heavy elastica: a clamped inextensible strip under its own weight.

    Solves B θ'' = −ρ g (L − s) cos θ, θ(0) = 0, θ'(L) = 0 (θ measured downwards) for
    Γ = ρ g L³ / B by Newton's method on a discrete strip of n segments, with continuation
    in Γ. Pure JAX: works under jit/vmap (a batch of Γ).

    Returns:
        (n + 1, 2) dimensionless node positions (x/L, drop/L) from the clamp to the tip.
    """
    # constants in numpy: under `jax.ensure_compile_time_eval` each jnp op would be a program
    ds = 1.0 / n
    joint = np.full(n, ds)
    joint[0] = 0.5 * ds  # the clamp joint bends over half a segment
    mass = np.full(n, ds)
    mass[-1] = 0.5 * ds  # nodes 1..n (the tip carries half a segment)
    # E = ½ Σ turn²/joint − Γ Σ mass·drop; segment j lifts every node beyond it
    beyond = ds * np.cumsum(mass[::-1])[::-1]
    stiff = 1.0 / joint
    stiff_next = np.append(stiff[1:], 0.0)
    dl, du = np.append(0.0, -stiff_next[:-1]), np.append(-stiff_next[:-1], 0.0)

    def newton_step(theta, g):
        # Gradient and Hessian written out: the Hessian is tridiagonal, so a step is O(n)
        # and the program compiles in a fraction of a second (a dense jax.hessian and
        # solve took seconds to compile and, eagerly under vmap, seconds to run).
        moment = jnp.diff(theta, prepend=0.0) * stiff
        grad = moment - jnp.append(moment[1:], 0.0) - g * beyond * jnp.cos(theta)
        diag = stiff + stiff_next + g * beyond * jnp.sin(theta)
        return theta - lax.linalg.tridiagonal_solve(jnp.asarray(dl, diag.dtype), diag, jnp.asarray(du, diag.dtype),
                                                    grad[:, None])[:, 0]

    def stage(k, theta):
        g = gamma * ((k + 1) / continuation) ** 2
        return lax.fori_loop(0, newton, lambda _, th: newton_step(th, g), theta)

    theta = lax.fori_loop(0, continuation, stage, np.zeros(n, dtype=jnp.result_type(float)))
    nodes = jnp.cumsum(ds * jnp.stack([jnp.cos(theta), jnp.sin(theta)], -1), axis=0)
    return jnp.concatenate([np.zeros((1, 2), nodes.dtype), nodes])


def strip_rigidity(fabric: Fabric, grain_angle: float) -> Float[Array, ""]:
    """Bending rigidity of a strip whose length makes `grain_angle` (rad) with the warp,
    N·m (Huber's orthotropic plate: (√B_w cos²α + √B_f sin²α)²)."""
    c2, s2 = jnp.cos(grain_angle) ** 2, jnp.sin(grain_angle) ** 2
    return (jnp.sqrt(fabric.bend[..., 0]) * c2 + jnp.sqrt(fabric.bend[..., 1]) * s2) ** 2


def strip_bending_length(fabric: Fabric, direction: str = "warp") -> Float[Array, ""]:
    """Bending length c = (B / ρ g)^⅓ of a strip cut along `direction` ("warp", "weft",
    "bias"), m, with B its rigidity along the strip (`strip_rigidity`)."""
    return (strip_rigidity(fabric, GRAINS[direction]) / (fabric.density * GRAVITY)) ** (1.0 / 3.0)


def cantilever_start(cloth: meshing.Cloth, fabric: Fabric, length: float, grain_angle: float) -> Array:
    """Start shape of the cantilever solve: every cross-section placed on the heavy
    elastica of the strip (`heavy_elastica`), so Newton only corrects the plate effects.
    Starting flat, it would need several times more steps to rotate the strip down.

    One compiled program per mesh topology, with the length and grain as data (run op by op, each
    new mesh compiled a dozen small programs)."""
    return _cantilever_start(cloth, fabric, np.asarray(length, dtype=float), np.asarray(grain_angle, dtype=float))


@lru_jit
def _cantilever_start(cloth: meshing.Cloth, fabric: Fabric, length: Array, grain_angle: Array) -> Array:
    gamma = fabric.density * GRAVITY * length**3 / strip_rigidity(fabric, grain_angle)
    nodes = heavy_elastica(lax.stop_gradient(gamma)) * length
    u, v = cloth.uv[:, 0], cloth.uv[:, 1]
    s = jnp.linspace(0.0, 1.0, nodes.shape[0]) * length
    x = jnp.where(u > 0, jnp.interp(u, s, nodes[:, 0]), u)
    z = jnp.where(u > 0, -jnp.interp(u, s, nodes[:, 1]), 0.0)
    return jnp.stack([x, jnp.broadcast_to(v, x.shape), z], -1)


def cantilever(fabric: Fabric, length: float = 0.15, width: float = 0.025, direction: str = "warp",
               resolution: float | None = None, *, elements: tuple[int, int] | None = None, mesh: str = "grid",
               mesh_seed: int = 0, grading: float = 0.0, setup: tuple[meshing.Cloth, Scene] | None = None, start: Array | None = None,
               rtol: float = 1e-9, max_steps: int = 400, throw: bool = True, progress=None) -> Drape:
    """A fabric strip clamped at one end and hanging under its own weight.

    Args:
        fabric: the fabric (SI).
        length: overhang beyond the clamp edge, m.
        width: strip width, m.
        direction: grain along the strip: "warp", "weft" or "bias" (45°).
        resolution: particle spacing, m; or `elements`: (along, across) element counts.
            Default: from the strip (`cantilever_elements`: 32 elements along the overhang).
        mesh: "grid" (structured) or "delaunay" (irregular: jittered points seeded by
            `mesh_seed`); see `cantilever_scene`.
        grading: the grid's elements crowded towards the clamp (`cantilever_grading(length,
            c)` for a strip much longer than its bending length c); 0: evenly spaced.
        setup: the strip's (cloth, scene) from `cantilever_scene`, given as data instead of
            the geometry arguments above (which are then not used): a compiled function
            that takes it as an argument serves strips of every length, width and grain
            with one mesh topology (the fits do). `start` is then required, and the
            drape's `geometry` is empty: its mesh and grain are data (`bending_length`
            reads the overhang from the mesh).
        start: optional (N, 3) start shape on this mesh (default: the heavy elastica of
            the fabric's bending rigidity along the strip, `cantilever_start`).
        rtol, max_steps, throw, progress: passed to `settle`.
    """
    if setup is None:
        setup = cantilever_scene(length, width, direction, resolution, mesh, int(mesh_seed),
                                 None if elements is None else tuple(np.atleast_1d(elements).tolist()),
                                 grading)
        geometry = {"length": float(length), "width": float(width), "grain_angle": GRAINS[direction]}
    elif start is None:
        raise ValueError("a cantilever from a given setup needs a start shape")
    else:
        geometry = {}
    cloth, scene = setup
    x0 = cantilever_start(cloth, fabric, float(length), GRAINS[direction]) if start is None else _start(scene, start)
    eq = settle(scene, fabric, x0, rtol=rtol, max_steps=max_steps, throw=throw, progress=progress)
    return _drape(scene, cloth, fabric, eq, "cantilever", geometry)


def _tip(drape: Drape) -> Float[Array, "3"]:
    """Mean position of the free end (the particles at the largest u)."""
    u = drape.uv[..., 0]
    w = (u >= jnp.max(u, axis=-1, keepdims=True) - 1e-9).astype(drape.positions.dtype)
    return jnp.sum(w[..., None] * drape.positions, axis=-2) / jnp.sum(w, axis=-1)[..., None]


def chord_angle(drape: Drape) -> Float[Array, ""]:
    """Angle between the horizontal and the chord from the clamp edge to the tip, degrees."""
    tip = _tip(drape)
    return jnp.degrees(jnp.arctan2(-tip[..., 2], tip[..., 0]))


def tip_drop(drape: Drape) -> Float[Array, ""]:
    """Vertical drop of the strip's free end below the clamp, m."""
    return -_tip(drape)[..., 2]


def bending_length(drape: Drape) -> Float[Array, ""]:
    """Bending length c from the chord angle θ by Peirce's formula (ASTM D1388):
    c = L (cos(θ/2) / (8 tan θ))^(1/3), m. At θ = 41.5° this is c ≈ L/2."""
    length = jnp.max(drape.uv[..., 0], axis=-1)  # the overhang: the mesh runs from the clamp edge u = 0
    return peirce_bending_length(length, chord_angle(drape))


def peirce_bending_length(length, chord_angle_deg):
    """Peirce's bending length c = L (cos(θ/2) / (8 tan θ))^(1/3) of a strip overhanging
    by L (m) whose chord falls θ (degrees) below the horizontal, m."""
    theta = jnp.radians(chord_angle_deg)
    return length * (jnp.cos(theta / 2) / (8 * jnp.tan(theta))) ** (1.0 / 3.0)


def bending_length_from_chord(length: float, chord_angle_deg: float) -> float:
    """The bending length c (m) whose heavy elastica, overhanging by `length` (m), has this
    chord angle (degrees below the horizontal): Γ = (L/c)³ read off the exact elastica's
    chord angle (a table of Γ from 0.05 to 8,000, interpolated in ln Γ). NaN outside that
    range. Unlike Peirce's formula (`peirce_bending_length`, 20 % high at L = 5 c and 2.5×
    at 10 c) it holds for long strips. Plain numbers, not differentiable."""
    angles, log_gammas = _chord_table()
    if not angles[0] <= chord_angle_deg <= angles[-1]:
        return float("nan")
    return float(length) * math.exp(-float(np.interp(chord_angle_deg, angles, log_gammas)) / 3.0)


@functools.lru_cache(maxsize=1)
def _chord_table() -> tuple[np.ndarray, np.ndarray]:
    """Chord angles (degrees, increasing) of the heavy elastica at 64 values of ln Γ."""
    gammas = np.geomspace(0.05, 8000.0, 64)
    with jax.ensure_compile_time_eval():
        nodes = np.asarray(jax.vmap(lambda g: heavy_elastica(g, n=64, continuation=24))(jnp.asarray(gammas)))
    return np.degrees(np.arctan2(nodes[:, -1, 1], nodes[:, -1, 0])), np.log(gammas)


PEIRCE_ANGLE = 41.5
"""The cantilever test's line, degrees below the horizontal (ASTM D1388 / ISO 9073-7): a strip
slid out until its chord reaches it overhangs by two bending lengths (the heavy elastica
at Γ = ρ g L³ / B = 8 has a chord angle of 41.49°)."""


@functools.lru_cache(maxsize=1)
def _peirce_slope() -> float:
    """dθ/d ln Γ of the heavy elastica's chord angle at Γ = 8, degrees (≈ 24.2)."""
    with jax.ensure_compile_time_eval():  # a number even when first asked for under jit
        tips = np.asarray(jax.vmap(lambda g: heavy_elastica(g, n=400)[-1])(jnp.asarray([8.0 * 1.01, 8.0 / 1.01])))
        chords = np.degrees(np.arctan2(tips[:, 1], tips[:, 0]))
        return float(chords[0] - chords[1]) / (2 * math.log(1.01))


def standard_bending_length(drape: Drape) -> Float[Array, ""]:
    """The bending length the cantilever test reads on this drape's fabric, m: half the
    overhang at which the strip's chord reaches `PEIRCE_ANGLE`.

    From the drape's overhang L and chord angle θ by one step in Γ ∝ L³ along the heavy
    elastica, c = (L / 2) exp((41.5° − θ) / (3 dθ/d ln Γ)): exact at θ = 41.5°, within
    0.1 % for θ within ±3°. (Peirce's formula, `bending_length`, reads c = 0.509 L at
    41.5°: it is an approximation of the elastica, not the test's definition.)"""
    theta = chord_angle(drape)
    length = jnp.max(drape.uv[..., 0], axis=-1)
    return 0.5 * length * jnp.exp((PEIRCE_ANGLE - theta) / (3.0 * _peirce_slope()))


# ------------------------------------------------------------------------------ tensile and bias extension
PULL_SPACING = 0.005
"""Default particle spacing of the tensile and bias-extension specimens, m (thread edges
of the bias mesh are this long)."""

PULL_GRAINS = {"warp": 0.0, "weft": math.pi / 2, "bias": -math.pi / 4}
"""Warp angle to the pull of the tensile tests. On the bias the warp runs at −45° and the weft
at +45°, so that the pull closes the angle from warp to weft (a positive shear angle)."""


def _extensions(extension, length: float) -> tuple[tuple[float, ...], bool]:
    """The extensions as a tuple of floats (m) and whether one was given as a scalar."""
    scalar = np.ndim(extension) == 0
    try:
        values = tuple(float(e) for e in np.atleast_1d(np.asarray(extension, dtype=float)))
    except (TypeError, ValueError):
        raise ValueError(f"extension must be a length in metres or a sequence of them, got {extension!r}") from None
    if not values:
        raise ValueError("extension is empty: give at least one clamp displacement (m)")
    for e in values:
        if not (math.isfinite(e) and 0 < e < length):
            raise ValueError(f"extension must be positive and smaller than the specimen's length {length} m, got {e}")
    return values, scalar


@functools.lru_cache(maxsize=64)
def pull_scene(length: float = 0.20, width: float = 0.05, direction: str = "warp", resolution: float | None = None,
               mesh: str = "grid", mesh_seed: int = 0) -> tuple[meshing.Cloth, Scene]:
    """The cloth and scene of a tensile or bias-extension specimen (built once per geometry,
    then cached): u ∈ [0, length] along the pull, v ∈ [0, width], held along u = 0 (the
    fixed clamp) and u = length (the moving clamp, at rest here; the tests displace it).
    No gravity: the tests lie in the clamps' plane.

    `mesh`: "grid" (edges along the threads: a rectangular grid for warp and weft, the
    thread-aligned `mesh.bias_rectangle` on the bias, where any other mesh locks) or
    "delaunay" (jittered points, `MESH_JITTER`, seeded by `mesh_seed`)."""
    _mesh_kind(mesh, ("grid", "delaunay"))
    length, width = _length(length, "length"), _length(width, "width")
    if direction not in PULL_GRAINS:
        raise ValueError(f"direction must be one of {', '.join(PULL_GRAINS)}, got {direction!r}")
    h = _length(PULL_SPACING if resolution is None else resolution, "resolution")
    if h > min(length, width) / 2:
        raise ValueError(f"resolution {h} m is too coarse for a {length} × {width} m specimen "
                         "(need at least 2 elements across)")
    grain = PULL_GRAINS[direction]
    if mesh == "grid":
        cloth = (meshing.bias_rectangle(length, width, h, grain=grain) if direction == "bias"
                 else meshing.rectangle(length, width, h, grain=grain))
    else:
        box = np.array([[0.0, 0.0], [length, 0.0], [length, width], [0.0, width]])
        points = meshing.jittered_points(box[0], box[2], h, MESH_JITTER, int(mesh_seed))
        inside = (points[:, 0] > 0.5 * h) & (points[:, 0] < length - 0.5 * h)
        inside &= (points[:, 1] > 0.5 * h) & (points[:, 1] < width - 0.5 * h)
        cloth = meshing.triangulate(box, h, points=points[inside], grain=grain)
    u = cloth.uv[:, 0]
    held = (u <= 1e-9 * length) | (u >= length * (1 - 1e-9))
    with _concrete():
        # a flat specimen pulled in its plane stays flat: bending only keeps the sheared,
        # unstretched cloth from buckling, and the compact stencils do that at half the cost
        return cloth, Scene.build(cloth, held=held, gravity=(0.0, 0.0, 0.0),
                                  bending="structured" if mesh == "grid" else "consistent")


def _moving_clamp(cloth: meshing.Cloth, length: float) -> Array:
    return cloth.uv[:, 0] >= length * (1 - 1e-9)


@lru_jit
def clamp_force(scene: Scene, fabric: Fabric, positions: Float[Array, "N 3"], clamp,
                direction=(1.0, 0.0, 0.0)) -> Float[Array, ""]:
    """The pull of the cloth on a clamp, N: Σ ∂E/∂x_i · direction over its particles
    (mask `clamp`, (N,)), the force with which a load cell holding them is pulled along
    `direction` (unit, (3,)). Differentiable like the positions (implicit gradients)."""
    gradient = jax.grad(scene.potential_energy)(positions, fabric)
    return jnp.sum(jnp.where(jnp.asarray(clamp)[:, None], gradient, 0.0) @ jnp.asarray(direction, dtype=float))


def _pull(kind: str, fabric: Fabric, length: float, width: float, direction: str, extension, resolution,
          mesh: str, mesh_seed: int, start, gravity: bool, rtol: float, max_steps: int, throw: bool,
          progress, setup=None) -> Drape:
    """Shared body of `tensile` and `bias_extension`."""
    geometry = {"length": float(length), "width": float(width)}
    if setup is None:
        cloth, scene = pull_scene(length, width, direction, resolution, mesh, int(mesh_seed))
    elif start is None:
        raise ValueError(f"a {kind} test from a given setup needs a start shape")
    else:
        cloth, scene = setup  # of `length` and `width`, its grain as data
    if setup is None or kind == "bias":  # (the bias test's grain is fixed)
        geometry["grain_angle"] = PULL_GRAINS[direction]
    extensions, scalar = _extensions(extension, float(length))
    if start is not None:
        start = jnp.asarray(start, dtype=scene.positions.dtype)
        if start.shape != (len(extensions), *scene.positions.shape)[scalar:]:
            raise ValueError(f"start must have shape {(len(extensions), *scene.positions.shape)[scalar:]} "
                             f"(one (N, 3) shape per extension on this mesh), got {start.shape}")
        start = start[None] if scalar else start
    moving = _moving_clamp(cloth, float(length))
    u = jnp.asarray(cloth.uv[:, 0])
    rest = scene.positions
    if gravity:
        scene = eqx.tree_at(lambda s: s.gravity, scene, jnp.array([0.0, 0.0, -GRAVITY]))
    drapes, previous, done = [], rest, 0.0
    for k, d in enumerate(extensions):
        along = jnp.zeros(3).at[0].set(d)
        clamped = eqx.tree_at(lambda s: s.positions, scene, rest + jnp.where(jnp.asarray(moving)[:, None], along, 0.0))
        if start is not None:
            x0 = start[k]
        else:
            # the last drape stretched on by the new displacement (the first: the flat
            # specimen stretched uniformly, exact for a strip along a thread)
            x0 = previous + ((d - done) * u / length)[:, None] * jnp.array([1.0, 0.0, 0.0])
        eq = settle(clamped, fabric, x0, rtol=rtol, max_steps=max_steps, throw=throw, progress=progress)
        drape = _drape(clamped, cloth, fabric, eq, kind, geometry)
        drapes.append(eqx.tree_at(lambda dr: (dr.extension, dr.force), drape,
                                  (jnp.asarray(d), clamp_force(clamped, fabric, eq.positions, moving)),
                                  is_leaf=lambda x: x is None))
        previous, done = eq.positions, d
    if scalar:
        return drapes[0]
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *drapes)


def tensile(fabric: Fabric, length: float = 0.20, width: float = 0.05, direction: str = "warp",
            extension=0.002, resolution: float | None = None, *, mesh: str = "grid", mesh_seed: int = 0,
            start: Array | None = None, gravity: bool = False, rtol: float = 1e-9, max_steps: int = 200,
            throw: bool = True, progress=None, setup: tuple[meshing.Cloth, Scene] | None = None) -> Drape:
    """The strip tensile test (ISO 13934-1; KES-FB1 at low load): a flat strip held by two
    clamps `length` apart, one displaced by `extension` along the strip, settled.

    Args:
        fabric: the fabric (SI).
        length: gauge length, the free length between the clamps, m.
        width: strip width, m.
        direction: the grain along the pull: "warp", "weft" or "bias" (warp at −45°).
        extension: the moving clamp's displacement, m (0 < extension < length), or a
            sequence of them: a force–extension record (each drape continues from the last).
        resolution: particle spacing, m (default `PULL_SPACING`).
        mesh: "grid" or "delaunay", see `pull_scene`.
        start: optional start shape(s) on this mesh: (N, 3), or (K, N, 3) for K extensions.
        gravity: False (default: the test lies in the clamps' plane) or True (−z).
        rtol, max_steps, throw, progress: passed to `settle`.
        setup: the specimen's (cloth, scene) from `pull_scene` for this length and width,
            given as data instead of `direction`, `resolution` and `mesh`: a compiled
            function that takes it as an argument serves the warp and weft tests with one
            program. `start` is then required, and the drape's `geometry` has no grain.

    Returns:
        a `Drape` (kind "tensile") with `extension` (m) and `force` (N), the pull on the
        moving clamp, differentiable in the fabric; for a sequence of extensions a batch of
        drapes (leading axis K, `Drape.unbatch`).
    """
    return _pull("tensile", fabric, length, width, direction, extension, resolution, mesh, mesh_seed, start,
                 gravity, rtol, max_steps, throw, progress, setup)


def bias_extension(fabric: Fabric, length: float = 0.30, width: float = 0.10, extension=0.03,
                   resolution: float | None = None, *, mesh: str = "grid", mesh_seed: int = 0,
                   start: Array | None = None, gravity: bool = False, rtol: float = 1e-9, max_steps: int = 200,
                   throw: bool = True, progress=None, setup: tuple[meshing.Cloth, Scene] | None = None) -> Drape:
    """The bias-extension test of in-plane shear: a rectangular specimen, length at least
    twice its width, with its threads at ±45° to its length, held by two clamps `length`
    apart and pulled by `extension`. It deforms in three zones; the central one, whose
    threads reach neither clamp, shears as a pin-jointed net would, by the angle
    γ = π/2 − 2 arccos((D + d) / (√2 D)) (D = length − width, d the extension) while the
    threads do not stretch (`pin_jointed_shear_angle`); `shear_angle` measures it.

    Arguments as for `tensile` (the grain is fixed: warp at −45°, weft at +45°). Returns a
    `Drape` (kind "bias") with `extension` and `force`, or a batch for a sequence.
    """
    length, width = check_bias_specimen(length, width)
    return _pull("bias", fabric, length, width, "bias", extension, resolution, mesh, mesh_seed, start,
                 gravity, rtol, max_steps, throw, progress, setup)


def check_bias_specimen(length: float, width: float) -> tuple[float, float]:
    """The bias-extension specimen's (length, width), m, checked: positive, and at least
    twice as long as wide (the test's three zones need it); else ValueError."""
    length, width = _length(length, "length"), _length(width, "width")
    if length < 2 * width:
        raise ValueError(f"a bias-extension specimen must be at least twice as long as it is wide (its three "
                         f"zones need it): length {length} m, width {width} m")
    return length, width


def pin_jointed_shear_angle(length: float, width: float, extension) -> Float[Array, "..."]:
    """Central-zone shear angle of a bias-extension specimen whose threads neither stretch
    nor slip (a pin-jointed net), degrees: γ = π/2 − 2 arccos((D + d) / (√2 D)),
    D = length − width, d the extension (m)."""
    D = length - width
    return jnp.degrees(jnp.pi / 2 - 2 * jnp.arccos(jnp.clip((D + jnp.asarray(extension)) / (math.sqrt(2) * D), -1, 1)))


def _threads(drape: Drape) -> tuple[meshing.Cloth, StretchShear]:
    """The drape's flat pattern (the first of a batch: they share one mesh) with its grain
    (`geometry["grain_angle"]`, default 0), and the thread frames of all its triangles."""
    faces = np.asarray(drape.faces).reshape(-1, *np.shape(drape.faces)[-2:])[0]
    uv = np.asarray(drape.uv).reshape(-1, *np.shape(drape.uv)[-2:])[0]
    cloth = meshing.Cloth(uv, faces, drape.geometry_dict().get("grain_angle", 0.0))
    return cloth, StretchShear.build(cloth, np.zeros(cloth.n_particles, bool))


def thread_shear_angles(drape: Drape) -> Float[Array, "... F"]:
    """Shear angle of every triangle, degrees: how far the angle from the warp to the weft
    thread has closed from 90° (γ = arcsin(cos θ), θ that angle in the deformed cloth).
    The grain is the scene's (`geometry["grain_angle"]`, default 0)."""
    return _shear_angles(_threads(drape)[1], drape.positions)


def _shear_angles(threads: StretchShear, positions: Float[Array, "... N 3"]) -> Float[Array, "... F"]:
    t = threads.thread_tangents(positions)
    cos = jnp.sum(t[..., 0] * t[..., 1], -1) / (jnp.linalg.norm(t[..., 0], axis=-1) * jnp.linalg.norm(t[..., 1], axis=-1))
    return jnp.degrees(jnp.arcsin(jnp.clip(cos, -1.0, 1.0)))


def central_zone(drape: Drape) -> np.ndarray:
    """(F,) mask of the triangles in a pulled specimen's central zone: those whose two
    threads through the centroid run from free edge to free edge, reaching neither clamp
    (on the bias; the whole strip along a thread)."""
    return _central_zone(_threads(drape)[0], drape.geometry_dict())


def _central_zone(cloth: meshing.Cloth, geometry: dict) -> np.ndarray:
    centre = cloth.uv[cloth.faces].mean(1)
    tilt = abs(math.tan(geometry.get("grain_angle", 0.0)))
    if tilt < 1e-9 or tilt > 1e9:
        return np.ones(len(cloth.faces), bool)
    # a thread at angle α to the length crosses the width over width / tan α along it
    reach = np.maximum(centre[:, 1], geometry["width"] - centre[:, 1]) / tilt
    return (centre[:, 0] - reach >= 0) & (centre[:, 0] + reach <= geometry["length"])


def shear_angle(drape: Drape, where: str = "centre") -> Float[Array, "..."]:
    """Shear angle of a pulled specimen, degrees (see `thread_shear_angles`).

    where: "centre" (the area-weighted mean over the central zone, `central_zone`: what the
    bias-extension test reports), "all" (the mean over the whole specimen) or "triangles"
    (per triangle, (..., F))."""
    if where not in ("centre", "all", "triangles"):
        raise ValueError(f"where must be 'centre', 'all' or 'triangles', got {where!r}")
    cloth, threads = _threads(drape)
    gamma = _shear_angles(threads, drape.positions)
    if where == "triangles":
        return gamma
    weight = cloth.face_areas() * (_central_zone(cloth, drape.geometry_dict()) if where == "centre" else 1.0)
    if not weight.sum() > 0:
        raise ValueError("the specimen has no central zone (is it at least twice as long as wide?)")
    return jnp.sum(gamma * weight, -1) / weight.sum()


# ------------------------------------------------------------------------------ Cusick
@functools.lru_cache(maxsize=64)
def cusick_scene(specimen_diameter: float = 0.30, support_diameter: float = 0.18,
                 resolution: float | None = None, rotation: float = 0.0, mesh: str = "polar",
                 mesh_seed: int = 0) -> tuple[meshing.Cloth, Scene]:
    """The cloth and scene of the Cusick test (built once per geometry, then cached).

    `mesh`: "polar" (a structured polar grid over the overhang, `mesh.disc`) or "delaunay"
    (a constrained Delaunay triangulation of lattice points jittered by ±`MESH_JITTER`
    spacings, seeded by `mesh_seed`, with the rim and the support's edge as edges);
    `rotation` (rad) turns either about the centre."""
    _mesh_kind(mesh, ("polar", "delaunay"))
    R = _length(specimen_diameter, "specimen_diameter") / 2
    Rs = _length(support_diameter, "support_diameter") / 2
    if not Rs < R:
        raise ValueError(f"the support disc ({2 * Rs} m) must be smaller than the specimen ({2 * R} m)")
    h = _length(CUSICK_SPACING if resolution is None else resolution, "resolution")
    if h > (R - Rs) / 2:
        raise ValueError(f"resolution {h} m is too coarse for a {R - Rs:.3f} m overhang (need at least 2 rings)")
    if mesh == "polar":
        cloth = meshing.disc(R, h, rings=(Rs,), rotation=rotation)
    else:
        cloth = _delaunay_disc(R, Rs, h, int(mesh_seed))
        c, s = math.cos(rotation), math.sin(rotation)
        cloth = meshing.Cloth(cloth.uv @ np.array([[c, s], [-s, c]]), cloth.faces, cloth.grain)
    held = np.linalg.norm(cloth.uv, axis=1) <= Rs * (1 + 1e-9)
    # The cloth's mid-surface lies half a thickness (the contact margin) above the disc
    # and outside its rim: the clamped cloth just touches the support, and the support
    # only pushes cloth that folds back under it.
    margin = CONTACT_MARGIN
    with _concrete():
        support = SupportDisc(Rs - margin, top=-margin, rim=1e-3)
        # every rotation of the disc mesh shares the banded layout of the unturned one:
        # fits that simulate several seeds compile the solve once
        return cloth, Scene.build(cloth, held=held, colliders=(support,), contact_margin=margin,
                                  ordering_angle=rotation, bending="structured" if mesh == "polar" else "consistent")


def _delaunay_disc(radius: float, support_radius: float, spacing: float, seed: int) -> meshing.Cloth:
    """An irregular disc: jittered lattice points, the rim and the support circle as edges."""
    def circle(r):
        n = max(6, round(2 * math.pi * r / spacing))
        t = np.arange(n) * 2 * math.pi / n
        return r * np.stack([np.cos(t), np.sin(t)], 1)

    points = meshing.jittered_points((-radius, -radius), (radius, radius), spacing, MESH_JITTER, seed)
    r = np.linalg.norm(points, axis=1)
    points = points[(r < radius - 0.5 * spacing) & (np.abs(r - support_radius) > 0.5 * spacing)]
    ring = circle(support_radius)
    return meshing.triangulate(circle(radius), spacing, segments=[np.concatenate([ring, ring[:1]])], points=points)


def cusick_rotation(seed: int) -> float:
    """The angle (rad, about the vertical axis) by which `cusick` turns its disc mesh for
    `seed`, so that where the mesh's spokes lie does not pick the fold positions."""
    return float(np.random.default_rng([int(seed), 1]).uniform(0, 2 * np.pi))


def cusick_start(cloth: meshing.Cloth, specimen_radius: float, support_radius: float, seed: int,
                 droop: float = 0.5, amplitude: float = 1e-3) -> np.ndarray:
    """Start shape of the Cusick solve: the overhang bent down along an arc through `droop`
    radians, plus a seeded random ripple of 3 to 12 waves around the rim.

    A perfectly symmetric start can stall on the unstable axisymmetric drape; the ripple
    (RMS `amplitude` m at the hem) deliberately breaks the symmetry so that folds form.
    It is a smooth field of the material coordinates drawn from `seed` alone, so the same
    seed gives the same start at every mesh resolution.
    """
    rng = np.random.default_rng(seed)
    uv = cloth.uv
    r = np.linalg.norm(uv, axis=1)
    phi = np.arctan2(uv[:, 1], uv[:, 0])
    overhang = specimen_radius - support_radius
    sigma = np.clip(r - support_radius, 0.0, None)
    a = droop * sigma / overhang
    along = np.where(a > 0, overhang / droop * np.sin(a), 0.0)
    down = np.where(a > 0, overhang / droop * (1 - np.cos(a)), 0.0)
    rho = np.where(r > support_radius, support_radius + along, r)
    waves = np.arange(3, 13)
    coeff = rng.normal(size=len(waves)) / np.sqrt(len(waves) / 2)
    phase = rng.uniform(0, 2 * np.pi, size=len(waves))
    ripple = (coeff[None] * np.cos(waves[None] * phi[:, None] + phase[None])).sum(1)
    z = -down - amplitude * (sigma / overhang) ** 2 * ripple
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], 1)


def cusick(fabric: Fabric, specimen_diameter: float = 0.30, support_diameter: float = 0.18,
           resolution: float | None = None, seed: int = 0, *, mesh: str = "polar", mesh_seed: int = 0,
           start: Array | None = None, rtol: float = 1e-9, max_steps: int = 600, throw: bool = True,
           progress=None) -> Drape:
    """The Cusick drape test: a circular specimen clamped on a support disc.

    Args:
        fabric: the fabric (SI).
        specimen_diameter: 0.30 m (0.24 or 0.36 m variants).
        support_diameter: 0.18 m.
        resolution: particle spacing, m (default 6 mm: 2,142 particles).
        seed: picks the symmetry-breaking ripple of the start shape (`cusick_start`) and
            the rotation of the mesh; fold positions, and sometimes their number, depend
            on it as they do between repeats of the real test.
        mesh: "polar" (structured) or "delaunay" (irregular, seeded by `mesh_seed`); see
            `cusick_scene`. Either way the folds form on the coarse polar pattern mesh, so
            one seed gives one fold pattern on both.
        start: optional (N, 3) start shape on this mesh (same geometry, resolution and
            seed), typically the drape of a nearby fabric: the solve then follows its folds
            (continuation) instead of forming new ones, so the drape is a smooth function
            of the fabric near it. Fitting uses this.
        rtol, max_steps, throw, progress: passed to `settle`.
    """
    if not isinstance(seed, (int, np.integer)):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    rotation = cusick_rotation(seed)
    cloth, scene = cusick_scene(specimen_diameter, support_diameter, resolution, rotation, mesh, int(mesh_seed))
    spacing = CUSICK_SPACING if resolution is None else float(resolution)
    if start is not None:
        x0 = _start(scene, start)
    elif spacing < CUSICK_PATTERN_SPACING or mesh != "polar":
        # The folds form on a coarse pattern mesh and the fine mesh starts from that drape,
        # so a seed gives the same fold pattern at every resolution (and the fine solve
        # only refines it).
        cloth_c, scene_c = cusick_scene(specimen_diameter, support_diameter, CUSICK_PATTERN_SPACING, rotation)
        x0 = cusick_start(cloth_c, specimen_diameter / 2, support_diameter / 2, int(seed))
        pattern = settle(scene_c, fabric, jnp.asarray(x0), rtol=max(rtol, 1e-6), max_steps=max_steps,
                         throw=False, progress=progress)
        index, weights = meshing.interpolation(cloth_c, cloth.uv)
        x0 = jnp.einsum("mk,mkc->mc", weights, pattern.positions[index])
        held = np.ones(scene.n_particles, bool)
        held[np.asarray(scene.free)] = False  # numpy: the scene is a constant here, even under jit
        x0 = jnp.where(held[:, None], scene.positions, x0)
    else:
        x0 = jnp.asarray(cusick_start(cloth, specimen_diameter / 2, support_diameter / 2, int(seed)))
    eq = settle(scene, fabric, x0, rtol=rtol, max_steps=max_steps, throw=throw, progress=progress)
    geometry = {"specimen_diameter": float(specimen_diameter), "support_diameter": float(support_diameter)}
    return _drape(scene, cloth, fabric, eq, "cusick", geometry)


def shadow_profile(drape: Drape, n_angles: int = 360) -> tuple[Float[Array, " M"], Float[Array, " M"]]:
    """Radius r(θ) of the drape's shadow (vertical projection) at n_angles polar angles, m.

    Exact for shadows that are star-shaped about the support axis (as Cusick drapes are):
    along each ray from the axis, the outermost crossing of a projected mesh edge.
    Differentiable in the positions (a max over smooth crossings).
    """
    theta = jnp.arange(n_angles) * (2 * jnp.pi / n_angles)
    return theta, _shadow_radii(drape.positions, drape.faces, int(n_angles))


@lru_jit  # compiled: op by op it took 0.25 s a call, a third of a coarse Cusick settle
def _shadow_radii(positions: Float[Array, "... N 3"], faces, n_angles: int) -> Float[Array, "... M"]:
    xy = positions[..., :2]
    e = faces[:, jnp.array([[0, 1], [1, 2], [2, 0]])].reshape(-1, 2)
    p0, d = xy[..., e[:, 0], :], xy[..., e[:, 1], :] - xy[..., e[:, 0], :]
    theta = jnp.arange(n_angles) * (2 * jnp.pi / n_angles)
    cross = lambda a, b: a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]

    def radius(t):
        ray = jnp.stack([jnp.cos(t), jnp.sin(t)])
        den = cross(ray, d)
        # edges (nearly) along the ray have no single crossing; their end points are
        # crossings of the neighbouring edges
        ok = jnp.abs(den) > 1e-9 * jnp.linalg.norm(d, axis=-1)
        den = jnp.where(ok, den, 1.0)
        dist, s = cross(p0, d) / den, cross(p0, ray) / den
        # a ray through a vertex must hit both of its edges despite round-off
        hit = ok & (s >= -1e-9) & (s <= 1 + 1e-9) & (dist > 0)
        return jnp.max(jnp.where(hit, dist, 0.0), axis=-1)

    r = lax.map(radius, theta, batch_size=24)
    return jnp.moveaxis(r, 0, -1)


def shadow_area(drape: Drape, n_angles: int = 360) -> Float[Array, ""]:
    """Area of the drape's shadow, m² (from `shadow_profile`)."""
    _, r = shadow_profile(drape, n_angles)
    return 0.5 * jnp.sum(r**2, axis=-1) * (2 * jnp.pi / n_angles)


def drape_coefficient(drape: Drape, n_angles: int = 360) -> Float[Array, ""]:
    """Cusick drape coefficient DC = (A_shadow − A_disc) / (A_specimen − A_disc).

    1 for a fabric that does not drape at all, 0 for one that hangs straight down.
    Differentiable in the positions."""
    g = drape.geometry_dict()
    a_disc = math.pi * (g["support_diameter"] / 2) ** 2
    a_spec = math.pi * (g["specimen_diameter"] / 2) ** 2
    return (shadow_area(drape, n_angles) - a_disc) / (a_spec - a_disc)


def node_count(drape: Drape, n_angles: int = 360) -> int:
    """Number of folds (nodes) of the drape's shadow (`count_nodes`). Not differentiable."""
    _, r = shadow_profile(drape, n_angles)
    r = np.asarray(r)
    if r.ndim != 1:
        raise ValueError("node_count takes one drape (use drape.unbatch(i) for a batch)")
    return count_nodes(r)


def count_nodes(radius: np.ndarray, smooth: int = 1) -> int:
    """Number of folds (nodes) in a shadow outline: peaks of the radii r(θ) (m, at equally
    spaced angles round the full circle) standing out by more than 10 % of their range
    (and 1 mm). `smooth`: width in samples of a circular moving average applied first (for
    a measured outline, whose noise would otherwise count as extra peaks)."""
    from scipy.signal import find_peaks

    r = np.asarray(radius, dtype=float)
    if smooth > 1:
        wrapped = np.concatenate([r[-smooth:], r, r[:smooth]])
        r = np.convolve(wrapped, np.ones(smooth) / smooth, "same")[smooth:-smooth]
    spread = float(r.max() - r.min())
    if spread < 1e-3:
        return 0
    tiled = np.concatenate([r, r, r])
    peaks, _ = find_peaks(tiled, prominence=max(0.1 * spread, 1e-3))
    return int(np.sum((peaks >= r.size) & (peaks < 2 * r.size)))


def measures(drape: Drape) -> dict:
    """The standard measurements of a lab drape, as plain floats (SI, angles in degrees)."""
    if drape.kind == "cusick":
        return {"drape_coefficient": float(drape_coefficient(drape)), "node_count": node_count(drape),
                "shadow_area_m2": float(shadow_area(drape))}
    if drape.kind == "cantilever":
        c = float(bending_length(drape))
        return {"chord_angle_deg": float(chord_angle(drape)), "tip_drop_m": float(tip_drop(drape)),
                "bending_length_m": c,
                "flexural_rigidity_N_m": float(drape.fabric.density) * GRAVITY * c**3}
    if drape.kind in ("tensile", "bias") and drape.force is not None:
        out = {"extension_m": float(drape.extension), "force_N": float(drape.force),
               "force_per_width_N_per_m": float(drape.force) / drape.geometry_dict()["width"]}
        if drape.kind == "bias":
            out["shear_angle_deg"] = float(shear_angle(drape))
        return out
    return {}
