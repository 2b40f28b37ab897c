"""Which fabric parameters a fit moves, and how: log-factors relative to a start fabric.

Names (`FREE`):

- `density`, `shear`: the scalar parameter;
- `stretch`, `bend`: one common factor on both grains (the warp/weft ratio of the start
  fabric is kept; a single strip measures one rigidity, so this is what it can identify);
- `stretch_warp`, `stretch_weft`, `bend_warp`, `bend_weft`: one grain alone.

Fitting in log-factors x keeps every parameter positive (θ = θ₀ eˣ) and makes the
optimiser's steps relative, the same for a silk and a denim.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from clothjax import Fabric

FREE = ("density", "stretch", "stretch_warp", "stretch_weft", "shear", "bend", "bend_warp", "bend_weft")
"""Parameter names a fit can free."""

AXES = ("density", "stretch_warp", "stretch_weft", "shear", "bend_warp", "bend_weft")
"""A fabric's independent log-factors: any set of free names is a linear map onto these
(`Parameters.embedding`)."""

UNITS = {"density": "kg/m²", "stretch": "N/m", "shear": "N/m", "bend": "N·m"}

LIMIT = float(np.log(1e3))
"""A fit moves each parameter by at most this log-factor (×/÷ 1000) from its start."""


def _field(name: str) -> str:
    return name.split("_")[0]


def check_free(free) -> tuple[str, ...]:
    """The free parameter names as a tuple, validated (unknown or overlapping names raise)."""
    if isinstance(free, str):
        free = tuple(s.strip() for s in free.split(",") if s.strip())
    free = tuple(free)
    if not free:
        raise ValueError("nothing to fit: free must name at least one parameter")
    for name in free:
        if name not in FREE:
            raise ValueError(f"unknown parameter {name!r} in free: use any of {', '.join(FREE)}")
    if len(set(free)) != len(free):
        raise ValueError(f"free names a parameter twice: {', '.join(free)}")
    for field in ("stretch", "bend"):
        if field in free and any(n.startswith(field + "_") for n in free):
            raise ValueError(f"free has both {field!r} and a per-grain {field}_...: choose one")
    return free


class Parameters(eqx.Module):
    """The map between a vector of log-factors and a Fabric.

    Attributes:
        names: the free parameter names (static), in vector order.
        start: the fabric at x = 0; parameters not named stay at its values.
    """

    names: tuple[str, ...] = eqx.field(static=True)
    start: Fabric

    def __init__(self, names, start: Fabric):
        self.names = check_free(names)
        self.start = start

    @property
    def size(self) -> int:
        return len(self.names)

    def fabric(self, x: Float[Array, " p"]) -> Fabric:
        """The fabric with log-factors x applied, shape (p,)."""
        f = {name: jnp.exp(x[i]) for i, name in enumerate(self.names)}
        one = jnp.ones((), x.dtype)

        def grains(field):
            common = f.get(field, one)
            return self.start.__getattribute__(field) * jnp.stack(
                [common * f.get(field + "_warp", one), common * f.get(field + "_weft", one)])

        return self.start.replace(
            density=self.start.density * f.get("density", one), stretch=grains("stretch"),
            shear=self.start.shear * f.get("shear", one), bend=grains("bend"),
        )

    def embedding(self) -> np.ndarray:
        """(len(AXES), p) matrix E with `self.fabric(x) == self.on_axes().fabric(E @ x)`: a
        common `stretch` or `bend` factor moves both grains' axes."""
        e = np.zeros((len(AXES), self.size))
        for i, name in enumerate(self.names):
            for axis in ((name + "_warp", name + "_weft") if name in ("stretch", "bend") else (name,)):
                e[AXES.index(axis), i] = 1.0
        return e

    def on_axes(self) -> "Parameters":
        """The same start fabric with every axis free (`AXES`): one compiled loss serves fits
        of any free parameters (see `embedding`)."""
        return Parameters(AXES, self.start)

    def values(self, fabric: Fabric) -> dict[str, np.ndarray]:
        """The free parameters of `fabric` in SI: scalars, or (warp, weft) pairs for a common
        `stretch` / `bend` factor."""
        out = {}
        for name in self.names:
            value = np.asarray(getattr(fabric, _field(name)))
            out[name] = value[("warp", "weft").index(name.split("_")[1])] if "_" in name else value
        return out

    def unit(self, name: str) -> str:
        return UNITS[_field(name)]


__all__ = ["AXES", "FREE", "LIMIT", "Parameters", "check_free"]
