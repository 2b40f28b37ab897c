"""One measurement of a fabric and how far a simulated drape is from it.

A `Term` ties a scene (`"cantilever"`, `"cusick"`, `"tensile"`, `"bias"` or a callable
`fabric -> Drape`) to a target (`PointCloud`, `ShadowContour`, `ForceExtension` or
`ShearAngles`) and gives the residual vector, in units of the measurement noise, that the
fit drives to zero:

- a point cloud against a cantilever, a pulled specimen or a custom scene: robust
  point-to-surface distances of every measured point (one-sided, so partial scans are fine);
- a force–extension record against the tensile or bias-extension test: the simulated clamp
  force at each extension minus the reading, N (noise: `FORCE_NOISE` of each reading
  unless given);
- central shear angles against the bias-extension test, degrees (noise `ANGLE_NOISE`);
- anything against a Cusick scene, whose folds form at random angles and in a pattern no
  simulation reproduces exactly: block means of the sorted radii of the shadow
  (`shadow_quantiles`, invariant to rotation, mirroring and where the folds fell). A 3D
  scan gives its shadow as the outermost radius in each angular bin it covers. The noise
  adds the spread between repeats of the test (`fold_spread`).
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from clothjax import Drape, Fabric, lab

from . import losses
from .targets import ForceExtension, ShadowContour, ShearAngles, check_units, load_target

SCENES = ("cantilever", "cusick", "tensile", "bias")

PULL_SCENES = ("tensile", "bias")
"""The scenes that pull a specimen between two clamps (`lab.tensile`, `lab.bias_extension`)."""

FORCE_NOISE = 0.005
"""Default noise of a force reading, relative to the reading: a class 0.5 testing machine
(ISO 7500-1) reads within ±0.5 %."""

ANGLE_NOISE = 1.0
"""Default noise of a shear angle measured on a photograph, degrees."""

UNITS = {"points": "m", "contour": "m", "force": "N", "angle": "deg"}
"""The unit of each kind of term's data, noise and residual distances."""

N_ANGLES = 360
"""Angles at which shadow contours are compared."""

QUANTILES = 12
"""A shadow contour is compared as the means of this many equal blocks of its sorted radii:
neighbouring radii of one outline are strongly correlated, and a Cusick drape holds about
as many independent numbers as it has folds; 360 residuals would overstate what it tells."""

FOLD_SEEDS = 2
"""Extra fold patterns simulated at the start to measure how much a repeat of the test varies."""

FOLD_SEARCH = 8
"""Fold patterns (start ripples) `refold` tries for one with the measured number of folds."""

NODE_SMOOTHING = 7
"""Width (in samples of N_ANGLES) of the moving average before a measured outline's folds are
counted: at 1-2 mm noise on the radii, unsmoothed noise counts as extra folds."""


def shadow_quantiles(radius: Float[Array, "... 360"]) -> Float[Array, "... 12"]:
    """Rotation- and mirror-invariant summary of a shadow profile: block means of its sorted
    radii (m), from the deepest trough to the highest fold crest."""
    r = losses.sorted_radii(radius)
    return r.reshape(*r.shape[:-1], QUANTILES, -1).mean(-1)


def run_scene(scene: str | Callable, fabric: Fabric, kwargs: tuple, start=None, solved: bool = False) -> Drape:
    """The drape of `scene` for `fabric` (lab scenes do not throw: a fit handles failures).

    `start`: for a lab scene, a start shape to continue from (see `lab.cusick`); with
    `solved`, the equilibrium itself, settled earlier: the drape is then only checked
    there, which gives its implicit gradient without the solver (`settle`'s max_steps=0)."""
    kw = dict(kwargs)
    if solved:
        kw["max_steps"] = 0
    if scene == "cantilever":
        return lab.cantilever(fabric, throw=False, start=start, **kw)
    if scene == "cusick":
        return lab.cusick(fabric, throw=False, start=start, **kw)
    if scene == "tensile":
        return lab.tensile(fabric, throw=False, start=start, **kw)
    if scene == "bias":
        return lab.bias_extension(fabric, throw=False, start=start, **kw)
    return scene(fabric, **kw)


def reseeded(kwargs: tuple, offset: int) -> tuple:
    """Scene kwargs (sorted (name, value) pairs) with the fold seed moved on by `offset`:
    another repeat of the same test."""
    given = dict(kwargs)
    return tuple(sorted({**given, "seed": int(given.get("seed", 0)) + offset}.items()))


