"""Pressed creases: a rest fold held by the bending (a pleat's folds, a pressed edge), and
the bending across a seam (a hinge resting flat, `clothjax.garment.mesh_pattern`).

A crease runs along a line where the cloth is cut for the ordinary bending: the two sides
are separate sheets of particles joined by zero-length seam springs (so neither side's
smooth bending sees the fold, a free edge on each side), and for every segment of the
line a hinge between the two triangles on it carries the crease's own energy

    E = K ℓ (1 − cos(θ − θ₀)),   K = B_⊥ / w,

with θ the fold angle between the two triangles (0 flat, +π folded flat with their front
faces together: a valley fold seen from the front; −π: a mountain fold), θ₀ the pressed
angle, ℓ the segment's rest length, w the crease's width (the cloth a pressed fold bends
over, ~ a few thicknesses) and B_⊥ the fabric's bending rigidity across the line, so a
crease takes the fabric's fitted bending (warp, weft) along its direction. Near the rest
angle E ≈ ½ K ℓ (θ − θ₀)², the energy of bending the width w by θ − θ₀; unlike the
quadratic form it is smooth through θ = ±π, where a pleat's folds rest.

The fold angle is read from the two triangles' normals, oriented by the material front,
so it is invariant under rigid motions and needs no reference frame.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .bending import AbstractBending
from .compiled import to_device
from .elements import AbstractElements
from .fabric import Fabric

CREASE_WIDTH = 2e-3
"""Default width w of a pressed crease, m (K = B_⊥ / w: for cotton, B ≈ 1.6·10⁻⁵ N·m, 8 mN)."""


def _unit(v):
    return v / jnp.sqrt(jnp.sum(v * v, -1, keepdims=True))


def fold_angles(x: Float[Array, "... 6 3"]) -> Float[Array, "..."]:
    """Fold angle θ (rad, in (−π, π]) of hinges given by six points each: the left side's
    edge (a₀, a₁) and the left triangle's third point o_a, then the right side's edge
    (b₀, b₁) (matched to a₀, a₁) and third point o_b; "left" in the flat pattern, looking
    along a₀ → a₁ from the front. Positive: the front faces fold towards each other."""
    a0, a1, oa, b0, b1, ob = (x[..., k, :] for k in range(6))
    na = _unit(jnp.cross(a1 - a0, oa - a0))
    nb = _unit(jnp.cross(ob - b0, b1 - b0))
    e = _unit(a1 - a0 + b1 - b0)
    return jnp.arctan2(-jnp.sum(jnp.cross(na, nb) * e, -1), jnp.sum(na * nb, -1))


class Creases(AbstractElements):
    """Crease hinges (see the module docstring).

    Attributes:
        index: (E, 6) particles a₀, a₁, o_a, b₀, b₁, o_b of each hinge (`fold_angles`).
        rest_angle: (E,) θ₀, rad.
        weight: (E, 3) ℓ / w times the weights of (B_w, 2√(B_w B_f), B_f) that give the
            rigidity across the crease line, m/m (dimensionless).
    """

    index: Int[Array, "E 6"]
    rest_angle: Float[Array, " E"]
    weight: Float[Array, "E 3"]

    @classmethod
    def build(cls, index, rest_angle, length, direction, grain, width=CREASE_WIDTH) -> "Creases":
        """Hinges (E, 6) with rest angles (E,) rad, segment lengths (E,) m, the line's
        direction in the pattern (E,) rad, the cloth's grain there (E,) rad, and the crease
        width(s) w, m. Direction and grain may be (E, k), one per side of a hinge whose sides
        lie in k pieces of cloth cut differently (a seam's two panels): the rigidity across
        the line is then the mean of the sides'."""
        index = np.asarray(index, np.int64).reshape(-1, 6)
        rest_angle, length, width = (
            np.broadcast_to(np.asarray(a, np.float64), (len(index),)) for a in (rest_angle, length, width))
        # (E,) or (E, k): a hinge's k sides (a seam's two panels), their rigidities averaged
        direction, grain = (np.asarray(a, np.float64) for a in (direction, grain))
        sides = (len(index), max(direction.shape[1:] + grain.shape[1:], default=1))
        direction, grain = (np.broadcast_to(a.reshape(a.shape + (1,) * (2 - a.ndim)), sides) for a in (direction, grain))
        if not np.all(np.isfinite(rest_angle) & (np.abs(rest_angle) <= np.pi)):
            raise ValueError("a crease's rest angle must be finite and within ±180°")
        if not np.all(np.isfinite(width) & (width > 0)):
            raise ValueError("a crease's width must be a positive length in metres")
        # bending across the line: the curvature runs perpendicular to it, at α + 90° from
        # the warp, so the strip rigidity is (√B_w sin²α + √B_f cos²α)²
        alpha = direction - grain
        s2, c2 = np.sin(alpha) ** 2, np.cos(alpha) ** 2
        weight = (length / width)[:, None] * np.stack([s2 * s2, s2 * c2, c2 * c2], -1).mean(1)
        return cls(index=to_device(index, dtype=jnp.int32), rest_angle=to_device(rest_angle),
                   weight=to_device(weight))

    def stiffness(self, fabric: Fabric) -> Float[Array, " E"]:
        """K ℓ of every hinge, N·m."""
        return self.weight @ AbstractBending.curvature_weights(fabric)

    def angles(self, x: Float[Array, "N 3"]) -> Float[Array, " E"]:
        """The fold angle of every hinge at positions x, rad."""
        return fold_angles(x[self.index])

    def local_energy(self, x, fabric):
        return self.stiffness(fabric) * (1.0 - jnp.cos(fold_angles(x) - self.rest_angle))

    def tangent_stiffness(self, x, fabric):
        # Gauss–Newton: K ℓ cos(θ − θ₀) ∇θ ∇θᵀ, kept where the hinge is within 90° of its
        # rest angle (beyond, the exact Hessian of the cosine is negative along ∇θ).
        theta, g = jax.vmap(jax.value_and_grad(fold_angles))(x[self.index])
        g = g.reshape(len(self.rest_angle), 18)
        c = jnp.maximum(jnp.cos(theta - self.rest_angle), 0.0) * self.stiffness(fabric)
        return c[:, None, None] * g[:, :, None] * g[:, None, :]
