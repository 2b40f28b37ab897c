"""Energies written per element, in the jax-md style: forces are `-jax.grad` of the energy.

An element set holds E elements that each couple k particles. Its leaves all have a leading
axis E, so one element is the same module with that axis removed and the energy of the
set is `vmap` of the element energy. The same per-element function gives the element
Hessians (E, 3k, 3k) that the equilibrium solver assembles.

The spring sets of the improved mass-spring model are derived from a `Cloth` and a `Fabric`:

- `StretchShear`: per triangle, a warp spring, a weft spring and a shear spring. The warp
  (weft) spring measures the stretch of the warp (weft) thread through the triangle,
  |∂x/∂w| − 1, the shear spring the cosine of the angle between the two threads. With
  energy density ½(S_w ε_w² + S_f ε_f² + G γ²) times the rest area, the spring constants
  follow from the fabric's N/m values and the rest geometry, so the membrane is the same at
  any mesh size.
- `Bending` (in `clothjax.bending`): the curvature of the cloth from recovered gradients,
  on any triangulation.
- `Springs`: explicit pair springs k(|x_j − x_i| − l₀) with dashpots (seams, user springs).
"""

from __future__ import annotations

import abc
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from .compiled import to_device
from .fabric import Fabric
from .mesh import Cloth


class AbstractElements(eqx.Module):
    """A set of E elements, each coupling k particles.

    Subclasses hold per-element arrays (leading axis E) and define `local_energy` for a
    single element (the same module without the E axis).
    """

    index: eqx.AbstractVar[Int[Array, "E k"]]

    @abc.abstractmethod
    def local_energy(self, x: Float[Array, "k 3"], fabric: Fabric) -> Float[Array, ""]:
        """Energy of one element, J, given the positions of its k particles, m."""

    @property
    def size(self) -> int:
        return self.index.shape[0]

    def energies(self, x: Float[Array, "N 3"], fabric: Fabric) -> Float[Array, " E"]:
        """Energy of every element, J."""
        return jax.vmap(type(self).local_energy, in_axes=(0, 0, None))(self, x[self.index], fabric)

    def energy(self, x: Float[Array, "N 3"], fabric: Fabric) -> Float[Array, ""]:
        """Total energy of the set, J."""
        return jnp.sum(self.energies(x, fabric))

    def hessian(self, x: Float[Array, "N 3"], fabric: Fabric) -> Float[Array, "E 3k 3k"]:
        """Per-element exact Hessian of the energy (E, 3k, 3k), N/m; indefinite where an
        element is compressed."""
        k = self.index.shape[-1]

        def one(element, xe):
            return jax.hessian(lambda y: element.local_energy(y.reshape(k, 3), fabric))(xe.reshape(-1))

        return jax.vmap(one)(self, x[self.index])

    def tangent_stiffness(self, x: Float[Array, "N 3"], fabric: Fabric) -> Float[Array, "E 3k 3k"]:
        """Per-element tangent stiffness (E, 3k, 3k), N/m: a positive semi-definite
        approximation of each element's Hessian (the exact Hessian here; subclasses whose
        Hessian can be indefinite drop the destabilising terms)."""
        return self.hessian(x, fabric)


def _stretch_hessian(d: Float[Array, "3"], rest: Float[Array, ""]) -> Float[Array, "3 3"]:
    """Hessian of ½(|d| − rest)² in d, with the compressive (negative) part dropped.

    The exact Hessian is n nᵀ + (1 − rest/|d|)(I − n nᵀ): the transverse term stiffens a
    stretched spring (kept) and is negative for a compressed one (dropped, as it makes the
    tangent stiffness indefinite and a compressed cloth buckles instead). A zero-length
    spring (rest = 0, a seam) has the Hessian I, also where its ends meet."""
    length = _spring_lengths(d)
    n = d / length
    outer = jnp.outer(n, n)
    return outer + jnp.maximum(1.0 - rest / length, 0.0) * (jnp.eye(3) - outer)


def _active_faces(cloth: Cloth, held: np.ndarray) -> np.ndarray:
    """Faces with at least one free particle: a fully held face has constant energy."""
    return np.nonzero(~held[cloth.faces].all(1))[0]


