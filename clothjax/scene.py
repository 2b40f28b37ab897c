"""The scene: a cloth placed in the world with everything except the fabric parameters.

`Scene` is the single source of truth that the dynamics (`simulate`) and the equilibrium
solver (`settle`) read: the spring sets built from the `Cloth`, the particles' start
positions, which particles are held, colliders, extra springs (seams), gravity, and the
storage layout of the stiffness matrix (banded or sparse). Physical parameters live in the
`Fabric`, so one Scene serves a whole batch of fabrics.
"""

from __future__ import annotations

import dataclasses
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from .banded import BandedLayout, band_ordering
from .bending import AbstractBending, Bending, StructuredBending
from .collision import SelfCollision
from .compiled import to_device
from .contact import Collider, Contact
from .friction import SLIP, Friction
from .creases import Creases
from .elements import AbstractSprings, StretchShear
from .fabric import GRAVITY, Fabric
from .mesh import Cloth, MeshError
from .sparse import SparseLayout
from .tethers import Tethers


BANDED_LIMIT = 2e9
"""Largest n b² (unknowns × squared half-bandwidth) for which `Scene.build(solver="auto")`
picks the banded factorisation. Measured: a Cusick drape (n b² = 3.9·10⁸) settles in 10.8 s
banded and 14 s sparse; a 10⁴-particle sheet (2.4·10¹⁰) is far faster sparse. Again
2026-12-18 (warm, 6 mm, whole `lab.cusick`): 3.0–3.1 s banded, 3.4–3.7 s sparse alone; two
processes side by side 2.3–2.8 s against 2.8–3.3 s each; the 12 mm pattern mesh 0.24–0.31
s against 0.31–0.37 s."""


