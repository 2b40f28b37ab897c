"""A built-in measurement set: what a lab would hand over for one fabric.

The mid-weight cotton of `clothjax.named_fabrics()`, measured five ways:

- a warp and a weft cantilever strip (15 × 2.5 cm, Peirce's test), each 3D-scanned as 400
  surface points of the overhang with 0.5 mm Gaussian noise and 1 % stray points;
- a Cusick drape (30 cm specimen on an 18 cm disc) photographed on the drape meter: its
  shadow contour r(θ) at 360 angles with 1 mm noise. The drape was simulated with another
  seed than the fit uses, so its folds sit elsewhere (and may differ in number), as between
  repeats of the real test;
- warp and weft strip tensile tests (20 × 5 cm between the clamps): the clamp force at 2,
  4 and 6 mm extension with 0.5 % noise (a class 0.5 testing machine);
- a bias-extension test (30 × 10 cm, threads at ±45°): the clamp force at 10, 20 and 30 mm
  extension with 0.5 % noise, and a scan of the specimen at 30 mm (400 points, 1 mm noise).

The set ships as `fitting/data/example.h5`; `make_example` regenerates it
(`python -m fitting.examples`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import clothjax as cj
from clothjax.drape import atomic_path

DATA = Path(__file__).parent / "data" / "example.h5"

EXAMPLE_FABRIC = "cotton"
CUSICK_SEED = 7
"""Seed of the simulated 'measured' Cusick drape (fits use the default seed 0)."""


def example_fabric() -> cj.Fabric:
    """The fabric the example measurements were made of (the answer a fit should find)."""
    return cj.named_fabrics()[EXAMPLE_FABRIC]


def strip_scan(drape, rng: np.random.Generator, n: int = 400, noise: float = 5e-4,
               outliers: float = 0.01) -> np.ndarray:
    """A synthetic 3D scan of a cantilever strip's overhang: (n, 3) surface points, m, with
    Gaussian noise (σ = `noise` m per coordinate) and a fraction `outliers` of stray points."""
    import trimesh

    mesh = drape.to_trimesh()
    points, _ = trimesh.sample.sample_surface(mesh, 3 * n, seed=int(rng.integers(1 << 31)))
    points = points[points[:, 0] > 0][:n]  # the scanner sees the overhang, not the clamp
    points = points + rng.normal(0.0, noise, points.shape)
    k = int(outliers * n)
    lo, hi = points.min(0), points.max(0)
    points[rng.choice(len(points), k, replace=False)] = rng.uniform(lo, hi, (k, 3))
    return points


def reference_strip(fabric: cj.Fabric, **kwargs):
    """A cantilever strip (`lab.cantilever(fabric, **kwargs)`) on twice the elements along
    it that `lab.cantilever_elements` gives for the fabric's bending length: synthetic
    measurements that do not share a fit's discretisation error (as real strips do not)."""
    from clothjax import lab

    c = float(lab.strip_bending_length(fabric, kwargs.get("direction", "warp")))
    n_u, n_v = lab.cantilever_elements(kwargs.get("length", 0.15), kwargs.get("width", 0.025), bending_length=c)
    return lab.cantilever(fabric, **{**kwargs, "elements": (2 * n_u, n_v)})


def pulled_scan(drape, rng: np.random.Generator, n: int = 400, noise: float = 1e-3) -> np.ndarray:
    """A synthetic scan of a pulled specimen: (n, 3) surface points, m, with Gaussian noise
    (σ = `noise` m per coordinate)."""
    import trimesh

    points, _ = trimesh.sample.sample_surface(drape.to_trimesh(), n, seed=int(rng.integers(1 << 31)))
    return points + rng.normal(0.0, noise, points.shape)


TENSILE_EXTENSIONS = (0.002, 0.004, 0.006)
BIAS_EXTENSIONS = (0.01, 0.02, 0.03)
FORCE_NOISE = 0.005


def synthetic_measurements(fabric: cj.Fabric, seed: int = 0) -> dict:
    """Simulated lab measurements of `fabric`, with the noise of the example set: groups
    name -> (scene, kwargs, noise, data) as `make_example` stores them (see there)."""
    from clothjax import lab

    rng = np.random.default_rng(seed)
    groups = {}
    for d in ("warp", "weft"):
        groups[f"cantilever_{d}"] = ("cantilever", {"direction": d, "length": 0.15, "width": 0.025}, 5e-4,
                                     {"points": strip_scan(reference_strip(fabric, direction=d), rng)})
    _, radius = lab.shadow_profile(lab.cusick(fabric, seed=CUSICK_SEED), 360)
    groups["cusick"] = ("cusick", {"specimen_diameter": 0.30, "support_diameter": 0.18}, 1e-3,
                        {"radius": np.asarray(radius) + rng.normal(0.0, 1e-3, 360)})
    pulls = np.random.default_rng([seed, 1])  # the strips and the Cusick shadow keep their draws
    noisy = lambda force: np.asarray(force) * (1 + FORCE_NOISE * pulls.normal(size=np.shape(force)))
    for d in ("warp", "weft"):
        drape = lab.tensile(fabric, direction=d, extension=TENSILE_EXTENSIONS)
        groups[f"tensile_{d}"] = ("tensile", {"direction": d}, FORCE_NOISE,
                                  {"extension": np.asarray(TENSILE_EXTENSIONS), "force": noisy(drape.force)})
    drape = lab.bias_extension(fabric, extension=BIAS_EXTENSIONS)
    groups["bias"] = ("bias", {}, FORCE_NOISE, {"extension": np.asarray(BIAS_EXTENSIONS), "force": noisy(drape.force)})
    groups["bias_scan"] = ("bias", {"extension": BIAS_EXTENSIONS[-1]}, 1e-3,
                           {"points": pulled_scan(drape.unbatch(len(BIAS_EXTENSIONS) - 1), pulls)})
    return groups


