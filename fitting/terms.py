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

import dataclasses
import inspect
import warnings
from collections.abc import Callable

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from clothjax import Drape, Fabric, lab
from clothjax.fabric import KES_B, KES_G

from . import losses
from .garments import MAX_STEPS, TETHER, GarmentSetup, garment_drape
from .targets import (KES, LAB_NUMBERS, BendingLength, DrapeCoefficient, ForceExtension, PointCloud, ShadowContour,
                      ShearAngles, check_units, load_target)
from .threads import each

SCENES = ("cantilever", "cusick", "tensile", "bias", "kes", "garment")
"""The built-in scenes. "kes" simulates nothing: the Kawabata instruments measure the
fabric's stiffness itself, and a `KES` reading is compared with the fabric's values.
"garment" is a sewn garment (`garment=` a `clothjax.garment.SewnGarment`) against its
scan, registered or a point cloud (`fitting.garments`)."""

PULL_SCENES = ("tensile", "bias")
"""The scenes that pull a specimen between two clamps (`lab.tensile`, `lab.bias_extension`)."""

FORCE_NOISE = 0.005
"""Default noise of a force reading, relative to the reading: a class 0.5 testing machine
(ISO 7500-1) reads within ±0.5 %."""

ANGLE_NOISE = 1.0
"""Default noise of a shear angle measured on a photograph, degrees."""

UNITS = {"points": "m", "contour": "m", "force": "N", "angle": "deg", "length": "m", "kes": "KES", "dc": "DC"}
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


def run_scene(scene: str | Callable, fabric: Fabric, kwargs: tuple, start=None, solved: bool = False,
              setup=None) -> Drape:
    """The drape of `scene` for `fabric` (lab scenes do not throw: a fit handles failures).

    `start`: for a lab scene, a start shape to continue from (see `lab.cusick`); with
    `solved`, the equilibrium itself, settled earlier: the drape is then only checked
    there, which gives its implicit gradient without the solver (`settle`'s max_steps=0).
    `setup`: a cantilever's or tensile test's (cloth, scene) as data (see `Term.shared`),
    or a garment's `GarmentSetup` (needed)."""
    kw = dict(kwargs)
    if solved:
        kw["max_steps"] = 0
    if scene == "cantilever":
        return lab.cantilever(fabric, throw=False, start=start, setup=setup, **kw)
    if scene == "cusick":
        return lab.cusick(fabric, throw=False, start=start, **kw)
    if scene == "tensile":
        return lab.tensile(fabric, throw=False, start=start, setup=setup, **kw)
    if scene == "bias":
        return lab.bias_extension(fabric, throw=False, start=start, **kw)
    if scene == "kes":
        return _fabric_only(fabric)
    if scene == "garment":
        return garment_drape(fabric, setup, start if solved else None, start=None if solved else start, **kw)
    return scene(fabric, **kw)


def _fabric_only(fabric: Fabric) -> Drape:
    """The "drape" of the "kes" scene: no cloth, only the fabric, whose values are compared."""
    return Drape(positions=jnp.zeros((0, 3)), faces=jnp.zeros((0, 3), jnp.int32), uv=jnp.zeros((0, 2)),
                 fabric=fabric, held=jnp.zeros(0, bool), steps=jnp.asarray(0), residual=jnp.asarray(0.0),
                 converged=jnp.asarray(True), kind="kes")


