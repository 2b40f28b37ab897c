"""One measurement of a fabric and how far a simulated drape is from it.

A `Term` ties a scene (`"cantilever"`, `"cusick"` or a callable `fabric -> Drape`) to a
target (`PointCloud` or `ShadowContour`) and gives the residual vector, in units of the
measurement noise, that the fit drives to zero:

- a point cloud against any scene: robust point-to-surface distances of every measured
  point (one-sided, so partial scans are fine). For Cusick, whose folds form at random
  angles, the measured points are first laid onto the simulated folds by a rotation about
  the vertical axis (and a mirror if that fits better): the rotation angle is found from
  the shadow profiles at the start and then fitted with the fabric, as a nuisance
  parameter;
- a shadow contour against a Cusick scene: block means of the sorted radius profiles
  (rotation and mirror invariant, `shadow_quantiles`) of the measured and simulated
  shadows, with a noise that adds the spread between repeats of the test (`fold_spread`).
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from clothjax import Drape, Fabric, lab

from . import losses
from .targets import PointCloud, ShadowContour, check_units, load_target

SCENES = ("cantilever", "cusick")

N_ANGLES = 360
"""Angles at which shadow contours are compared."""

QUANTILES = 12
"""A shadow contour is compared as the means of this many equal blocks of its sorted radii:
neighbouring radii of one outline are strongly correlated, and a Cusick drape holds about
as many independent numbers as it has folds; 360 residuals would overstate what it tells."""

FOLD_SEEDS = 2
"""Extra fold patterns simulated at the start to measure how much a repeat of the test varies."""


def shadow_quantiles(radius: Float[Array, "... 360"]) -> Float[Array, "... 12"]:
    """Rotation- and mirror-invariant summary of a shadow profile: block means of its sorted
    radii (m), from the deepest trough to the highest fold crest."""
    r = losses.sorted_radii(radius)
    return r.reshape(*r.shape[:-1], QUANTILES, -1).mean(-1)


def run_scene(scene: str | Callable, fabric: Fabric, kwargs: tuple, start=None) -> Drape:
    """The drape of `scene` for `fabric` (lab scenes do not throw: a fit handles failures).
    `start`: a Cusick start shape to continue from (see `lab.cusick`)."""
    kw = dict(kwargs)
    if scene == "cantilever":
        return lab.cantilever(fabric, throw=False, **kw)
    if scene == "cusick":
        return lab.cusick(fabric, throw=False, start=start, **kw)
    return scene(fabric, **kw)


def _scene_scale(scene, kwargs: dict, drape: Drape | None) -> float:
    """Characteristic size of the scene, m (to catch targets in the wrong units)."""
    if scene == "cantilever":
        return float(kwargs.get("length", 0.15))
    if scene == "cusick":
        return float(kwargs.get("specimen_diameter", 0.30)) / 2
    p = np.asarray(drape.positions)
    return float(np.max(p.max(0) - p.min(0)))


class Term(eqx.Module):
    """A measurement and its residuals.

    Attributes:
        scene: "cantilever", "cusick" or a callable fabric -> Drape (static).
        kwargs: the scene's keyword arguments as sorted (name, value) pairs (static).
        kind: "points" or "contour" (static).
        data: (M, 3) measured points, m (mirrored if `mirror`), or (360,) sorted shadow radii, m.
        noise: measurement noise σ, m: residuals are distances / σ. For a shadow contour it
            includes the spread between repeats of the test (fold patterns differ).
        phased: whether a rotation about the vertical axis is fitted (Cusick point clouds).
        mirror: whether the measured points were mirrored (y → −y) to match the folds.
        start: for Cusick, the drape at the start fabric: every evaluation continues from
            its folds, so the loss is smooth in the fabric (a Cusick specimen is
            multistable: re-forming folds from scratch would jump between fold patterns).
    """

    scene: str | Callable = eqx.field(static=True)
    kwargs: tuple = eqx.field(static=True)
    kind: str = eqx.field(static=True)
    data: Float[Array, "..."]
    noise: Float[Array, ""]
    phased: bool = eqx.field(static=True)
    mirror: bool = eqx.field(static=True)
    start: Float[Array, "N 3"] | None = None

    @property
    def n_nuisance(self) -> int:
        return int(self.phased)

    @property
    def size(self) -> int:
        return int(self.data.shape[0])

    def drape(self, fabric: Fabric) -> Drape:
        return run_scene(self.scene, fabric, self.kwargs, self.start)

    def residuals(self, drape: Drape, nuisance: Float[Array, " q"]) -> Float[Array, " M"]:
        """Robust residuals (units of the noise) of `drape` against the measurement; NaN
        where the drape did not settle."""
        if self.kind == "contour":
            _, r = lab.shadow_profile(drape, N_ANGLES)
            raw = (shadow_quantiles(r) - self.data) / self.noise
        else:
            points = losses.rotate_z(self.data, nuisance[0]) if self.phased else self.data
            raw = losses.point_to_surface(points, drape.positions, drape.faces) / self.noise
        return jnp.where(drape.converged, losses.robust(raw), jnp.nan)

    def aligned_target(self, nuisance) -> np.ndarray:
        """The measured points as compared with the drape (rotated onto its folds), m."""
        if self.kind != "points":
            return np.asarray(self.data)
        return np.asarray(losses.rotate_z(self.data, nuisance[0]) if self.phased else self.data)


def fold_spread(scene, fabric: Fabric, kwargs: dict, drape: Drape) -> float:
    """How much the shadow summary of one drape varies between repeats of the test, m:
    the RMS difference between fold patterns (`FOLD_SEEDS` more seeds) over √2."""
    if scene != "cusick":
        return 0.0
    seed = int(kwargs.get("seed", 0))
    rest = {k: v for k, v in kwargs.items() if k != "seed"}
    profiles = [lab.shadow_profile(drape, N_ANGLES)[1]]
    for k in range(1, FOLD_SEEDS + 1):
        profiles.append(lab.shadow_profile(lab.cusick(fabric, seed=seed + k, throw=False, **rest), N_ANGLES)[1])
    q = np.asarray(shadow_quantiles(jnp.stack(profiles)))
    diffs = [q[i] - q[j] for i in range(len(q)) for j in range(i)]
    return float(np.sqrt(np.mean(np.square(diffs)) / 2))


def make_term(scene, target, kwargs: dict, start: Fabric, noise: float) -> tuple[Term, np.ndarray]:
    """Build a Term from user input; returns it and its initial nuisance parameters.

    Runs the scene once at the start fabric (to check the target's units against the
    drape and to align a Cusick scan's phase)."""
    if not (isinstance(scene, str) and scene in SCENES) and not callable(scene):
        raise ValueError(f"scene must be one of {', '.join(SCENES)} or a callable fabric -> Drape, got {scene!r}")
    kwargs = dict(kwargs)
    noise = float(kwargs.pop("noise", noise))
    if not (np.isfinite(noise) and noise > 0):
        raise ValueError(f"noise must be a positive distance in metres, got {noise}")
    target = load_target(target, pixel_size=kwargs.pop("pixel_size", None), center=kwargs.pop("center", None))
    items = tuple(sorted(kwargs.items()))
    drape = run_scene(scene, start, items)
    continue_from = drape.positions if scene == "cusick" else None
    check_units(target, _scene_scale(scene, kwargs, drape),
                what=f"the {scene} scene" if isinstance(scene, str) else "the scene")
    if isinstance(target, ShadowContour):
        if scene == "cantilever":
            raise ValueError("a shadow contour is a Cusick measurement: fit it with the cusick scene")
        data = np.asarray(shadow_quantiles(jnp.asarray(target.resample(N_ANGLES))))
        noise = float(np.hypot(noise, fold_spread(scene, start, kwargs, drape)))
        return Term(scene, items, "contour", jnp.asarray(data), jnp.asarray(noise), False, False,
                    continue_from), np.zeros(0)
    assert isinstance(target, PointCloud)
    points = np.asarray(target.points, float)
    if scene != "cusick":
        return Term(scene, items, "points", jnp.asarray(points), jnp.asarray(noise), False, False), np.zeros(0)
    radius, covered = losses.binned_profile(points, N_ANGLES)  # Cusick scan from here on
    _, model = lab.shadow_profile(drape, N_ANGLES)
    angle, mirror = losses.align_phase(radius, covered, np.asarray(model))
    if mirror:
        points = points * np.array([1.0, -1.0, 1.0])
    return (Term(scene, items, "points", jnp.asarray(points), jnp.asarray(noise), True, mirror, continue_from),
            np.array([angle]))


__all__ = ["N_ANGLES", "QUANTILES", "SCENES", "Term", "fold_spread", "make_term", "run_scene", "shadow_quantiles"]
