"""The fabric: a woven or knitted sheet described by its continuum parameters in SI units.

Everything downstream (spring constants, masses, bending weights) is derived from these
numbers and the rest geometry of the mesh, so a `Fabric` means the same physical fabric at
any mesh resolution.

Grain convention: *warp* runs along the pattern's grain line (by default the u axis of the
material coordinates), *weft* across it. A per-grain quantity is stored as a (warp, weft)
array of shape (2,).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

GRAVITY = 9.80665
"""Standard gravity, m/s². Lab scenes and the lab-unit converters use it."""

GF = 9.80665e-3
"""One gram-force in newtons."""

KES_B = GF * 1e-4 / 1e-2
"""KES-F bending rigidity B: 1 gf·cm²/cm in N·m (= 9.80665e-5)."""

KES_G = GF / 1e-2 * 180.0 / math.pi
"""KES-F shear stiffness G: 1 gf/(cm·degree) in N/m per radian of shear angle."""

KES_W = 1e-6 / 1e-4
"""KES-F fabric weight W: 1 mg/cm² in kg/m² (= 0.01)."""

KES_TENSILE_LOAD = 500.0 * GF / 1e-2
"""Maximum load of the KES-F tensile test, 500 gf/cm, in N/m. EMT is the strain at this load."""


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _per_grain(value, name: str) -> Array:
    """A scalar or a (warp, weft) pair as a float array of shape (2,)."""
    arr = jnp.asarray(value, dtype=float)
    if arr.ndim == 0:
        return jnp.stack([arr, arr])
    if arr.shape != (2,):
        raise ValueError(
            f"Fabric.{name} must be a scalar or a (warp, weft) pair, got shape {arr.shape}"
        )
    return arr


class Fabric(eqx.Module):
    """Continuum parameters of a fabric, in SI units. A PyTree: jit/vmap/grad over it.

    Attributes:
        density: areal density ρ, kg/m², shape ().
        stretch: tensile stiffness per unit width (force per width per unit strain), N/m,
            (warp, weft) shape (2,).
        shear: in-plane shear stiffness per unit width per radian of shear angle, N/m, shape ().
        bend: bending rigidity per unit width (moment per width per unit curvature), N·m,
            (warp, weft) shape (2,). Warp bending is the rigidity of a strip cut along the warp.
        damping: mass-proportional viscous damping rate (air and internal friction), 1/s,
            shape (). Only dynamics (`simulate`) uses it; static drapes do not depend on it.

    `stretch` and `bend` accept a scalar (same in both grains) or a (warp, weft) pair.
    Non-finite or non-positive values raise `ValueError` naming the field when they are
    concrete; traced values (inside `jit`, `grad`, `vmap`) are not checked.

    A batch of fabrics is a Fabric whose leaves have a leading batch axis: build it with
    `jax.vmap` over a function that constructs a Fabric, or with `Fabric.stack`.
    """

    density: Float[Array, ""]
    stretch: Float[Array, "2"]
    shear: Float[Array, ""]
    bend: Float[Array, "2"]
    damping: Float[Array, ""]

    def __init__(
        self,
        density: ArrayLike,
        stretch: ArrayLike,
        shear: ArrayLike,
        bend: ArrayLike,
        damping: ArrayLike = 0.5,
    ):
        self.density = jnp.asarray(density, dtype=float)
        self.stretch = _per_grain(stretch, "stretch")
        self.shear = jnp.asarray(shear, dtype=float)
        self.bend = _per_grain(bend, "bend")
        self.damping = jnp.asarray(damping, dtype=float)
        for name in ("density", "shear", "damping"):
            if getattr(self, name).ndim != 0:
                raise ValueError(f"Fabric.{name} must be a scalar, got shape {getattr(self, name).shape}")

    def __check_init__(self):
        for name in ("density", "stretch", "shear", "bend", "damping"):
            value = getattr(self, name)
            if not _is_concrete(value):
                continue
            arr = np.asarray(value)
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"Fabric.{name} must be finite, got {arr.tolist()}")
            lower_ok = arr >= 0 if name == "damping" else arr > 0
            if not np.all(lower_ok):
                kind = "non-negative" if name == "damping" else "positive"
                raise ValueError(f"Fabric.{name} must be {kind}, got {arr.tolist()}")

    # ----------------------------------------------------------------- derived quantities
    @property
    def bending_length(self) -> Float[Array, "2"]:
        """Cantilever bending length c = (B / (ρ g))^(1/3), m, (warp, weft)."""
        return (self.bend / (self.density[..., None] * GRAVITY)) ** (1.0 / 3.0)

    @property
    def gsm(self) -> Float[Array, ""]:
        """Areal density in g/m² (GSM)."""
        return self.density * 1e3

    def to_kes(self) -> dict:
        """The fabric in KES-F units: B (gf·cm²/cm), G (gf/(cm·deg)), W (mg/cm²), EMT (%)."""
        return {
            "B": np.asarray(self.bend / KES_B),
            "G": np.asarray(self.shear / KES_G),
            "W": np.asarray(self.density / KES_W),
            "EMT": np.asarray(100.0 * KES_TENSILE_LOAD / self.stretch),
        }

    def as_dict(self) -> dict:
        """Plain float (or list) SI values, e.g. for file attributes and printing."""
        return {
            name: np.asarray(getattr(self, name)).tolist()
            for name in ("density", "stretch", "shear", "bend", "damping")
        }

    # ----------------------------------------------------------------- lab-unit converters
    @classmethod
    def from_kes(
        cls,
        B: ArrayLike,
        G: ArrayLike,
        W: ArrayLike,
        EMT: ArrayLike | None = None,
        *,
        stretch: ArrayLike | None = None,
        damping: ArrayLike = 0.5,
    ) -> "Fabric":
        """A fabric from KES-F measurements.

        Args:
            B: bending rigidity, gf·cm²/cm (scalar or (warp, weft)).
            G: shear stiffness, gf/(cm·deg).
            W: fabric weight, mg/cm².
            EMT: tensile strain at 500 gf/cm, % (scalar or (warp, weft)); gives the secant
                tensile stiffness 500 gf/cm / EMT. Give either EMT or `stretch` (N/m).
        """
        if (EMT is None) == (stretch is None):
            raise ValueError("Fabric.from_kes needs exactly one of EMT (%) or stretch (N/m)")
        if EMT is not None:
            emt = jnp.asarray(EMT, dtype=float)
            stretch = KES_TENSILE_LOAD / (emt / 100.0)
        return cls(
            density=jnp.asarray(W, dtype=float) * KES_W,
            stretch=stretch,
            shear=jnp.asarray(G, dtype=float) * KES_G,
            bend=jnp.asarray(B, dtype=float) * KES_B,
            damping=damping,
        )

    @classmethod
    def from_cantilever(
        cls,
        bending_length: ArrayLike,
        gsm: ArrayLike,
        *,
        stretch: ArrayLike,
        shear: ArrayLike,
        damping: ArrayLike = 0.5,
    ) -> "Fabric":
        """A fabric from a cantilever (Peirce / ASTM D1388) test.

        Args:
            bending_length: bending length c, m (scalar or (warp, weft)). B = ρ g c³.
            gsm: areal density, g/m².
            stretch, shear: in N/m (the cantilever does not measure them).
        """
        density = jnp.asarray(gsm, dtype=float) / 1e3
        c = jnp.asarray(bending_length, dtype=float)
        return cls(density, stretch, shear, density * GRAVITY * c**3, damping)

    @classmethod
    def from_gsm(cls, gsm: ArrayLike, *, stretch, shear, bend, damping: ArrayLike = 0.5) -> "Fabric":
        """A fabric whose areal density is given in g/m² (GSM); other parameters in SI."""
        return cls(jnp.asarray(gsm, dtype=float) / 1e3, stretch, shear, bend, damping)

    @staticmethod
    def stack(fabrics: "list[Fabric]") -> "Fabric":
        """Stack fabrics into one batched Fabric (leading axis = batch) for `jax.vmap`."""
        return jax.tree.map(lambda *xs: jnp.stack(xs), *fabrics)

    def replace(self, **changes) -> "Fabric":
        """A copy with some parameters changed (validated like the constructor)."""
        values = {
            name: getattr(self, name) for name in ("density", "stretch", "shear", "bend", "damping")
        }
        values.update(changes)
        return Fabric(**values)


def named_fabrics() -> dict[str, Fabric]:
    """A few representative fabrics (typical published KES-F / cantilever values).

    Values are rounded, representative of the class, not of one tested lot.
    """
    return {
        # Mid-weight cotton (shirting / light twill): 200 g/m², c ≈ 2.0 / 1.7 cm.
        "cotton": Fabric(density=0.20, stretch=(5000.0, 3000.0), shear=50.0, bend=(1.6e-5, 1.0e-5)),
        # Denim, 320 g/m² (≈ 11 oz/yd²), c ≈ 3.0 / 2.5 cm.
        "denim": Fabric(density=0.32, stretch=(12000.0, 6000.0), shear=150.0, bend=(8.5e-5, 5.0e-5)),
        # Silk crepe de chine, 70 g/m², c ≈ 1.1 cm.
        "silk": Fabric(density=0.07, stretch=(2000.0, 1500.0), shear=10.0, bend=(1.0e-6, 0.9e-6)),
        # Polyester knit jersey, 180 g/m², soft and stretchy.
        "jersey": Fabric(density=0.18, stretch=(400.0, 200.0), shear=8.0, bend=(3.0e-6, 2.5e-6)),
    }
