"""A sewn garment as a fit's scene: its drape for any fabric, on the fold pattern of a scan.

A garment sewn from flat pattern pieces is multistable: sewn in fabrics 5 % apart, the
shipped skirt comes out ~5 mm apart (RMS), more than tripling its bend moves it, so a fit
that sews again at every fabric fits the fold pattern, not the fabric. Nor does
continuing from one drape help: from a skirt sewn 3× too stiff, the true fabric settles
4–14 mm away from the true skirt.

Worse, with no friction some of a garment's shape is not set by its fabric at all. The
skirt settled from three scans of one drape (1 mm noise each), in the true fabric and
with nothing holding it, came to rest turned about the body by 0.02–0.5° (up to 2.6 mm
at the hem), its folds 0.16–0.64 mm apart beyond that: where it stops depends on the start's
noise, and a fit follows it (8 % off in bend on one scan).

So each evaluation starts from the measurement and keeps it where the fabric has no say.
The garment is settled with every particle tethered to its scanned position
(`clothjax.Tethers`), at 1000× then 100×, 10× and 1× `TETHER`: the stiff tethers put it
on the scan's fold pattern (within ~0.3 mm of the true drape at 1 mm noise on the 2 cm
skirt: the cloth's own stiffness smooths the noise out) and the last, weak ones hold its
turn and its folds' drift. The drape is that last equilibrium; its implicit gradient comes
from `settle` as for the lab scenes.

The tethers need a point per particle. A registered scan has one already (markers, or a
template registered to the scan). An unregistered point cloud (any number of points
sampled anywhere on the garment's surface) is registered first (`register`): the garment
sewn in the fit's start fabric is pulled onto the scanned surface by stiff tethers whose
targets are each particle's projection onto the plane fitted to its nearest scanned
points, settled, projected again, until it stops moving (a non-rigid point-to-plane ICP).
The projections move a particle only along the surface's normal, so the registration
puts the garment on the scan's fold pattern without dragging its cloth across the surface
(pulled to its nearest scanned points instead, a garment bunches on every bump of the
noise: the skirt so tethered came to rest 2.6 mm from its 1 mm-noise scan at the true
bend, and its loss was least at 1.5× the bend). The projections are the scan the tethers
hold the garment to; the fit's loss stays the distances of the scanned points themselves
to the drape's surface.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float, Int
from scipy.spatial import cKDTree

from clothjax import Drape, Fabric, Scene, settle

TETHER = 1.0
"""Stiffness of the tethers that hold the drape to its scan, N/m³: a 1 mm offset pulls with
10⁻³ N/m², 1/2000 of the weight of a 0.2 kg/m² fabric. At 0.1 N/m³ the skirt drifted
again (up to 1.3 mm from the true drape, and a loss with jumps)."""

LOOSENING = (1000.0, 100.0, 10.0, 1.0)
"""The tethers' stiffness at each settle of an evaluation, × `TETHER`: pulled onto the
scan first (10³ N/m³: a 1 mm pull holds half a 0.2 kg/m² fabric's weight), then loosened."""

MAX_STEPS = 3000
"""Newton steps at most in each settle of an evaluation."""

NEIGHBOURS = 12
"""Scanned points in the plane fitted around each particle when registering a point cloud:
their mean takes a 1 mm noise down to ~0.3 mm along the normal."""

REACH = 0.02
"""A particle farther than this (m) from every scanned point is not tethered while
registering or fitting (the part of a garment a scan did not see)."""

MIN_COVERAGE = 0.1
"""The least share of a garment's particles within `REACH` of a scanned point for a point
cloud to be registered to it (a scan of the front alone covers about half)."""

REGISTRATION_ROUNDS = 10
"""Project-and-settle rounds at most when registering a point cloud (`register`)."""

REGISTRATION_TOLERANCE = 1e-4
"""Registration stops when no particle moved farther than this in a round, m."""


class GarmentSetup(eqx.Module):
    """A sewn garment and its registered scan, as data for the fit's compiled programs.

    Attributes:
        scene: the `Scene` the garment was sewn in (`SewnGarment.scene`: seams and contact
            as tightened).
        faces: (F, 3) its triangles; uv: (N, 2) its material coordinates, m.
        scan: (N, 3) the measured position of every particle, m (z up): a registered scan,
            or an unregistered one's `register`ed points.
        seen: (N,) 1 for a particle the scan saw (tethered to it), 0 for one it did not.
    """

    scene: Scene
    faces: Int[Array, "F 3"]
    uv: Float[Array, "N 2"]
    scan: Float[Array, "N 3"]
    seen: Float[Array, " N"]

    @classmethod
    def from_sewn(cls, sewn, scan, *, registered: bool | None = None, fabric: Fabric | None = None,
                  tether: float = TETHER, max_steps: int = MAX_STEPS) -> "GarmentSetup":
        """From a `clothjax.garment.SewnGarment` and its scan (M, 3), m.

        registered: True for one point per particle (M = N, in the mesh's order); False
        for a point cloud of M ≥ N points anywhere on the garment's surface, registered here
        (`register`, in `fabric`, default the garment's, with `tether` and `max_steps` as the
        fit's; sparser clouds are refused: the plane fitted around a particle would span
        several of the mesh's triangles); None (default): registered when M = N."""
        scan = _checked_points(scan)
        n = int(sewn.mesh.n_particles)
        registered = scan.shape[0] == n if registered is None else registered
        if registered and scan.shape != (n, 3):
            raise ValueError(f"a registered garment scan has one point per particle of the sewn garment, "
                             f"({n}, 3) m, got shape {scan.shape}")
        if scan.shape[0] < n:
            raise ValueError(f"an unregistered garment scan needs at least one point per particle of the sewn "
                             f"garment ({n}) to be registered to it, got {scan.shape[0]}")
        if sewn.scene is None:
            raise ValueError("the sewn garment has no scene to settle in (sew it with clothjax.garment.sew)")
        faces, uv = jnp.asarray(sewn.mesh.cloth.faces), jnp.asarray(sewn.mesh.cloth.uv)
        if registered:
            return cls(sewn.scene, faces, uv, jnp.asarray(scan), jnp.ones(n))
        points, seen = register(sewn, scan, sewn.fabric if fabric is None else fabric, tether=tether,
                                max_steps=max_steps)
        return cls(sewn.scene, faces, uv, jnp.asarray(points), jnp.asarray(seen))


def _checked_points(scan) -> np.ndarray:
    scan = np.asarray(scan, dtype=float)
    if scan.ndim != 2 or scan.shape[1] != 3 or len(scan) < 3:
        raise ValueError(f"a garment scan is an (M, 3) array of points in m, M ≥ 3, got shape {scan.shape}")
    if not np.all(np.isfinite(scan)):
        raise ValueError("the garment scan contains NaN or infinite coordinates")
    return scan


def project_onto_scan(x: np.ndarray, tree: cKDTree, points: np.ndarray,
                      neighbours: int = NEIGHBOURS, reach: float = REACH) -> tuple[np.ndarray, np.ndarray]:
    """Each particle's foot on the scanned surface: its projection onto the plane fitted (least
    squares) to its `neighbours` nearest scanned `points` ((M, 3), in the k-d `tree`).

    Returns (N, 3) projections, m, and (N,) 1 where the nearest scanned point lies within
    `reach` m, else 0 (there the projection is the particle itself)."""
    k = min(neighbours, len(points))
    dist, idx = tree.query(x, k=k)
    dist, idx = dist.reshape(len(x), k), idx.reshape(len(x), k)
    near = points[idx]  # (N, k, 3)
    centre = near.mean(1)
    spread = near - centre[:, None, :]
    _, vectors = np.linalg.eigh(np.einsum("nki,nkj->nij", spread, spread))
    normal = vectors[:, :, 0]  # the direction of least spread
    feet = x - np.sum((x - centre) * normal, 1, keepdims=True) * normal
    seen = dist[:, 0] <= reach
    return np.where(seen[:, None], feet, x), seen.astype(float)


def surface_points(positions: ArrayLike, faces: ArrayLike, count: int, noise: float = 0.0,
                   seed: int = 0) -> np.ndarray:
    """A synthetic unregistered scan: `count` points spread evenly (by area) over the surface
    of the triangles `faces` (F, 3) on `positions` (N, 3) m, not at its particles, each
    coordinate with `noise` m of Gaussian noise. Returns (count, 3), m."""
    import trimesh

    surface = trimesh.Trimesh(np.asarray(positions, float), np.asarray(faces), process=False)
    points, _ = trimesh.sample.sample_surface(surface, int(count), seed=seed)
    return points + np.random.default_rng(seed + 1).normal(0.0, noise, points.shape)


def register(sewn, scan, fabric: Fabric | None = None, *, tether: float = TETHER, max_steps: int = MAX_STEPS,
             rounds: int = REGISTRATION_ROUNDS, tolerance: float = REGISTRATION_TOLERANCE,
             progress=None) -> tuple[np.ndarray, np.ndarray]:
    """A point cloud registered to a sewn garment: a point on the scanned surface per particle.

    The garment (`sewn`, a `SewnGarment`, in `fabric`, default its own) is settled with every
    particle the scan saw tethered, at the first `LOOSENING` stiffness × `tether`, to its
    projection onto the scanned surface (`project_onto_scan`), then projected again from
    where it came to rest, until no particle moves more than `tolerance` m in a round or
    `rounds` rounds (see the module's text).

    Args:
        scan: (M, 3) scanned points anywhere on the garment's surface, m (z up), in any order.
        progress: optional callback(round, largest_move_m).

    Returns:
        (N, 3) the registered scan (the projections from the last drape), m, and (N,) 1
        for a particle the scan saw, 0 for one farther than `REACH` from every scanned point.
    """
    points = _checked_points(scan)
    fabric = sewn.fabric if fabric is None else fabric
    tree = cKDTree(points)
    x = np.asarray(sewn.positions, dtype=float)
    stiffness = LOOSENING[0] * tether
    held = sewn.scene
    for k in range(rounds):
        feet, seen = project_onto_scan(x, tree, points)
        if k == 0 and seen.mean() < MIN_COVERAGE:
            raise ValueError(f"the scan lies within {100 * REACH:g} cm of only {100 * seen.mean():.1f} % of the sewn "
                             f"garment's particles: is it in the garment's frame (z up, metres, on the same body)?")
        scene = held.tethered(feet, stiffness, seen)
        settled = np.asarray(settle(scene, fabric, x, max_steps=max_steps, throw=False).positions)
        if not np.all(np.isfinite(settled)):
            raise RuntimeError("registering the scan to the garment diverged (NaN positions): check the fabric's "
                               "parameters and that the scan is of this garment")
        moved = float(np.max(np.linalg.norm(settled - x, axis=1)))
        x = settled
        if progress is not None:
            progress(k + 1, moved)
        if moved <= tolerance:
            break
    return project_onto_scan(x, tree, points)


def garment_drape(fabric: Fabric, setup: GarmentSetup, settled: Float[Array, "N 3"] | None = None, *,
                  start: Float[Array, "N 3"] | None = None, tether: float = TETHER,
                  max_steps: int = MAX_STEPS) -> Drape:
    """The garment's drape in `fabric`, held to its scan by tethers of `tether` N/m³ (see
    the module's text), from the scan through the `LOOSENING` settles.

    `settled`: that drape's equilibrium, found earlier: only differentiated there
    (`settle`'s max_steps=0). `start`: instead of the scan, continue from this drape
    (N, 3), m, settled at a nearby fabric: one settle at the last tethers, which stays on
    that drape's fold pattern (the finite differences of a fit's uncertainty; from the
    scan, a step of 0.1 % in bend can land on another pattern). Does not raise:
    `converged` says whether every settle did."""
    held = setup.scene.tethered(setup.scan, tether, setup.seen)
    if settled is not None:
        eq = settle(held, fabric, settled, max_steps=0, throw=False)
        converged = eq.converged
    else:
        # from the scan through every loosening, or from a nearby drape at the last tethers
        x, factors = (setup.scan, LOOSENING) if start is None else (jnp.asarray(start), LOOSENING[-1:])
        converged = jnp.asarray(True)
        for factor in factors:
            # only the stiffness changes: every settle runs the same compiled solver
            scene = eqx.tree_at(lambda s: s.tethers.stiffness, held, jnp.asarray(factor * tether, dtype=float))
            eq = settle(scene, fabric, x, max_steps=max_steps, throw=False)
            x, converged = eq.positions, converged & eq.converged
    return Drape(positions=eq.positions, faces=setup.faces, uv=setup.uv, fabric=fabric,
                 held=~setup.scene.is_free, steps=eq.steps, residual=eq.residual, converged=converged,
                 kind="garment")


__all__ = ["GarmentSetup", "LOOSENING", "MAX_STEPS", "MIN_COVERAGE", "NEIGHBOURS", "REACH", "REGISTRATION_ROUNDS",
           "REGISTRATION_TOLERANCE", "TETHER", "garment_drape", "project_onto_scan", "register", "surface_points"]