def _component_slots(layout: BandedLayout | SparseLayout, position_of: np.ndarray, pairs: np.ndarray) -> Array:
    """(M, 3) storage slots of the entries (3p + c, 3q + c) of particle pairs (p, q) (M, 2)."""
    p = position_of[pairs]  # (M, 2); −1 for held particles
    dof = np.where(p[..., None] >= 0, 3 * p[..., None] + np.arange(3), -1)  # (M, 2, 3)
    return to_device(layout.slots(dof[:, 0], dof[:, 1]))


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
        stretch_shear, bending: the cloth's spring sets (None in a pure spring net).
        bending_preconditioner: a bending on narrower stencils whose Hessian stands in for
            `bending`'s in the factorised tangent stiffness, or None (bending's own).
        springs: explicit pair springs (seams, user springs, a classic mass-spring net) or
            None, in the layout that evaluates them fastest (`Springs.by_offset`).
        creases: pressed folds (`Creases`: a pleat's folds) or None.
        contact: colliders and penalty, or None.
        self_collision: the barrier between the cloth's own layers (`SelfCollision`), or None.
        tethers: springs pulling particles to fixed points (`Tethers`: a guide towards a
            scan), or None (see `tethered`).
        friction: the bodies' friction on the cloth, lagged at anchors (`Friction`; see
            `with_friction`), or None (frictionless).
        gravity: (3,) gravitational acceleration, m/s² (lab scenes: (0, 0, −9.80665)).
        edges, edge_rest: (E, 2) mesh edges and their rest lengths (m), for strain limits.
        is_free: (N,) mask of the particles that move.
    """

    positions: Float[Array, "N 3"]
    free: Int[Array, " n"]
    area: Float[Array, " N"]
    stretch_shear: StretchShear | None
    bending: AbstractBending | None
    bending_preconditioner: AbstractBending | None
    springs: AbstractSprings | None
    creases: Creases | None
    contact: Contact | None
    self_collision: SelfCollision | None
    gravity: Float[Array, "3"]
    edges: Int[Array, "E 2"]
    edge_rest: Float[Array, " E"]
    is_free: Bool[Array, " N"]
    layout: BandedLayout | SparseLayout
    stretch_shear_slots: Int[Array, "E 9 9"] | None
    bending_slots: Int[Array, "M 3"] | None
    springs_slots: Int[Array, "E 6 6"] | None
    creases_slots: Int[Array, "E 18 18"] | None
    contact_slots: Int[Array, "n 3 3"] | None
    diagonal_slots: Int[Array, " m"]
    tethers: Tethers | None = None
    friction: Friction | None = None

    @classmethod
    def build(
        cls,
        cloth: Cloth,
        *,
        positions: ArrayLike | None = None,
        held: ArrayLike | None = None,
        colliders: tuple[Collider, ...] = (),
        springs: AbstractSprings | None = None,
        creases: Creases | None = None,
        gravity: ArrayLike = (0.0, 0.0, -GRAVITY),
        contact_stiffness: float = 1e6,
        contact_margin: float = 5e-4,
        membrane: bool = True,
        area: ArrayLike | None = None,
        ordering_angle: float = 0.0,
        ordering_uv: ArrayLike | None = None,
        solver: str = "auto",
        bending: str = "consistent",
        preconditioner: str = "auto",
        self_collision: float | None = None,
        self_collision_stiffness: float | None = None,
        self_collision_margin: float | None = None,
        friction: float | None = None,
        friction_slip: float = SLIP,
    ) -> "Scene":
        """Build a scene from a flat pattern.

        Args:
            cloth: the pattern mesh.
            positions: (N, 3) start positions (default: the flat pattern at z = 0).
            held: (N,) bool mask of particles held in place (clamped, pinned).
            colliders: rigid solids the cloth rests on.
            springs: extra springs, e.g. seams (`Springs`; regular nets are converted to
                `OffsetSprings`).
            creases: pressed folds along lines where the cloth is cut and sewn together
                again (`Creases`, e.g. from `clothjax.garment.mesh_pattern`'s pleats).
            gravity: (3,) m/s².
            membrane: False for a classic mass-spring net: the cloth's triangles then carry
                no stretch, shear or bending energy (the fabric's elastic parameters are
                unused) and `springs` alone hold it together.
            area: (N,) lumped area per particle, m² (default: from the triangles); the
                particle masses are fabric.density × area.
            ordering_angle: the pattern's turn (rad) relative to a reference copy of its
                mesh. The unknowns are ordered for the banded solver in the pattern turned
                back by it, so turned copies of one mesh get the same banded layout and reuse
                each other's compiled solvers (the layout's bandwidth is static).
            ordering_uv: (N, 2) coordinates by which to order the unknowns instead of the
                pattern's (e.g. a grid's integer indices): scaled copies of one mesh then
                get the same layout and share compiled solvers.
            solver: the factorisation of the Newton steps and implicit gradients:
                "banded" (LAPACK's banded Cholesky, `clothjax.banded`), "sparse" (CHOLMOD
                with a fill-reducing ordering, `clothjax.sparse`), or "auto": banded while
                its cost n b² stays below `BANDED_LIMIT` (small strips), sparse beyond.
            bending: "consistent" (`Bending`: converges on any triangulation) or
                "structured" (`StructuredBending`: the six-particle stencils, second-order
                on structured grids and polar discs only, with factors 2–4× cheaper; the
                lab scenes use it on their own structured meshes).
            preconditioner: the bending Hessian inside the factorised tangent stiffness
                (the Newton steps' and implicit gradients' preconditioner; their CG uses the
                exact Hessian, so the drape is an equilibrium of the same energy either way,
                though where there are several, e.g. fold patterns, the Newton path may
                reach another, and the gradient is the same): "exact", "structured"
                (`StructuredBending`'s six-particle stencils standing in for `Bending`'s
                wider ones: half the nonzeros, factors 2–3.5× cheaper at 10⁴ particles, but
                more Newton steps) or "auto": structured with the sparse
                solver and consistent bending, exact otherwise.
            self_collision: the cloth's thickness h (m) to keep its layers apart by
                (`SelfCollision`; the explicit springs' pairs count as joined: seams), or
                None for none.
            self_collision_stiffness: its barrier's stiffness k, N/m³ (default `contact_stiffness`).
            self_collision_margin: how far beyond the thickness its candidate pairs reach,
                m (default twice the thickness); `settle` moves no particle farther than
                half of it in one Newton step.
            friction: the colliders' friction coefficient μ on the cloth (`Friction`,
                e.g. `FRICTION`), or None for frictionless contact. The scene starts with no
                particle anchored (nothing touches yet); `with_friction` anchors them.
            friction_slip: the slip length ε below which a particle sticks, m.
        """
        if solver not in ("auto", "banded", "sparse"):
            raise ValueError(f"solver must be 'auto', 'banded' or 'sparse', got {solver!r}")
        if preconditioner not in ("auto", "exact", "structured"):
            raise ValueError(f"preconditioner must be 'auto', 'exact' or 'structured', got {preconditioner!r}")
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
        if friction is not None:
            if not colliders:
                raise ValueError("friction needs colliders to act between")
            if not (np.isfinite(friction) and friction >= 0):
                raise ValueError(f"the friction coefficient must be a non-negative number, got {friction}")
            if not (np.isfinite(friction_slip) and friction_slip > 0):
                raise ValueError(f"the friction's slip length must be a positive length in metres, got {friction_slip}")

        if area is None:
            area = cloth.vertex_areas()
        area = np.broadcast_to(np.asarray(area, dtype=np.float64), (n_all,))
        if not np.all(np.isfinite(area) & (area > 0)):
            raise MeshError("area must be positive and finite for every particle")
        stretch_shear = StretchShear.build(cloth, held) if membrane else None
        bending_kinds = {"consistent": Bending, "structured": StructuredBending}
        if bending not in bending_kinds:
            raise ValueError(f"bending must be 'consistent' or 'structured', got {bending!r}")
        bending = bending_kinds[bending].build(cloth, held) if membrane else None
        index_sets = [np.asarray(stretch_shear.index)] if membrane else []
        if membrane:
            bending_pairs = bending.hessian_pairs(n_all)
            index_sets.append(bending_pairs)
        if springs is not None:
            springs = springs.by_offset()
            index_sets.append(np.asarray(springs.index))
        if creases is not None:
            index_sets.append(np.asarray(creases.index))
        if not index_sets:
            raise MeshError("nothing holds the cloth together: no membrane and no springs")

        free = np.nonzero(~held)[0]
        local = -np.ones(n_all, np.int64)
        local[free] = np.arange(len(free))
        pairs = np.concatenate([_element_pairs(ix) for ix in index_sets])
        pairs = local[pairs]
        pairs = pairs[(pairs >= 0).all(1) & (pairs[:, 0] != pairs[:, 1])]
        cos, sin = math.cos(ordering_angle), math.sin(ordering_angle)
        reference_uv = cloth.uv if ordering_uv is None else np.asarray(ordering_uv, dtype=float).reshape(n_all, 2)
        reference_uv = reference_uv[free] @ np.array([[cos, -sin], [sin, cos]])  # turned back by the angle
        order, width = band_ordering(len(free), pairs, reference_uv)
        n_dof, bandwidth = 3 * len(free), 3 * width + 2
        banded = solver == "banded" or (solver == "auto" and n_dof * bandwidth**2 <= BANDED_LIMIT)
        if preconditioner == "auto":
            preconditioner = "structured" if not banded and isinstance(bending, Bending) else "exact"
        bending_preconditioner = None
        if membrane and preconditioner == "structured" and not isinstance(bending, StructuredBending):
            bending_preconditioner = StructuredBending.build(cloth, held, strict=False)
            bending_pairs = index_sets[1] = bending_preconditioner.hessian_pairs(n_all)
            pairs = local[np.concatenate([_element_pairs(ix) for ix in index_sets])]
            pairs = pairs[(pairs >= 0).all(1) & (pairs[:, 0] != pairs[:, 1])]
            if banded:
                order, width = band_ordering(len(free), pairs, reference_uv)
                bandwidth = 3 * width + 2
        if banded:
            free = free[order]
            layout = BandedLayout(n_dof=n_dof, bandwidth=bandwidth)
        else:  # CHOLMOD orders the unknowns itself; the particles keep the mesh's order
            # each particle pair once before it becomes nine DOF pairs: elements share pairs
            # (the 1 cm skirt's 614,682 stored entries came from 4.2 million DOF pairs;
            # from 0.6 million so)
            lo, hi = pairs.min(1), pairs.max(1)
            key = np.unique(lo * len(free) + hi)
            pairs = np.stack([key // len(free), key % len(free)], 1)
            block = (3 * pairs[:, :, None] + np.arange(3))  # (P, 2, 3): DOFs of both particles
            dof_pairs = np.stack(np.broadcast_arrays(block[:, 0, :, None], block[:, 1, None, :]), -1)
            own = 3 * np.arange(len(free))[:, None, None, None] + np.stack(np.meshgrid(np.arange(3), np.arange(3),
                                                                                       indexing="ij"), -1)
            layout = SparseLayout.from_pairs(n_dof, np.concatenate([dof_pairs.reshape(-1, 2), own.reshape(-1, 2)]))
        position_of = -np.ones(n_all, np.int64)
        position_of[free] = np.arange(len(free))

        def dofs(index):
            p = position_of[np.asarray(index)]  # (E, k)
            d = (3 * p[..., None] + np.arange(3)).reshape(p.shape[0], -1)
            return np.where(np.repeat(p, 3, axis=1) >= 0, d, -1)

        slots = lambda index: to_device(layout.element_slots(dofs(index)))
        contact = Contact(colliders, contact_stiffness, contact_margin) if colliders else None
        if self_collision is not None:
            self_collision = SelfCollision.build(
                cloth.faces, positions, thickness=self_collision,
                stiffness=contact_stiffness if self_collision_stiffness is None else self_collision_stiffness,
                margin=self_collision_margin,
                joined=None if springs is None else np.asarray(springs.pairs().index), uv=cloth.uv)

        if membrane:
            edges = cloth.edges()
            edge_rest = np.linalg.norm(cloth.uv[edges[:, 1]] - cloth.uv[edges[:, 0]], axis=1)
        else:  # a spring net's strain limit applies to its springs
            net = springs.pairs()
            edges, edge_rest = np.asarray(net.index), np.asarray(net.rest)
        return cls(
            positions=to_device(positions),
            free=to_device(free, dtype=jnp.int32),
            area=to_device(area),
            stretch_shear=stretch_shear,
            bending=bending,
            bending_preconditioner=bending_preconditioner,
            springs=springs,
            creases=creases,
            contact=contact,
            self_collision=self_collision,
            gravity=to_device(gravity, dtype=float).reshape(3),
            edges=to_device(edges),
            edge_rest=to_device(edge_rest),
            is_free=to_device(~held),
            layout=layout,
            stretch_shear_slots=None if stretch_shear is None else slots(stretch_shear.index),
            bending_slots=None if bending is None else _component_slots(layout, position_of, bending_pairs),
            springs_slots=None if springs is None else slots(springs.index),
            creases_slots=None if creases is None else slots(creases.index),
            contact_slots=None if contact is None and self_collision is None else slots(free[:, None]),
            diagonal_slots=to_device(layout.diagonal_slots()),
            friction=None if friction is None else Friction.none(n_all, friction, friction_slip),
        )

    # ------------------------------------------------------------------ state helpers
    @property
    def n_particles(self) -> int:
        return self.positions.shape[0]

    @property
    def held(self) -> Bool[Array, " N"]:
        """(N,) mask of held particles."""
        return ~self.is_free

    def astype(self, dtype) -> "Scene":
        """The scene with its floating-point arrays in `dtype` (e.g. jnp.float32 for fast
        dynamics; static drapes need float64, see `clothjax/__init__.py`)."""
        cast = lambda a: a.astype(dtype) if eqx.is_array(a) and jnp.issubdtype(a.dtype, jnp.floating) else a
        return jax.tree.map(cast, self)

    def expand(self, q: Float[Array, "n 3"]) -> Float[Array, "N 3"]:
        """All particle positions from the free ones (held particles at their positions)."""
        return self.positions.at[self.free].set(q)

    def with_contacts(self, x: Float[Array, "N 3"]) -> "Scene":
        """The scene with its self-collision candidates found at positions x (itself when it
        has no self-collision): call before evaluating energies or forces near x."""
        if self.self_collision is None:
            return self
        return eqx.tree_at(lambda s: s.self_collision, self, self.self_collision.with_candidates(x))

    def with_friction(self, x: Float[Array, "N 3"]) -> "Scene":
        """The scene with its friction lagged at positions x (`Friction.anchored`: the
        contact's normal forces there, and the particles not in contact at the last
        anchoring anchored at x), itself when it has none: call before settling from x.
        One compiled solve serves every anchoring (the same arrays)."""
        if self.friction is None:
            return self
        return eqx.tree_at(lambda s: s.friction, self, self.friction.anchored(x, self.contact, self.area))

    def tethered(self, targets: ArrayLike | None, stiffness: ArrayLike | None = None,
                 weight: ArrayLike | None = None) -> "Scene":
        """The scene with every particle pulled towards `targets` (N, 3) m by `Tethers` of
        `stiffness` N/m³ (and per-particle `weight`, 0–1), or without tethers for targets None."""
        if targets is None:
            return dataclasses.replace(self, tethers=None)
        if stiffness is None or (isinstance(stiffness, (int, float)) and not (0 <= stiffness < float("inf"))):
            raise ValueError(f"tethers need a stiffness: a non-negative number of N/m³, got {stiffness!r}")
        targets = jnp.asarray(targets, dtype=float)
        if targets.shape != self.positions.shape:
            raise ValueError(f"tether targets must have shape {self.positions.shape}, got {targets.shape}")
        slots = self.contact_slots
        if slots is None:  # the same slots the contact's per-particle blocks use
            n = int(self.free.shape[0])
            slots = to_device(self.layout.element_slots(3 * np.arange(n)[:, None] + np.arange(3)))
        return dataclasses.replace(self, tethers=Tethers(targets, stiffness, weight), contact_slots=slots)

    def mass(self, fabric: Fabric) -> Float[Array, " N"]:
        """Particle masses, kg."""
        return fabric.density * self.area

    # ------------------------------------------------------------------ physics
    def _field_energy(self, x: Float[Array, "N 3"], fabric: Fabric) -> Float[Array, ""]:
        """Everything but the explicit springs: membrane, bending, creases, contact, friction, gravity, J."""
        e = -jnp.sum(self.mass(fabric) * (x @ self.gravity))
        for elements in (self.stretch_shear, self.bending, self.creases):
            if elements is not None:
                e = e + elements.energy(x, fabric)
        if self.contact is not None:
            e = e + self.contact.energy(x, self.area)
        if self.self_collision is not None:
            e = e + self.self_collision.energy(x, self.area)
        if self.tethers is not None:
            e = e + self.tethers.energy(x, self.area)
        if self.friction is not None:
            e = e + self.friction.energy(x)
        return e

    def potential_energy(self, x: Float[Array, "N 3"], fabric: Fabric) -> Float[Array, ""]:
        """Elastic + gravitational + contact + spring energy, J."""
        e = self._field_energy(x, fabric)
        return e if self.springs is None else e + self.springs.energy(x, fabric)

    def forces(self, x: Float[Array, "N 3"], v: Float[Array, "N 3"], fabric: Fabric) -> Float[Array, "N 3"]:
        """Total force on every particle, N: −∇E plus mass-proportional and spring damping
        (the springs give their elastic and dashpot forces in one pass)."""
        f = -jax.grad(self._field_energy)(x, fabric) - (fabric.damping * self.mass(fabric))[:, None] * v
        return f if self.springs is None else f + self.springs.forces(x, v)

    def constant_stiffness(self, fabric: Fabric) -> Float[Array, " size"]:
        """The part of the tangent stiffness that does not depend on the positions (the
        bending, whose energy is quadratic), in the layout's storage, N/m."""
        flat = self.layout.zeros()
        if self.bending is None:
            return flat
        bending = self.bending if self.bending_preconditioner is None else self.bending_preconditioner
        # H ⊗ I₃ with H on the pairs of `hessian_pairs`
        return flat.at[self.bending_slots].add(bending.hessian_values(fabric)[:, None])

    def tangent_stiffness(self, x: Float[Array, "N 3"], fabric: Fabric,
                          constant: Float[Array, " size"] | None = None, exact: bool = False) -> Float[Array, " size"]:
        """Tangent stiffness over the free DOFs (a positive semi-definite approximation of
        the Hessian of the potential energy, see `AbstractElements.tangent_stiffness`),
        in the layout's storage (banded or sparse), N/m. Pass `constant_stiffness(fabric)` when calling it repeatedly.

        exact: the elements' exact Hessians instead (`AbstractElements.hessian`: indefinite
        where cloth is compressed); the bending, contacts, self-collision and tethers are as
        in the tangent stiffness either way."""
        flat = self.constant_stiffness(fabric) if constant is None else constant
        elements = (lambda e: e.hessian) if exact else (lambda e: e.tangent_stiffness)
        if self.stretch_shear is not None:
            flat = flat.at[self.stretch_shear_slots].add(elements(self.stretch_shear)(x, fabric))
        if self.springs is not None:
            flat = flat.at[self.springs_slots].add(elements(self.springs)(x, fabric))
        if self.creases is not None:
            flat = flat.at[self.creases_slots].add(elements(self.creases)(x, fabric))
        if self.contact is not None:
            flat = flat.at[self.contact_slots].add(self.contact.tangent_stiffness(x[self.free], self.area[self.free]))
        if self.self_collision is not None:
            blocks = self.self_collision.tangent_stiffness(x, self.area)
            flat = flat.at[self.contact_slots].add(blocks[self.free])
        if self.tethers is not None:
            blocks = self.tethers.tangent_stiffness(self.area, self.free)
            flat = flat.at[self.contact_slots].add(blocks)
        if self.friction is not None:
            flat = flat.at[self.contact_slots].add(self.friction.tangent_stiffness(x, self.free))
        # Without the barrier XLA fuses the scatter into every consumer of the blocks and
        # recomputes it there (20× slower factorisation).
        return jax.lax.optimization_barrier(flat)