def _scene_scale(scene, kwargs: dict, drape: Drape | None) -> float:
    """Characteristic size of the scene, m (to catch targets in the wrong units)."""
    if scene == "cantilever":
        return float(kwargs.get("length", 0.15))
    if scene == "cusick":
        return float(kwargs.get("specimen_diameter", 0.30)) / 2
    if scene in PULL_SCENES:
        return float(kwargs.get("length", 0.20 if scene == "tensile" else 0.30))
    p = np.asarray(drape.positions)
    return float(np.max(p.max(0) - p.min(0)))


class Term(eqx.Module):
    """A measurement and its residuals.

    Attributes:
        scene: one of `SCENES` or a callable fabric -> Drape (static).
        kwargs: the scene's keyword arguments as sorted (name, value) pairs (static).
        kind: "points", "contour", "force" or "angle" (static; units in `UNITS`).
        data: (M, 3) measured points, m; (QUANTILES,) shadow summary, m; (K,) forces, N;
            or (K,) central shear angles, degrees.
        noise: measurement noise σ in the data's units, () or one per datum: residuals are
            differences / σ. For a shadow it includes the spread between repeats of the
            test (fold patterns differ).
        start: for Cusick, a drape whose folds every evaluation continues from, so the loss
            is smooth in the fabric (re-forming folds from scratch would jump between fold
            patterns of the multistable specimen).
        nodes: for a Cusick shadow contour, its number of folds (−1 if not known, as for a
            scan): `refold` forms folds with this count where it can.
    """

    scene: str | Callable = eqx.field(static=True)
    kwargs: tuple = eqx.field(static=True)
    kind: str = eqx.field(static=True)
    data: Float[Array, "..."]
    noise: Float[Array, ""]
    start: Float[Array, "N 3"] | None = None
    nodes: Int[Array, ""] = eqx.field(default_factory=lambda: jnp.asarray(-1))

    @property
    def size(self) -> int:
        return int(self.data.shape[0])

    @property
    def unit(self) -> str:
        """The unit of the data, the noise and the residual distances."""
        return UNITS[self.kind]

    @property
    def in_lab(self) -> bool:
        """Whether the scene is one of `SCENES` (which can differentiate a drape settled earlier)."""
        return isinstance(self.scene, str)

    def drape(self, fabric: Fabric, settled: Float[Array, "N 3"] | None = None) -> Drape:
        """The drape at `fabric`. `settled`: its equilibrium, solved earlier by `drape(fabric)`
        (lab scenes only): not solved again, only differentiated (see `run_scene`)."""
        if settled is None:
            return run_scene(self.scene, fabric, self.kwargs, self.start)
        return run_scene(self.scene, fabric, self.kwargs, settled, solved=True)

    def residuals(self, drape: Drape) -> Float[Array, " M"]:
        """Robust residuals (units of the noise) of `drape` against the measurement; NaN
        where the drape did not settle."""
        return jnp.where(jnp.all(drape.converged), losses.robust(self.differences(drape) / self.noise), jnp.nan)

    def differences(self, drape: Drape) -> Float[Array, " M"]:
        """Simulated minus measured, in the data's units (`unit`); for a point cloud the
        (non-negative) distance of each point to the drape's surface."""
        if self.kind == "contour":
            _, r = lab.shadow_profile(drape, N_ANGLES)
            return shadow_quantiles(r) - self.data
        if self.kind == "force":
            return drape.force - self.data
        if self.kind == "angle":
            return lab.shear_angle(drape) - self.data
        return losses.point_to_surface(self.data, drape.positions, drape.faces)


def fold_spread(scene, fabric: Fabric, kwargs: dict, drape: Drape) -> float:
    """How much the shadow summary of one drape varies between repeats of the test, m:
    the RMS difference between fold patterns (`FOLD_SEEDS` more seeds) over √2."""
    if scene != "cusick":
        return 0.0
    items = tuple(sorted(kwargs.items()))
    profiles = [lab.shadow_profile(drape, N_ANGLES)[1]]
    for k in range(1, FOLD_SEEDS + 1):
        profiles.append(lab.shadow_profile(run_scene(scene, fabric, reseeded(items, k)), N_ANGLES)[1])
    q = np.asarray(shadow_quantiles(jnp.stack(profiles)))
    diffs = [q[i] - q[j] for i in range(len(q)) for j in range(i)]
    return float(np.sqrt(np.mean(np.square(diffs)) / 2))