class StretchShear(AbstractElements):
    """Warp, weft and shear springs of each triangle (the cloth's membrane).

    Attributes:
        index: (E, 3) particles of each triangle.
        rest_inverse: (E, 2, 2) inverse of the rest edge matrix in the grain frame, 1/m:
            [x₁ − x₀, x₂ − x₀] @ rest_inverse = [∂x/∂w, ∂x/∂f] (warp, weft thread tangents).
        area: (E,) rest area, m².
    """

    index: Int[Array, "E 3"]
    rest_inverse: Float[Array, "E 2 2"]
    area: Float[Array, " E"]

    def local_energy(self, x, fabric):
        tangents = jnp.stack([x[1] - x[0], x[2] - x[0]], axis=-1) @ self.rest_inverse
        warp, weft = tangents[:, 0], tangents[:, 1]
        lw, lf = jnp.linalg.norm(warp), jnp.linalg.norm(weft)
        shear = jnp.dot(warp, weft) / (lw * lf)
        s_warp, s_weft = fabric.stretch[0], fabric.stretch[1]
        return 0.5 * self.area * (s_warp * (lw - 1) ** 2 + s_weft * (lf - 1) ** 2 + fabric.shear * shear**2)

    def thread_tangents(self, x: Float[Array, "... N 3"]) -> Float[Array, "... E 3 2"]:
        """Warp and weft thread tangents of each triangle, [∂x/∂w, ∂x/∂f] as columns
        (any leading batch axes of x are kept)."""
        xe = x[..., self.index, :]
        return jnp.stack([xe[..., 1, :] - xe[..., 0, :], xe[..., 2, :] - xe[..., 0, :]], axis=-1) @ self.rest_inverse

    def thread_strains(self, x: Float[Array, "... N 3"]) -> Float[Array, "... E 2"]:
        """Warp and weft thread strains of each triangle (|∂x/∂w| − 1, |∂x/∂f| − 1)."""
        return jnp.linalg.norm(self.thread_tangents(x), axis=-2) - 1.0

    def tangent_stiffness(self, x, fabric):
        # Warp/weft springs: clamped spring Hessians; shear spring: Gauss–Newton term.
        def one(element, xe):
            r = element.rest_inverse
            weights = jnp.stack([-r[0] - r[1], r[0], r[1]])  # (3 particles, 2 threads)
            tangents = weights.T @ xe  # (2, 3): warp, weft thread tangents
            grad_shear = jax.grad(
                lambda t: jnp.dot(t[0], t[1]) / (jnp.linalg.norm(t[0]) * jnp.linalg.norm(t[1]))
            )(tangents)  # (2, 3)
            h = 0.0
            for a, s_thread in enumerate((fabric.stretch[0], fabric.stretch[1])):
                h = h + s_thread * jnp.kron(jnp.outer(weights[:, a], weights[:, a]),
                                            _stretch_hessian(tangents[a], 1.0))
            g = (weights @ grad_shear).reshape(-1)  # d(shear)/d(positions), (9,)
            return element.area * (h + fabric.shear * jnp.outer(g, g))

        return jax.vmap(one)(self, x[self.index])

    @classmethod
    def build(cls, cloth: Cloth, held: np.ndarray) -> "StretchShear":
        keep = _active_faces(cloth, held)
        p = cloth.grain_coordinates()[keep]
        rest = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=-1)
        return cls(
            index=to_device(cloth.faces[keep]),
            rest_inverse=to_device(np.linalg.inv(rest)),
            area=to_device(0.5 * np.abs(np.linalg.det(rest))),
        )


def _spring_lengths(dx):
    # coincident ends give zero force, not NaN
    return jnp.sqrt(dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2] + jnp.finfo(dx[0].dtype).tiny)