def make_example(path: str | Path = DATA, seed: int = 0) -> Path:
    """Simulate and write the example measurement set (HDF5, atomically).

    Layout: one group per measurement, in fitting order (attribute `order`), each with the
    attributes `scene`, `kwargs` (JSON) and `noise` (in the data's unit: m, or relative for
    forces) and the datasets `points` (m), `radius` (m, at equal angles from 0) or
    `extension` (m) and `force` (N)."""
    import h5py

    groups = synthetic_measurements(example_fabric(), seed)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["fabric"] = EXAMPLE_FABRIC
        f.attrs["description"] = __doc__.split("\n\n")[1]
        f.attrs["order"] = ",".join(groups)
        for name, (scene, kwargs, noise, data) in groups.items():
            g = f.create_group(name)
            g.attrs["scene"], g.attrs["kwargs"], g.attrs["noise"] = scene, json.dumps(kwargs), noise
            for key, value in data.items():
                g.create_dataset(key, data=value)
    return path


def as_measurements(groups: dict) -> list[tuple]:
    """Measurement groups (name -> (scene, kwargs, noise, data)) as (scene, target, kwargs)
    triples for `fitting.fit_joint`."""
    from .targets import ForceExtension, PointCloud, ShadowContour

    out = []
    for scene, kwargs, noise, data in groups.values():
        kwargs = dict(kwargs)
        if "force" in data:
            target = ForceExtension(data["extension"], data["force"])
            kwargs["relative_noise"] = float(noise)
        else:
            target = PointCloud(data["points"]) if "points" in data else ShadowContour.from_radii(data["radius"])
            kwargs["noise"] = float(noise)
        out.append((scene, target, kwargs))
    return out


MEMBRANE = ("stretch_warp", "stretch_weft", "shear")
BENDING = ("bend_warp", "bend_weft")
FIVE = MEMBRANE + BENDING


def fit_five(measurements: list[tuple], start: cj.Fabric, progress=None, stage=None, **options):
    """All five stiffnesses of a fabric, jointly, from the standard tests: the membrane
    from the tensile and bias-extension forces, the bending from the cantilever strips,
    then all five to every measurement together from there (each stage's standard errors
    scale the joint fit's variables; the joint fit is the result). `stage(i, text)` is
    told when each of the three stages starts. Returns the joint `FitResult`."""
    from .calibrate import CompileAhead, fit_joint

    stage = stage or (lambda i, text: None)
    quiet = {"progress": progress, "should_stop": options.get("should_stop"), "threads": options.get("threads")}
    forces = [m for m in measurements if m[0] in ("tensile", "bias") and "extension" not in m[2]]
    strips = [m for m in measurements if m[0] == "cantilever"]
    if not forces or not strips:
        raise ValueError("fit_five needs tensile/bias force records and cantilever strips")
    # the later stages' programs compile beside the first stage's solves (a cold first run
    # spends about half its time compiling)
    ahead = CompileAhead.for_measurements([m for m in measurements if not any(m is f for f in forces)], start,
                                          should_stop=options.get("should_stop"))
    try:
        stage(1, "tensile and bias-extension forces (stretch, shear)")
        membrane = fit_joint(forces, fabric=start, free=MEMBRANE, **quiet)
        stage(2, "warp and weft strips (bending)")
        bending = fit_joint(strips, fabric=membrane.fabric, free=BENDING, **quiet)
    finally:
        ahead.wait()
    stage(3, "all five parameters to all the tests together")
    scale = {**membrane.relative_stderr(), **bending.relative_stderr()}
    # the strips on the meshes stage 2 refined or regraded them to (they then name their
    # elements; the joint fit keeps them)
    meshes = {}
    for m, t in zip(strips, bending.terms):
        kw = dict(t.kwargs)
        if kw.get("elements") is not None:
            meshes[id(m)] = {k: kw[k] for k in ("elements", "grading") if k in kw}
    measurements = [(m[0], m[1], {**m[2], **meshes[id(m)]}) if id(m) in meshes else m for m in measurements]
    return fit_joint(measurements, fabric=bending.fabric, free=FIVE, progress=progress, scale=scale, **options)


def example_measurements(path: str | Path = DATA, which: tuple[str, ...] | None = None) -> list[tuple]:
    """The example measurements as (scene, target, kwargs) triples for `fitting.fit_joint`.

    which: the measurements to take, by group name (cantilever_warp, cantilever_weft,
    cusick, tensile_warp, tensile_weft, bias, bias_scan); default all of them."""
    import h5py

    groups = {}
    with h5py.File(path, "r") as f:
        names = str(f.attrs["order"]).split(",")
        for name in names if which is None else which:
            if name not in names:
                raise ValueError(f"no measurement {name!r} in {path}: it has {', '.join(names)}")
            g = f[name]
            groups[name] = (str(g.attrs["scene"]), json.loads(g.attrs["kwargs"]), float(g.attrs["noise"]),
                            {key: g[key][...] for key in g})
    return as_measurements(groups)


if __name__ == "__main__":
    print(make_example())