def _check_cantilever(fabric: Fabric, kwargs: dict) -> None:
    """Raise as `lab.cantilever(fabric, **kwargs)` would for unknown or invalid arguments."""
    inspect.signature(lab.cantilever).bind(fabric, **kwargs)
    geometry = inspect.signature(lab.cantilever_scene).parameters
    lab.cantilever_scene(**{k: v for k, v in kwargs.items() if k in geometry})


def make_term(scene, target, kwargs: dict, start: Fabric, noise: float) -> Term:
    """Build a Term from user input.

    Runs a Cusick or custom scene once at the start fabric (for folds to continue from, and
    to check the target's units against the drape); a cantilever's size and arguments are
    checked without simulating it (the fit's first evaluation does that)."""
    if not (isinstance(scene, str) and scene in SCENES) and not callable(scene):
        raise ValueError(f"scene must be one of {', '.join(SCENES)} or a callable fabric -> Drape, got {scene!r}")
    kwargs = dict(kwargs)
    if isinstance(target, (ForceExtension, ShearAngles)):
        if scene not in PULL_SCENES:
            raise ValueError(f"a {type(target).__name__} record is a tensile or bias-extension measurement: "
                             "fit it with the tensile or bias scene")
        return _reading_term(scene, target, kwargs, start)
    noise = float(kwargs.pop("noise", noise))
    if not (np.isfinite(noise) and noise > 0):
        raise ValueError(f"noise must be a positive distance in metres, got {noise}")
    if scene in PULL_SCENES:
        extension = kwargs.get("extension")
        if extension is None or np.ndim(extension) != 0:
            raise ValueError(f"a scan of a {scene} specimen needs the one extension (m) at which it was taken")
    target = load_target(target, pixel_size=kwargs.pop("pixel_size", None), center=kwargs.pop("center", None))
    items = tuple(sorted(kwargs.items()))
    drape = _check_cantilever(start, kwargs) if scene == "cantilever" else run_scene(scene, start, items)
    continue_from = drape.positions if scene == "cusick" else None
    check_units(target, _scene_scale(scene, kwargs, drape),
                what=f"the {scene} scene" if isinstance(scene, str) else "the scene")
    nodes = -1
    if isinstance(target, ShadowContour):
        if scene == "cantilever" or scene in PULL_SCENES:
            raise ValueError("a shadow contour is a Cusick measurement: fit it with the cusick scene")
        radii = target.resample(N_ANGLES)
        nodes = lab.count_nodes(radii, smooth=NODE_SMOOTHING)
    elif scene == "cusick":
        radii = scan_shadow(target.points)  # sorted radii: a scan's folds are not counted
    else:
        return Term(scene, items, "points", jnp.asarray(target.points), jnp.asarray(noise))
    data = np.asarray(shadow_quantiles(jnp.asarray(radii)))
    noise = float(np.hypot(noise, fold_spread(scene, start, kwargs, drape)))
    return Term(scene, items, "contour", jnp.asarray(data), jnp.asarray(noise), continue_from, jnp.asarray(nodes))


def _reading_term(scene: str, target, kwargs: dict, start: Fabric) -> Term:
    """A Term for a pull test's force–extension record or shear angles. The noise is the
    term's `noise` (N or degrees, one value or one per reading), else `relative_noise`
    × each force reading (default `FORCE_NOISE`), or `ANGLE_NOISE` degrees."""
    if "extension" in kwargs:
        raise ValueError("the readings give their own extensions: do not pass extension= as well")
    is_force = isinstance(target, ForceExtension)
    if not is_force and scene != "bias":
        raise ValueError("shear angles are a bias-extension measurement: fit them with the bias scene")
    data = np.asarray(target.force if is_force else target.angle)
    relative = kwargs.pop("relative_noise", None)
    noise = kwargs.pop("noise", None)
    if noise is not None and relative is not None:
        raise ValueError("give noise (absolute) or relative_noise, not both")
    if noise is None:
        if is_force:
            relative = FORCE_NOISE if relative is None else float(relative)
            if not (np.isfinite(relative) and relative > 0):
                raise ValueError(f"relative_noise must be a positive fraction, got {relative}")
            # a reading of zero still has the machine's resolution: a floor of 0.1 % of the largest
            noise = relative * np.maximum(np.abs(data), 1e-3 * np.abs(data).max())
        else:
            noise = ANGLE_NOISE
    noise = np.broadcast_to(np.asarray(noise, dtype=float), data.shape).copy()
    unit = "N" if is_force else "degrees"
    if not (np.all(np.isfinite(noise)) and np.all(noise > 0)):
        raise ValueError(f"noise must be positive and finite, in {unit}")
    length = _scene_scale(scene, kwargs, None)
    if target.extension.max() >= length:
        raise ValueError(f"an extension of {target.extension.max():g} m is not smaller than the "
                         f"{length:g} m specimen: extensions are in metres")
    kwargs["extension"] = tuple(float(e) for e in target.extension)
    items = tuple(sorted(kwargs.items()))
    run_scene(scene, start, items)  # checks the scene's arguments (a few Newton steps)
    return Term(scene, items, "force" if is_force else "angle", jnp.asarray(data), jnp.asarray(noise))