def _spring_energy(dx, stiffness, rest):
    """Σ ½k(|Δx| − l₀)² over a batch of springs, J; dx is the three components of Δx
    (arrays of one shape: element-wise code that vectorises, whatever the layout).

    A zero-length spring (a seam, l₀ = 0) is written ½k|Δx|²: smooth, with finite
    derivatives of every order where its ends meet (|Δx| is not differentiable there)."""
    stretch = jnp.where(rest > 0, (_spring_lengths(dx) - rest) ** 2, _dot(dx, dx))
    return jnp.sum(0.5 * stiffness * stretch)


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _spring_geometry(dx, dv, stiffness, rest, damping):
    """Length l, stretching rate n·Δv (n = Δx/l) and pull magnitude k(l − l₀) + c n·Δv
    of a batch of springs: per-spring scalars (the direction is left as Δx/l)."""
    length = _spring_lengths(dx)
    rate = _dot(dx, dv) / length
    return length, rate, stiffness * (length - rest) + damping * rate


def _spring_pulls(dx, dv, stiffness, rest, damping):
    """Force of each spring (elastic + dashpot) on its first particle, N: three components.

    The gradient of the energy ½k(l − l₀)² in Δx = x_j − x_i plus that of the dashpots'
    Rayleigh dissipation ½c(n·Δv)² in Δv (n = Δx/l): n (k(l − l₀) + c n·Δv); the push on
    j is the opposite. Written out (`tests/test_springs.py` checks it against `jax.grad` of
    `_spring_energy`) so that its derivatives can be too (`_spring_pulls_vjp`)."""
    length, _, magnitude = _spring_geometry(dx, dv, stiffness, rest, damping)
    scale = magnitude / length
    return [d * scale for d in dx]


def _spring_pulls_vjp(dx, dv, stiffness, rest, damping, cotangent):
    """Cotangents of (dx, dv, stiffness, rest, damping) for a cotangent g of the pulls.

    With A = M/l (M the pull magnitude), a = n·g and C = a c/l, the pulls' derivative
    gives Δx̄ = A g + B Δx + C Δv with B = (a (k − A) − C n·Δv)/l, and Δv̄ = C Δx: a few
    per-spring scalars, then one multiply-add per component."""
    length, rate, magnitude = _spring_geometry(dx, dv, stiffness, rest, damping)
    along = _dot(dx, cotangent) / length
    a_coef = magnitude / length
    c_coef = along * damping / length
    b_coef = (along * (stiffness - a_coef) - c_coef * rate) / length
    ddx = [a_coef * g + b_coef * d + c_coef * w for g, d, w in zip(cotangent, dx, dv)]
    ddv = [c_coef * d for d in dx]
    return ddx, ddv, along * (length - rest), -along * stiffness, along * rate


