"""The scene: a cloth placed in the world with everything except the fabric parameters.

`Scene` is the single source of truth that the dynamics (`simulate`) and the equilibrium
solver (`settle`) read: the spring sets built from the `Cloth`, the particles' start
positions, which particles are held, colliders, extra springs (seams), gravity, and the
band structure of the stiffness matrix. Physical parameters live in the `Fabric`, so one
Scene serves a whole batch of fabrics.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .banded import BandedLayout, band_ordering
from .contact import Collider, Contact
from .elements import Bending, Springs, StretchShear
from .fabric import GRAVITY, Fabric
from .mesh import Cloth, MeshError


def _element_pairs(index: np.ndarray) -> np.ndarray:
    k = index.shape[1]
    a, b = np.triu_indices(k, 1)
    return np.stack([index[:, a].ravel(), index[:, b].ravel()], 1)


class Scene(eqx.Module):
    """A cloth in the world, ready to simulate or settle with any `Fabric`.

    Attributes:
        positions: (N, 3) start positions, m; held particles stay there.
        free: (n,) indices of the free particles, in the solver's (band) order.
        area: (N,) lumped rest area of each particle, m² (mass = fabric.density × area).
        stretch_shear, bending: the cloth's spring sets.
        springs: extra pair springs (seams, user springs) or None.
        contact: colliders and penalty, or None.
        gravity: (3,) gravitational acceleration, m/s² (lab scenes: (0, 0, −9.80665)).
        edges, edge_rest: (E, 2) mesh edges and their rest lengths (m), for strain limits.
    """

    positions: Float[Array, "N 3"]
    free: Int[Array, " n"]
    area: Float[Array, " N"]
    stretch_shear: StretchShear
    bending: Bending
    springs: Springs | None
    contact: Contact | None
    gravity: Float[Array, "3"]
    edges: Int[Array, "E 2"]
    edge_rest: Float[Array, " E"]
    layout: BandedLayout
    stretch_shear_slots: Int[Array, "E 9 9"]
    bending_slots: Int[Array, "E 18 18"]
    springs_slots: Int[Array, "E 6 6"] | None
    contact_slots: Int[Array, "n 3 3"] | None
    diagonal_slots: Int[Array, " m"]

    @classmethod
    def build(
        cls,
        cloth: Cloth,
        *,
        positions: ArrayLike | None = None,
        held: ArrayLike | None = None,
        colliders: tuple[Collider, ...] = (),
        springs: Springs | None = None,
        gravity: ArrayLike = (0.0, 0.0, -GRAVITY),
        contact_stiffness: float = 1e6,
        contact_margin: float = 5e-4,
    ) -> "Scene":
        """Build a scene from a flat pattern.

        Args:
            cloth: the pattern mesh.
            positions: (N, 3) start positions (default: the flat pattern at z = 0).
            held: (N,) bool mask of particles held in place (clamped, pinned).
            colliders: rigid solids the cloth rests on.
            springs: extra springs, e.g. seams.
            gravity: (3,) m/s².
        """
        n_all = cloth.n_particles
        if positions is None:
            positions = np.concatenate([cloth.uv, np.zeros((n_all, 1))], 1)
        positions = np.asarray(positions, dtype=np.float64)
        if positions.shape != (n_all, 3):
            raise MeshError(f"positions must have shape ({n_all}, 3), got {positions.shape}")
        if not np.all(np.isfinite(positions)):
            raise MeshError("positions contain NaN or infinite values")
        held = np.zeros(n_all, bool) if held is None else np.asarray(held, bool).reshape(-1)
        if held.shape != (n_all,):
            raise MeshError(f"held must be a mask of {n_all} particles, got shape {held.shape}")
        if held.all():
            raise MeshError("every particle is held: nothing can move")

        stretch_shear = StretchShear.build(cloth, held)
        bending = Bending.build(cloth, held)
        index_sets = [np.asarray(stretch_shear.index), np.asarray(bending.index)]
        if springs is not None:
            index_sets.append(np.asarray(springs.index))

        free = np.nonzero(~held)[0]
        local = -np.ones(n_all, np.int64)
        local[free] = np.arange(len(free))
        pairs = np.concatenate([_element_pairs(ix) for ix in index_sets])
        pairs = local[pairs]
        pairs = pairs[(pairs >= 0).all(1) & (pairs[:, 0] != pairs[:, 1])]
        order, width = band_ordering(len(free), pairs, cloth.uv[free])
        free = free[order]
        position_of = -np.ones(n_all, np.int64)
        position_of[free] = np.arange(len(free))

        layout = BandedLayout(n_dof=3 * len(free), bandwidth=3 * width + 2)

        def dofs(index):
            p = position_of[np.asarray(index)]  # (E, k)
            d = (3 * p[..., None] + np.arange(3)).reshape(p.shape[0], -1)
            return np.where(np.repeat(p, 3, axis=1) >= 0, d, -1)

        slots = lambda index: jnp.asarray(layout.element_slots(dofs(index)))
        contact = Contact(colliders, contact_stiffness, contact_margin) if colliders else None

        edges = cloth.edges()
        return cls(
            positions=jnp.asarray(positions),
            free=jnp.asarray(free, dtype=jnp.int32),
            area=jnp.asarray(cloth.vertex_areas()),
            stretch_shear=stretch_shear,
            bending=bending,
            springs=springs,
            contact=contact,
            gravity=jnp.asarray(gravity, dtype=float).reshape(3),
            edges=jnp.asarray(edges),
            edge_rest=jnp.asarray(np.linalg.norm(cloth.uv[edges[:, 1]] - cloth.uv[edges[:, 0]], axis=1)),
            layout=layout,
            stretch_shear_slots=slots(stretch_shear.index),
            bending_slots=slots(bending.index),
            springs_slots=None if springs is None else slots(springs.index),
            contact_slots=None if contact is None else slots(free[:, None]),
            diagonal_slots=jnp.asarray(layout.diagonal_slots()),
        )

    # ------------------------------------------------------------------ state helpers
    @property
    def n_particles(self) -> int:
        return self.positions.shape[0]

    @property
    def held(self) -> Bool[Array, " N"]:
        """(N,) mask of held particles."""
        return jnp.ones(self.n_particles, bool).at[self.free].set(False)

    def expand(self, q: Float[Array, "n 3"]) -> Float[Array, "N 3"]:
        """All particle positions from the free ones (held particles at their positions)."""
        return self.positions.at[self.free].set(q)

    def mass(self, fabric: Fabric) -> Float[Array, " N"]:
        """Particle masses, kg."""
        return fabric.density * self.area

    # ------------------------------------------------------------------ physics
    def potential_energy(self, x: Float[Array, "N 3"], fabric: Fabric) -> Float[Array, ""]:
        """Elastic + gravitational + contact + spring energy, J."""
        e = self.stretch_shear.energy(x, fabric) + self.bending.energy(x, fabric)
        if self.springs is not None:
            e = e + self.springs.energy(x, fabric)
        if self.contact is not None:
            e = e + self.contact.energy(x, self.area)
        return e - jnp.sum(self.mass(fabric) * (x @ self.gravity))

    def forces(self, x: Float[Array, "N 3"], v: Float[Array, "N 3"], fabric: Fabric) -> Float[Array, "N 3"]:
        """Total force on every particle, N: −∇E plus mass-proportional and spring damping."""
        f = -jax.grad(self.potential_energy)(x, fabric)
        f = f - (fabric.damping * self.mass(fabric))[:, None] * v
        if self.springs is not None:
            f = f + self.springs.damping_forces(x, v)
        return f

    def constant_stiffness(self, fabric: Fabric) -> Float[Array, " size"]:
        """The part of the tangent stiffness that does not depend on the positions (the
        bend springs, which are quadratic), banded, N/m."""
        return self.layout.zeros().at[self.bending_slots].add(self.bending.tangent_stiffness(self.positions, fabric))

    def tangent_stiffness(self, x: Float[Array, "N 3"], fabric: Fabric,
                          constant: Float[Array, " size"] | None = None) -> Float[Array, " size"]:
        """Tangent stiffness over the free DOFs (a positive semi-definite approximation of
        the Hessian of the potential energy, see `AbstractElements.tangent_stiffness`),
        banded, N/m. Pass `constant_stiffness(fabric)` when calling it repeatedly."""
        flat = self.constant_stiffness(fabric) if constant is None else constant
        flat = flat.at[self.stretch_shear_slots].add(self.stretch_shear.tangent_stiffness(x, fabric))
        if self.springs is not None:
            flat = flat.at[self.springs_slots].add(self.springs.tangent_stiffness(x, fabric))
        if self.contact is not None:
            flat = flat.at[self.contact_slots].add(self.contact.tangent_stiffness(x[self.free], self.area[self.free]))
        # Without the barrier XLA fuses the scatter into every consumer of the blocks and
        # recomputes it there (20× slower factorisation).
        return jax.lax.optimization_barrier(flat)