MIN_COVERAGE = 0.25
"""A Cusick scan must see at least this fraction of the rim (a few folds)."""


def scan_shadow(points: np.ndarray) -> np.ndarray:
    """The shadow radii of a Cusick scan, m, (N_ANGLES,): the outermost horizontal radius in
    each angular bin the scan covers, resampled over sorted order so that a partial scan
    stands for the whole rim (its folds are a sample of the drape's). The scan must be
    dense enough to catch the hem in every degree of the rim it covers (tens of thousands
    of points, as structured-light scanners give)."""
    radius, covered = losses.binned_profile(points, N_ANGLES)
    if covered.mean() < MIN_COVERAGE:
        raise ValueError(f"the Cusick scan covers only {covered.mean():.0%} of the rim's angles: "
                         f"need at least {MIN_COVERAGE:.0%} (several folds)")
    if covered.mean() < 0.9:
        warnings.warn(f"the Cusick scan covers {covered.mean():.0%} of the rim: its shadow is compared as if the "
                      "folds it shows were typical of the whole drape, which biases the fit if they are not",
                      stacklevel=4)
    r = np.sort(radius[covered])
    return np.interp(np.linspace(0, 1, N_ANGLES), np.linspace(0, 1, r.size), r)


def refold(term: Term, fabric: Fabric) -> Term:
    """The term with its Cusick folds formed afresh at `fabric` (a term without folds is
    returned unchanged).

    Continuation keeps the fold pattern of the start fabric, and a pattern formed in a
    fabric twice as stiff or half as stiff is not one this fabric would form: it biases the
    fit (by up to +19 % in B from a 2× start, `experiments/cusick_repeatability.py`). So
    does a pattern with another number of folds than the measured one (about 6 % in B per
    fold). Folds are formed from the scene's seed and, if the measured outline's fold
    count is known and the pattern has another, from up to `FOLD_SEARCH` − 1 further
    seeds: the first pattern with the measured count is taken, else the first of those
    nearest to it."""
    if term.start is None:
        return term
    seed = int(dict(term.kwargs).get("seed", 0))
    wanted, best, best_miss = int(term.nodes), None, np.inf
    for k in range(FOLD_SEARCH if wanted >= 0 else 1):
        fresh = run_scene(term.scene, fabric, reseeded(term.kwargs, k))
        if not bool(fresh.converged):
            continue
        miss = abs(lab.node_count(fresh) - wanted) if wanted >= 0 else 0
        if k and miss < best_miss:
            # another seed turns the disc mesh too: turn the drape back onto the term's
            # mesh (the same particles, turned) and settle it there
            turn = lab.cusick_rotation(seed) - lab.cusick_rotation(seed + k)
            c, s = np.cos(turn), np.sin(turn)
            turned = np.asarray(fresh.positions) @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])
            fresh = run_scene(term.scene, fabric, term.kwargs, start=turned)
            if not bool(fresh.converged):
                continue
            miss = abs(lab.node_count(fresh) - wanted)
        if miss < best_miss:
            best, best_miss = fresh, miss
        if miss == 0:
            break
    return term if best is None else eqx.tree_at(lambda t: t.start, term, best.positions)


__all__ = ["ANGLE_NOISE", "FORCE_NOISE", "PULL_SCENES", "UNITS", "FOLD_SEARCH", "MIN_COVERAGE", "N_ANGLES", "NODE_SMOOTHING", "QUANTILES", "SCENES", "Term", "fold_spread", "make_term", "refold", "reseeded", "run_scene",
           "scan_shadow", "shadow_quantiles"]