class AbstractSprings(AbstractElements):
    """Explicit pair springs with dashpots: seams, user springs, classic mass-spring nets.

    Force on particle j: −k (l − l₀) d − c ((v_j − v_i)·d) d, with d the unit vector i→j;
    the forces derive from the energy ½k(l − l₀)² and the Rayleigh dissipation ½c(d·Δv)²
    (`_spring_pulls`). Two storage layouts of the same springs: `Springs` (a list of
    pairs, any topology) and `OffsetSprings` (grouped by index offset, for regular nets).
    """

    index: eqx.AbstractVar[Int[Array, "E 2"]]

    @abc.abstractmethod
    def forces(self, x: Float[Array, "N 3"], v: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
        """Elastic + dashpot force on every particle, N."""

    @abc.abstractmethod
    def pairs(self) -> "Springs":
        """The springs as a list of pairs."""

    def by_offset(self, max_fill: float = 2.0) -> "AbstractSprings":
        """The springs in the layout that evaluates them fastest (see `Springs.by_offset`)."""
        return self

    def damping_forces(self, x: Float[Array, "N 3"], v: Float[Array, "N 3"]) -> Float[Array, "N 3"]:
        """Dashpot forces alone on every particle, N."""
        return self.forces(x, v) - self.forces(x, jnp.zeros_like(v))


class Springs(AbstractSprings):
    """Pair springs stored as a list of pairs (any topology); see `AbstractSprings`.

    Attributes:
        index: (E, 2) particle pairs.
        rest: (E,) rest lengths, m.
        stiffness: (E,) spring constants, N/m.
        damping: (E,) dashpot constants, N·s/m.
    """

    index: Int[Array, "E 2"]
    rest: Float[Array, " E"]
    stiffness: Float[Array, " E"]
    damping: Float[Array, " E"]

    def __init__(self, index, rest, stiffness, damping=0.0):
        self.index = to_device(index, dtype=jnp.int32).reshape(-1, 2)
        n = self.index.shape[0]
        self.rest = jnp.broadcast_to(jnp.asarray(rest, dtype=float), (n,))
        self.stiffness = jnp.broadcast_to(jnp.asarray(stiffness, dtype=float), (n,))
        self.damping = jnp.broadcast_to(jnp.asarray(damping, dtype=float), (n,))

    def local_energy(self, x, fabric):
        return _spring_energy(x[1] - x[0], self.stiffness, self.rest)

    def tangent_stiffness(self, x, fabric):
        def one(element, xe):
            k = element.stiffness * _stretch_hessian(xe[1] - xe[0], element.rest)
            return jnp.block([[k, -k], [-k, k]])

        return jax.vmap(one)(self, x[self.index])

    def pairs(self) -> "Springs":
        return self

    def forces(self, x, v):
        i, j = self.index[:, 0], self.index[:, 1]
        dx, dv = x[j] - x[i], v[j] - v[i]
        pull = jnp.stack(_spring_pulls(dx.T, dv.T, self.stiffness, self.rest, self.damping), 1)
        return jnp.zeros_like(x).at[i].add(pull).at[j].add(-pull)

    def by_offset(self, max_fill: float = 2.0) -> "AbstractSprings":
        """The same springs as `OffsetSprings` when that layout holds them compactly
        (at most `max_fill` slots per spring: a regular net), else `self`. Needs concrete
        indices (call it outside jit)."""
        index = np.asarray(self.index)
        if index.shape[0] == 0:
            return self
        n = int(index.max()) + 1
        offsets = np.unique(np.abs(index[:, 1] - index[:, 0]))
        if offsets[0] == 0 or len(offsets) * n > max_fill * index.shape[0]:
            return self
        return OffsetSprings.from_pairs(index, self.rest, self.stiffness, self.damping, n)


class OffsetSprings(AbstractSprings):
    """Pair springs grouped by index offset: group g holds the springs (i, i + offsets[g]).

    On a regular net (a grid's rows, columns, diagonals and skip-one bend springs) a few
    offsets hold every spring, and each group's forces are shifted copies of the position
    array: no gathers or scatters, which dominate the pair layout's cost on a CPU. Slots
    without a spring have zero stiffness and damping. Build with `Springs.by_offset()`.
    Its forces have a hand-written reverse-mode derivative: `jax.grad` works through
    them, forward mode (`jax.jvp`, diffrax's `ForwardMode`) does not.

    Attributes:
        offsets: (G,) index offsets (static).
        rest, stiffness, damping: (G, N) per slot: m, N/m, N·s/m (slot (g, i) is the spring
            from particle i to i + offsets[g]).
        index: (E, 2) the springs as pairs (for the equilibrium solver's stiffness).
        slot: (E,) each pair's position in the flattened (G, N) arrays.
    """

    offsets: tuple[int, ...] = eqx.field(static=True)
    rest: Float[Array, "G N"]
    stiffness: Float[Array, "G N"]
    damping: Float[Array, "G N"]
    index: Int[Array, "E 2"]
    slot: Int[Array, " E"]

    @classmethod
    def from_pairs(cls, index, rest, stiffness, damping, n_particles: int) -> "OffsetSprings":
        index = np.asarray(index)
        lo, hi = index.min(1), index.max(1)
        offsets = np.unique(hi - lo)
        group = np.searchsorted(offsets, hi - lo)
        slot = group * n_particles + lo
        if len(np.unique(slot)) != len(slot):
            raise ValueError("two springs join the same pair of particles: merge them first")
        per_slot = lambda a, fill: jnp.full(len(offsets) * n_particles, fill, dtype=float).at[slot].set(
            jnp.broadcast_to(jnp.asarray(a, dtype=float), (len(slot),))).reshape(len(offsets), n_particles)
        return cls(offsets=tuple(int(d) for d in offsets), rest=per_slot(rest, 1.0), stiffness=per_slot(stiffness, 0.0),
                   damping=per_slot(damping, 0.0), index=to_device(index, dtype=jnp.int32),
                   slot=to_device(slot, dtype=jnp.int32))

    def pairs(self) -> Springs:
        """The same springs as a list of pairs."""
        take = lambda a: a.reshape(-1)[self.slot]
        lo, hi = jnp.min(self.index, 1), jnp.max(self.index, 1)
        return Springs(jnp.stack([lo, hi], 1), take(self.rest), take(self.stiffness), take(self.damping))

    def local_energy(self, x, fabric):
        raise NotImplementedError("OffsetSprings has no per-element form: use energy()")

    def energy(self, x, fabric=None):
        return _spring_energy(list(_shifted_rows(self.offsets, x.T)), self.stiffness, self.rest)

    def energies(self, x, fabric=None):
        return self.pairs().energies(x, fabric)

    def hessian(self, x, fabric):
        return self.pairs().hessian(x, fabric)

    def tangent_stiffness(self, x, fabric):
        return self.pairs().tangent_stiffness(x, fabric)

    def forces(self, x, v):
        return _offset_forces(self.offsets, x, v, self.stiffness, self.rest, self.damping)


def _shifted_rows(offsets, rows: Float[Array, "R N"]) -> Float[Array, "R G N"]:
    """D a for every row a: a[i + offset] − a[i] for every group (wrapping round; those
    slots are empty). Rows are components (of x, v, …), so every group is a contiguous
    shift of each row. All rows are shifted at once from one array extended by the largest
    offset, so that each group is a plain slice: a `jnp.roll` per group and component
    compiled to a slice and an unfused concatenation each (64² Warp scene: 3.3 → 2.4 ms
    per frame). The differences are taken inside the stack: XLA materialises the stack,
    and a "− a" left outside is fused into every consumer as a strided read of the (N, 3)
    state."""
    n = rows.shape[1]
    wrapped = jnp.concatenate([rows, rows[:, : max(offsets)]], axis=1)
    return jnp.stack([wrapped[:, d : d + n] - rows for d in offsets], 1)


def _shift_transpose(offsets, p: Float[Array, "G N"]) -> Float[Array, " N"]:
    """Dᵀ p: what the slots' values p add up to on their particles (−p on i, +p on i + offset)."""
    # row by row: jnp.sum(p, 0) is a separate reduction kernel, 3-4× slower than the adds
    return sum(jnp.roll(p[g], d) - p[g] for g, d in enumerate(offsets))


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _offset_forces(offsets, x, v, stiffness, rest, damping):
    """Spring forces on every particle (N, 3) of springs in the offset layout: −Dᵀ pulls.

    Its reverse-mode derivative is written out (`_spring_pulls_vjp`): the same shifts and
    element-wise arithmetic as the forward pass, 2.3× its cost (101 and 229 µs at 64²,
    24k springs); left to `jax.vjp`, the transposed shifts cost several times more. Forward mode
    (`jax.jvp`) is therefore not available through it."""
    shifted = _shifted_rows(offsets, jnp.concatenate([x.T, v.T]))
    pulls = _spring_pulls(list(shifted[:3]), list(shifted[3:]), stiffness, rest, damping)
    return jnp.stack([-_shift_transpose(offsets, p) for p in pulls], 1)


def _offset_forces_fwd(offsets, x, v, stiffness, rest, damping):
    return _offset_forces(offsets, x, v, stiffness, rest, damping), (x, v, stiffness, rest, damping)


def _offset_forces_bwd(offsets, residuals, f_bar):
    x, v, stiffness, rest, damping = residuals
    shifted = _shifted_rows(offsets, jnp.concatenate([x.T, v.T, -f_bar.T]))
    dx, dv, pull_bar = list(shifted[:3]), list(shifted[3:6]), list(shifted[6:])  # f = −Dᵀ p  ⇒  p̄ = −D f̄
    ddx, ddv, dk, drest, ddamp = _spring_pulls_vjp(dx, dv, stiffness, rest, damping, pull_bar)
    x_bar = jnp.stack([_shift_transpose(offsets, c) for c in ddx], 1)
    v_bar = jnp.stack([_shift_transpose(offsets, c) for c in ddv], 1)
    return x_bar, v_bar, dk, drest, ddamp


_offset_forces.defvjp(_offset_forces_fwd, _offset_forces_bwd)
