"""`Drape`: a settled (or simulated) cloth shape with its mesh, fabric and test geometry,
and writing it to the formats textile labs and CAD tools read."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .compiled import to_device
from .fabric import Fabric

FORMATS = (".h5", ".obj", ".ply", ".stl", ".png")


class Drape(eqx.Module):
    """A draped cloth.

    Attributes:
        positions: (N, 3) particle positions, m (z up).
        faces: (F, 3) triangles.
        uv: (N, 2) material coordinates on the flat pattern, m.
        fabric: the fabric it was draped with.
        held: (N,) which particles were held (clamped).
        steps, residual, converged: equilibrium solver statistics (see `Equilibrium`).
        extension, force: for the tensile and bias-extension tests (`lab.tensile`,
            `lab.bias_extension`), the moving clamp's displacement along the pull, m, and
            the specimen's pull on it (the load cell's reading), N; None for other scenes.
        kind: the scene, e.g. "cantilever", "cusick", "tensile", "bias" or "custom".
        geometry: the scene's dimensions as (name, value) pairs, m (static).
    """

    positions: Float[Array, "N 3"]
    faces: Int[Array, "F 3"]
    uv: Float[Array, "N 2"]
    fabric: Fabric
    held: Bool[Array, " N"]
    steps: Int[Array, ""]
    residual: Float[Array, ""]
    converged: Bool[Array, ""]
    extension: Float[Array, ""] | None = None
    force: Float[Array, ""] | None = None
    kind: str = eqx.field(static=True, default="custom")
    geometry: tuple = eqx.field(static=True, default=())

    def geometry_dict(self) -> dict:
        return dict(self.geometry)

    @property
    def batched(self) -> bool:
        return self.positions.ndim == 3

    def unbatch(self, i: int) -> "Drape":
        """The i-th drape of a batch produced by `jax.vmap`."""
        if not self.batched:
            raise ValueError("this Drape is not a batch")
        import jax

        return jax.tree.map(lambda a: a[i] if hasattr(a, "ndim") and a.ndim >= 1 else a, self)

    def to_trimesh(self):
        """The drape as a `trimesh.Trimesh` (positions in m)."""
        import trimesh

        self._require_single()
        return trimesh.Trimesh(np.asarray(self.positions), np.asarray(self.faces), process=False)

    def measures(self) -> dict:
        """The scene's standard measurements (drape coefficient, bending length, ...)."""
        from . import lab

        return lab.measures(self)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the drape; the extension picks the format.

        - `.h5`: datasets positions, faces, uv, held; the fabric (SI) and the scene
          geometry and measurements as attributes.
        - `.obj`, `.ply`, `.stl`: the surface mesh (via trimesh), metres.
        - `.png`: a picture (several views for Cusick, a side view for the cantilever).

        The file is written under a temporary name and renamed, so a failure never leaves
        a partial file behind.
        """
        self._require_single()
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix not in FORMATS:
            raise ValueError(f"unknown output format {suffix!r} for {path}: use one of {', '.join(FORMATS)}")
        if not path.parent.exists():
            raise FileNotFoundError(f"output folder {path.parent} does not exist")
        writer = {".h5": self._write_h5, ".png": self._write_png}.get(suffix, self._write_mesh)
        with atomic_path(path) as tmp:
            writer(tmp, suffix)
        return path

    # ---------------------------------------------------------------------- writers
    def _require_single(self):
        if self.batched:
            raise ValueError("a batch of drapes cannot be written as one file: use drape.unbatch(i)")

    def _write_h5(self, tmp: Path, suffix: str):
        import h5py

        from . import __version__

        with h5py.File(tmp, "w") as f:
            f.create_dataset("positions", data=np.asarray(self.positions))
            f.create_dataset("faces", data=np.asarray(self.faces))
            f.create_dataset("uv", data=np.asarray(self.uv))
            f.create_dataset("held", data=np.asarray(self.held))
            f.attrs["clothjax_version"] = __version__
            f.attrs["kind"] = self.kind
            f.attrs["units"] = "SI: m, kg/m^2, N/m, N*m"
            for name, value in self.geometry:
                f.attrs[f"geometry/{name}"] = value
            for name, value in fabric_attributes(self.fabric).items():
                f.attrs[f"fabric/{name}"] = value
            f.attrs["solver/steps"] = int(self.steps)
            f.attrs["solver/residual_N"] = float(self.residual)
            f.attrs["solver/converged"] = bool(self.converged)
            if self.force is not None:
                f.attrs["test/extension_m"] = float(self.extension)
                f.attrs["test/force_N"] = float(self.force)
            for name, value in self.measures().items():
                f.attrs[f"measures/{name}"] = value

    def _write_mesh(self, tmp: Path, suffix: str):
        self.to_trimesh().export(tmp, file_type=suffix[1:])

    def _write_png(self, tmp: Path, suffix: str):
        from .render import render

        render(self, tmp)


def fabric_attributes(fabric: Fabric) -> dict:
    """The fabric as flat SI attributes (per-grain values split into warp and weft)."""
    stretch, bend = np.asarray(fabric.stretch), np.asarray(fabric.bend)
    return {
        "density_kg_per_m2": float(fabric.density),
        "stretch_warp_N_per_m": float(stretch[0]), "stretch_weft_N_per_m": float(stretch[1]),
        "shear_N_per_m": float(fabric.shear),
        "bend_warp_N_m": float(bend[0]), "bend_weft_N_m": float(bend[1]),
        "damping_per_s": float(fabric.damping),
    }


def fabric_from_attributes(attrs) -> Fabric:
    """Inverse of `fabric_attributes` (reads the `fabric/...` attributes of an HDF5 file)."""
    a = {k.split("/", 1)[1]: v for k, v in attrs.items() if k.startswith("fabric/")}
    return Fabric(
        density=a["density_kg_per_m2"],
        stretch=(a["stretch_warp_N_per_m"], a["stretch_weft_N_per_m"]),
        shear=a["shear_N_per_m"],
        bend=(a["bend_warp_N_m"], a["bend_weft_N_m"]),
        damping=a["damping_per_s"],
    )


def load(path: str | os.PathLike) -> Drape:
    """Read a Drape written by `Drape.save(...h5)`."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such file: {path}")
    try:
        with h5py.File(path, "r") as f:
            attrs = dict(f.attrs)
            geometry = tuple((k.split("/", 1)[1], float(v)) for k, v in attrs.items() if k.startswith("geometry/"))
            optional = lambda key: jnp.asarray(float(attrs[key])) if key in attrs else None
            return Drape(
                positions=jnp.asarray(f["positions"][...]), faces=jnp.asarray(f["faces"][...]),
                uv=jnp.asarray(f["uv"][...]), fabric=fabric_from_attributes(attrs),
                held=jnp.asarray(f["held"][...]), steps=jnp.asarray(int(attrs.get("solver/steps", 0))),
                residual=jnp.asarray(float(attrs.get("solver/residual_N", np.nan))),
                converged=jnp.asarray(bool(attrs.get("solver/converged", False))),
                extension=optional("test/extension_m"), force=optional("test/force_N"),
                kind=str(attrs.get("kind", "custom")), geometry=geometry,
            )
    except (OSError, KeyError) as e:
        raise ValueError(f"{path} is not a clothjax drape file ({e})") from None


class atomic_path:
    """Context manager yielding a temporary path next to `path`, flushed to disk and renamed
    onto it on success, removed on failure: `path` is always the old file or the whole new
    one, whenever the process is killed."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def __enter__(self) -> Path:
        fd, name = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=self.path.suffix, dir=self.path.parent)
        os.close(fd)
        mask = os.umask(0)  # mkstemp's file is private (0600); the result gets an ordinary file's mode
        os.umask(mask)
        os.chmod(name, 0o666 & ~mask)
        self.tmp = Path(name)
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            with open(self.tmp, "rb") as f:  # the data on disk before the name points at it
                os.fsync(f.fileno())
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)
        return False


def as_drape(positions, faces, uv, fabric, held=None, **stats) -> Drape:
    """A Drape from arrays (e.g. a trajectory frame); solver statistics default to unknown."""
    n = np.shape(positions)[-2]
    return Drape(
        positions=to_device(positions), faces=to_device(faces), uv=to_device(uv), fabric=fabric,
        held=jnp.zeros(n, bool) if held is None else jnp.asarray(held),
        steps=jnp.asarray(stats.get("steps", 0)), residual=jnp.asarray(stats.get("residual", np.nan)),
        converged=jnp.asarray(stats.get("converged", False)),
    )