KES_FIELDS = {
    "B_warp": lambda f: f.bend[..., 0] / KES_B,
    "B_weft": lambda f: f.bend[..., 1] / KES_B,
    "G": lambda f: f.shear / KES_G,
}
"""The fabric's KES-F values, in KES units (gf·cm²/cm, gf/(cm·deg))."""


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
        kind: "points", "contour", "force", "angle", or a lab number: "length" (bending
            length), "kes" (KES-F readings), "dc" (drape coefficient) (static; units in
            `UNITS`).
        data: (M, 3) measured points, m; (QUANTILES,) shadow summary, m; (K,) forces, N;
            (K,) central shear angles, degrees; (1,) bending length, m; (K,) KES readings
            (the `KES_FIELDS` named by the kwargs' "fields"); or (1,) drape coefficient.
        noise: measurement noise σ in the data's units, () or one per datum: residuals are
            differences / σ. For a shadow it includes the spread between repeats of the
            test (fold patterns differ).
        start: for Cusick, a drape whose folds every evaluation continues from, so the loss
            is smooth in the fabric (re-forming folds from scratch would jump between fold
            patterns of the multistable specimen). For a garment, normally None (settled
            from its scan); a drape to continue from for the uncertainty's differences.
        nodes: for a Cusick shadow contour, its number of folds (−1 if not known, as for a
            scan): `refold` forms folds with this count where it can.
        setup: for a garment, the sewn garment and its scan (`GarmentSetup`), passed to the
            compiled programs as data (`shared`).
    """

    scene: str | Callable = eqx.field(static=True)
    kwargs: tuple = eqx.field(static=True)
    kind: str = eqx.field(static=True)
    data: Float[Array, "..."]
    noise: Float[Array, ""]
    start: Float[Array, "N 3"] | None = None
    nodes: Int[Array, ""] = eqx.field(default_factory=lambda: jnp.asarray(-1))
    setup: GarmentSetup | None = None

    @property
    def size(self) -> int:
        return int(self.data.shape[0])

    @property
    def unit(self) -> str:
        """The unit of the data, the noise and the residual distances."""
        return UNITS[self.kind]

    @property
    def piecewise(self) -> bool:
        """Whether the loss jumps where the drape changes fold pattern while its gradient
        hardly does: a garment settled from its scan (`fitting.garments`). Such fits are
        minimised on the gradient alone (`calibrate._gradient_only`). A Cusick drape
        continues from its folds instead, which keeps its loss smooth near them."""
        return self.setup is not None

    @property
    def in_lab(self) -> bool:
        """Whether the scene is one of `SCENES` (which can differentiate a drape settled earlier)."""
        return isinstance(self.scene, str)

    def drape(self, fabric: Fabric, settled: Float[Array, "N 3"] | None = None, setup=None) -> Drape:
        """The drape at `fabric`. `settled`: its equilibrium, solved earlier by `drape(fabric)`
        (lab scenes only): not solved again, only differentiated (see `run_scene`).
        `setup`: the scene as data, with the term from `shared`."""
        setup = self.setup if setup is None else setup
        if settled is None:
            return run_scene(self.scene, fabric, self.kwargs, self.start, setup=setup)
        return run_scene(self.scene, fabric, self.kwargs, settled, solved=True, setup=setup)

    @property
    def repeatable(self) -> bool:
        """Whether chance shapes the drape, so that `repeat` gives other outcomes: a Cusick
        drape continuing from its folds, a garment settled from its scan."""
        return self.start is not None or self.setup is not None

    def repeat(self, fabric: Fabric, k: int) -> Drape | None:
        """The drape at `fabric` in the k-th (k ≥ 1) other chance outcome of the test, or
        None where chance does not shape it (`repeatable`). Cusick: another fold pattern
        (the seed moved on by 1000 + k, far from those the noise estimate and the
        measurement used). A garment: the drape from its scan with fresh noise of the
        stated size added to the tethers' targets (where its folds come to rest depends on
        the start's noise, `fitting.garments`); the residuals are still taken against the
        scan itself."""
        if not self.repeatable:
            return None
        if self.setup is None:
            return run_scene(self.scene, fabric, reseeded(self.kwargs, 1000 + k))
        scan = self.setup.scan
        noisy = scan + float(self.noise) * np.random.default_rng(1000 + k).normal(size=scan.shape)
        return run_scene(self.scene, fabric, self.kwargs, setup=eqx.tree_at(lambda s: s.scan, self.setup, noisy))

    def shared(self) -> tuple["Term", tuple | None]:
        """The term as a compiled evaluator takes it: (term, setup).

        A cantilever's mesh and scene (`lab.cantilever_scene`) become data (`setup`), and
        the term keeps as static arguments only what shapes the program (mesh kind,
        element counts), so strips of every length, width and grain with the same element
        counts share one compiled gradient. A tensile test's mesh and scene for its grain
        (`lab.pull_scene`) become data likewise, so that the warp and weft tests of one
        specimen size share theirs. A garment's `GarmentSetup` is data already. Other
        scenes: (self, None)."""
        if self.setup is not None:
            # a start to continue from only matters to the solve, before the compiled evaluator
            return dataclasses.replace(self, setup=None, start=None), self.setup
        if self.scene == "tensile":
            kw = dict(self.kwargs)
            direction = kw.pop("direction", "warp")
            setup = lab.pull_scene(kw.get("length", 0.20), kw.get("width", 0.05), direction, kw.get("resolution"),
                                   kw.get("mesh", "grid"), int(kw.get("mesh_seed", 0)))
            return dataclasses.replace(self, kwargs=tuple(sorted(kw.items()))), setup
        if self.scene != "cantilever":
            return self, None
        kw = dict(self.kwargs)
        geometry = {k: kw.pop(k) for k in ("length", "width", "direction", "resolution", "elements", "mesh_seed",
                                           "grading") if k in kw}
        setup = lab.cantilever_scene(**geometry, mesh=kw.get("mesh", "grid"))
        # the mesh kind and element counts fix the arrays' shapes; the start is given
        kw["elements"] = lab.cantilever_elements(geometry.get("length", 0.15), geometry.get("width", 0.025),
                                                 geometry.get("resolution"), geometry.get("elements"))
        return dataclasses.replace(self, kwargs=tuple(sorted(kw.items()))), setup

    def refined(self, fabric: Fabric | None = None) -> "Term | None":
        """The term on a finer mesh; None where that is not implemented (scenes other than
        the cantilever). Default: half the element size (twice the elements each way, the
        same grading), to estimate the fit's discretisation error. With `fabric`, to refit
        on: a grid strip graded for the fabric's bending length (`lab.cantilever_grading`)
        if it is graded less, with the same elements (the same compiled programs); else,
        and on an irregular mesh, twice the elements along the strip or, if more, those
        `lab.cantilever_elements` gives for the fabric's bending length."""
        if self.scene != "cantilever":
            return None
        kw = dict(self.kwargs)
        length, width = kw.get("length", 0.15), kw.get("width", 0.025)
        n_u, n_v = lab.cantilever_elements(length, width, kw.pop("resolution", None), kw.pop("elements", None))
        if fabric is None:
            kw["elements"] = (2 * n_u, 2 * n_v)
            return dataclasses.replace(self, kwargs=tuple(sorted(kw.items())))
        c = float(lab.strip_bending_length(fabric, kw.get("direction", "warp")))
        grading = lab.cantilever_grading(length, c)
        if kw.get("mesh", "grid") == "grid" and grading > kw.get("grading", 0.0) + REGRADE:
            kw["grading"], kw["elements"] = grading, (n_u, n_v)
        else:
            kw["elements"] = (max(2 * n_u, lab.cantilever_elements(length, width, bending_length=c)[0]), n_v)
        return dataclasses.replace(self, kwargs=tuple(sorted(kw.items())))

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
        if self.kind == "length":
            return jnp.atleast_1d(lab.standard_bending_length(drape)) - self.data
        if self.kind == "dc":
            return jnp.atleast_1d(lab.drape_coefficient(drape, N_ANGLES)) - self.data
        if self.kind == "kes":
            fields = dict(self.kwargs)["fields"]
            return jnp.stack([KES_FIELDS[name](drape.fabric) for name in fields]) - self.data
        return losses.point_to_surface(self.data, drape.positions, drape.faces)


def _shadow_summary(drape: Drape) -> Array:
    return shadow_quantiles(lab.shadow_profile(drape, N_ANGLES)[1])


def fold_spread(scene, fabric: Fabric, kwargs: dict, drape: Drape, measure: Callable = _shadow_summary,
                threads: int = 1, seeds: int = FOLD_SEEDS) -> float:
    """How much `measure(drape)` (default: the shadow summary, m) of one drape varies
    between repeats of the test: the RMS difference between fold patterns (`seeds` more,
    `threads` of them simulated at once) over √2; 0 without seeds."""
    if scene != "cusick" or seeds < 1:
        return 0.0
    items = tuple(sorted(kwargs.items()))
    repeats = each(lambda k: run_scene(scene, fabric, reseeded(items, k)), range(1, seeds + 1), threads)
    q = [np.atleast_1d(np.asarray(measure(d))) for d in (drape, *repeats)]
    diffs = [q[i] - q[j] for i in range(len(q)) for j in range(i)]
    return float(np.sqrt(np.mean(np.square(diffs)) / 2))


REGRADE = 0.5
"""How much more graded (`lab.cantilever_grading`) than its mesh a fitted fabric must want a
strip to be before a refit regrades it instead of refining it: near the best grading the
error hardly depends on it (a change of 0.5 in a moved the chord angle's error by at most
9 % at L/c = 1.5, 2.2, 3 and 4; see `lab.CANTILEVER_GRADING`)."""


MESH_ARGUMENTS = ("resolution", "elements", "grading")
"""A cantilever's arguments that choose its mesh: a fit keeps a mesh chosen by them."""


def mesh_chosen(kwargs: dict) -> bool:
    """Whether a cantilever's arguments choose its mesh (`MESH_ARGUMENTS`)."""
    return any(kwargs.get(k) is not None for k in MESH_ARGUMENTS)


def graded_for(kwargs: dict, bending_length: float) -> dict:
    """A cantilever's arguments with its grid strip graded for this bending length (m),
    `lab.cantilever_grading`; unchanged if they choose the mesh, the mesh is irregular, or
    the bending length is not finite."""
    if mesh_chosen(kwargs) or kwargs.get("mesh", "grid") != "grid" or not np.isfinite(bending_length):
        return kwargs
    return {**kwargs, "grading": lab.cantilever_grading(kwargs.get("length", 0.15), bending_length)}


def _strip_kwargs(fabric: Fabric, kwargs: dict) -> dict:
    """A cantilever term's scene arguments, checked as `lab.cantilever(fabric, **kwargs)`
    would check them. The mesh is the strip's default (`lab.cantilever_elements`) unless
    given: it must not depend on the fit's start, and the fit refines it where its
    discretisation error calls for it (`fit_joint`)."""
    inspect.signature(lab.cantilever).bind(fabric, **kwargs)
    kwargs = dict(kwargs)
    if kwargs.get("elements") is not None:
        kwargs["elements"] = tuple(np.atleast_1d(kwargs["elements"]).tolist())
    geometry = inspect.signature(lab.cantilever_scene).parameters
    lab.cantilever_scene(**{k: v for k, v in kwargs.items() if k in geometry})
    return kwargs


def make_terms(scene, target, kwargs: dict, start: Fabric, noise: float, threads: int = 1,
               fold_seeds: int = FOLD_SEEDS) -> tuple[Term, ...]:
    """The Terms of one measurement: one, or for a lab number one per value that needs its
    own specimen (a `BendingLength` has a strip per grain). `threads`: drapes simulated at
    once; `fold_seeds`: repeats of a Cusick test that measure its spread (`fold_spread`)."""
    if isinstance(target, LAB_NUMBERS):
        return _lab_number_terms(scene, target, dict(kwargs), start, threads, fold_seeds)
    return (make_term(scene, target, kwargs, start, noise, threads, fold_seeds),)


STRIP_LENGTH = 0.20
"""Length of a cantilever test's specimen, m (ASTM D1388: 25 × 200 mm): its overhang, two
bending lengths, cannot be longer."""


def check_overhangs(target: BendingLength, strip: float = STRIP_LENGTH) -> None:
    """Raise ValueError if a bending length needs an overhang (2 c) as long as the strip."""
    for direction, c in target.grains():
        if 2 * c >= strip:
            raise ValueError(f"bending length ({direction}) {c:g} m needs an overhang of {2 * c:g} m, longer "
                             f"than the {strip:g} m strip: bending lengths are in metres")


def _lab_number_terms(scene, target, kwargs: dict, start: Fabric, threads: int = 1,
                      fold_seeds: int = FOLD_SEEDS) -> tuple[Term, ...]:
    """Terms for a `BendingLength` (cantilever), `KES` ("kes") or `DrapeCoefficient` (cusick)."""
    wanted = {BendingLength: "cantilever", KES: "kes", DrapeCoefficient: "cusick"}[type(target)]
    if scene != wanted:
        raise ValueError(f"a {type(target).__name__} is measured by the {wanted} scene, not {scene!r}")
    if "noise" in kwargs:
        raise ValueError(f"give a {type(target).__name__}'s standard error as its own sd, not noise=")
    if isinstance(target, BendingLength):
        strip = float(kwargs.pop("strip_length", STRIP_LENGTH))
        for key in ("length", "direction"):
            if key in kwargs:
                raise ValueError(f"a bending length sets the strip's {key} itself (overhang = 2 c, per grain)")
        check_overhangs(target, strip)
        terms = []
        for direction, c in target.grains():
            items = tuple(sorted(graded_for(_strip_kwargs(start, {**kwargs, "length": 2 * c,
                                                                   "direction": direction}), c).items()))
            terms.append(Term("cantilever", items, "length", jnp.asarray([c]), jnp.asarray(target.sd)))
        return tuple(terms)
    if isinstance(target, KES):
        if kwargs:
            raise ValueError(f"the kes scene takes no arguments, got {', '.join(kwargs)}")
        readings = {}
        if target.B is not None:
            readings.update(B_warp=target.B[0], B_weft=target.B[1])
        if target.G is not None:
            readings["G"] = target.G
        data = np.array(list(readings.values()))
        return (Term("kes", (("fields", tuple(readings)),), "kes", jnp.asarray(data),
                     jnp.asarray(target.relative_sd * data)),)
    items = tuple(sorted(kwargs.items()))
    drape = run_scene(scene, start, items)
    measure = lambda d: lab.drape_coefficient(d, N_ANGLES)
    noise = float(np.hypot(target.sd, fold_spread(scene, start, kwargs, drape, measure, threads, fold_seeds)))
    nodes = -1 if target.nodes is None else target.nodes
    term = Term(scene, items, "dc", jnp.asarray([target.dc]), jnp.asarray(noise), drape.positions, jnp.asarray(nodes))
    # the folds formed at the start; with a node count, the measured number where it can
    return (refold(term, start) if nodes >= 0 else term,)


def make_term(scene, target, kwargs: dict, start: Fabric, noise: float, threads: int = 1,
              fold_seeds: int = FOLD_SEEDS) -> Term:
    """Build a Term from user input.

    Runs a Cusick or custom scene once at the start fabric (for folds to continue from, and
    to check the target's units against the drape); a cantilever's size and arguments are
    checked without simulating it (the fit's first evaluation does that)."""
    if not (isinstance(scene, str) and scene in SCENES) and not callable(scene):
        raise ValueError(f"scene must be one of {', '.join(SCENES)} or a callable fabric -> Drape, got {scene!r}")
    kwargs = dict(kwargs)
    if isinstance(target, LAB_NUMBERS):
        raise ValueError(f"a {type(target).__name__} may need several terms: use make_terms")
    if scene == "kes":
        raise ValueError("the kes scene compares KES-F readings (fitting.KES), not shapes")
    if isinstance(target, (ForceExtension, ShearAngles)):
        if scene not in PULL_SCENES:
            raise ValueError(f"a {type(target).__name__} record is a tensile or bias-extension measurement: "
                             "fit it with the tensile or bias scene")
        return _reading_term(scene, target, kwargs, start)
    noise = float(kwargs.pop("noise", noise))
    if not (np.isfinite(noise) and noise > 0):
        raise ValueError(f"noise must be a positive distance in metres, got {noise}")
    if scene == "garment":
        return _garment_term(target, kwargs, noise)
    if scene in PULL_SCENES:
        extension = kwargs.get("extension")
        if extension is None or np.ndim(extension) != 0:
            raise ValueError(f"a scan of a {scene} specimen needs the one extension (m) at which it was taken")
    target = load_target(target, pixel_size=kwargs.pop("pixel_size", None), center=kwargs.pop("center", None))
    if scene == "cantilever":
        kwargs = _strip_kwargs(start, kwargs)
        kwargs = graded_for(kwargs, scan_bending_length(target.points, kwargs.get("length", 0.15)))
    items = tuple(sorted(kwargs.items()))
    drape = None if scene == "cantilever" else run_scene(scene, start, items)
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
    noise = float(np.hypot(noise, fold_spread(scene, start, kwargs, drape, threads=threads, seeds=fold_seeds)))
    return Term(scene, items, "contour", jnp.asarray(data), jnp.asarray(noise), continue_from, jnp.asarray(nodes))


GARMENT_OPTIONS = ("tether", "max_steps")
"""The garment scene's own keyword arguments (see `garments.garment_drape`), beside
`garment=` and `registered=`."""


def _garment_term(target, kwargs: dict, noise: float) -> Term:
    """A sewn garment (kwargs' "garment") against its scan (`fitting.garments`): registered
    (one point per particle) or a point cloud, registered here (kwargs' "registered": None
    to tell by the number of points, `GarmentSetup.from_sewn`)."""
    sewn = kwargs.pop("garment", None)
    registered = kwargs.pop("registered", None)
    if sewn is None or not hasattr(sewn, "mesh"):
        raise ValueError("the garment scene needs garment= the garment sewn on its body "
                         "(a clothjax.garment.SewnGarment, from clothjax.garment.sew)")
    unknown = sorted(set(kwargs) - set(GARMENT_OPTIONS))
    if unknown:
        raise ValueError(f"unknown arguments of the garment scene: {', '.join(unknown)} "
                         f"(it takes {', '.join(GARMENT_OPTIONS)})")
    tether = kwargs.get("tether", TETHER)
    if not (np.isfinite(tether) and tether > 0):
        raise ValueError(f"tether must be a positive stiffness in N/m³, got {tether}")
    if "max_steps" in kwargs and not (isinstance(kwargs["max_steps"], (int, np.integer)) and kwargs["max_steps"] >= 1):
        raise ValueError(f"max_steps must be a whole number of Newton steps, at least 1, got {kwargs['max_steps']!r}")
    target = load_target(target)
    if not isinstance(target, PointCloud):
        raise ValueError("a garment is fitted to a 3D scan (points), not to a shadow contour")
    check_units(target, float(np.ptp(np.asarray(sewn.positions), axis=0).max()), what="the sewn garment")
    if registered not in (None, True, False):
        raise ValueError(f"registered must be True, False or None (tell by the number of points), got {registered!r}")
    setup = GarmentSetup.from_sewn(sewn, target.points, registered=registered, tether=tether,
                                   max_steps=kwargs.get("max_steps", MAX_STEPS))
    return Term("garment", tuple(sorted(kwargs.items())), "points", jnp.asarray(target.points), jnp.asarray(noise),
                setup=setup)


def scan_bending_length(points: np.ndarray, length: float) -> float:
    """The bending length (m) of a scanned cantilever strip (`lab.bending_length_from_chord`)
    from the chord to its tip: the median direction of the 5 % of points (x > 0) farthest
    from the clamp edge (x = z = 0), so that a few stray points do not decide it. NaN if
    the scan shows no overhang. It sizes the strip's mesh (`lab.cantilever_grading`),
    from the data rather than the fit's start."""
    p = np.asarray(points, float)
    p = p[p[:, 0] > 0]
    if len(p) < 3:
        return float("nan")
    d = np.hypot(p[:, 0], p[:, 2])
    far = p[d >= np.quantile(d, 0.95)]
    angle = np.degrees(np.median(np.arctan2(-far[:, 2], far[:, 0])))
    return lab.bending_length_from_chord(float(length), float(angle))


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


__all__ = ["ANGLE_NOISE", "FORCE_NOISE", "PULL_SCENES", "UNITS", "FOLD_SEARCH", "MIN_COVERAGE", "N_ANGLES", "NODE_SMOOTHING", "QUANTILES", "SCENES", "Term", "fold_spread", "make_term", "make_terms", "refold", "reseeded", "run_scene",
           "scan_shadow", "shadow_quantiles"]
