"""A built-in measurement set: what a lab would hand over for one fabric.

The mid-weight cotton of `clothjax.named_fabrics()`, measured three ways:

- a warp and a weft cantilever strip (15 × 2.5 cm, Peirce's test), each 3D-scanned as 400
  surface points of the overhang with 0.5 mm Gaussian noise and 1 % stray points;
- a Cusick drape (30 cm specimen on an 18 cm disc) photographed on the drape meter: its
  shadow contour r(θ) at 360 angles with 1 mm noise. The drape was simulated with another
  seed than the fit uses, so its folds sit elsewhere (and may differ in number), as between
  repeats of the real test.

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


def make_example(path: str | Path = DATA, seed: int = 0) -> Path:
    """Simulate and write the example measurement set (HDF5, atomically)."""
    import h5py

    from clothjax import lab

    rng = np.random.default_rng(seed)
    fabric = example_fabric()
    scans = {d: strip_scan(lab.cantilever(fabric, direction=d), rng) for d in ("warp", "weft")}
    drape = lab.cusick(fabric, seed=CUSICK_SEED)
    _, radius = lab.shadow_profile(drape, 360)
    radius = np.asarray(radius) + rng.normal(0.0, 1e-3, 360)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.attrs["fabric"] = EXAMPLE_FABRIC
        f.attrs["description"] = __doc__.split("\n\n")[1]
        for d, pts in scans.items():
            g = f.create_dataset(f"cantilever_{d}/points", data=pts)
            g.attrs["kwargs"] = json.dumps({"direction": d, "length": 0.15, "width": 0.025})
            g.attrs["noise_m"] = 5e-4
        g = f.create_dataset("cusick/radius", data=radius)
        g.attrs["kwargs"] = json.dumps({"specimen_diameter": 0.30, "support_diameter": 0.18})
        g.attrs["noise_m"] = 1e-3
    return path


def example_measurements(path: str | Path = DATA) -> list[tuple]:
    """The example measurements as (scene, target, kwargs) triples for `fitting.fit_joint`."""
    import h5py

    from .targets import PointCloud, ShadowContour

    out = []
    with h5py.File(path, "r") as f:
        for name in ("cantilever_warp", "cantilever_weft", "cusick"):
            ds = f[name]["points" if name.startswith("cantilever") else "radius"]
            kwargs = json.loads(ds.attrs["kwargs"])
            kwargs["noise"] = float(ds.attrs["noise_m"])
            target = PointCloud(ds[...]) if name.startswith("cantilever") else ShadowContour.from_radii(ds[...])
            out.append((name.split("_")[0], target, kwargs))
    return out


if __name__ == "__main__":
    print(make_example())
