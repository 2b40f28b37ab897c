"""Colliders and the contact penalty.

A collider is a rigid solid described by its signed distance d(x) (m, negative inside).
Contact is a penalty energy ½ k A_i p_i² per particle, where p_i is the depth of particle i
inside the contact margin (its stiffness built up smoothly over the first `Contact.onset`
of that depth, so that Newton's method sees a smooth energy), k a pressure per unit
penetration (Pa/m = N/m³) and A_i the particle's rest area, so the penalty is the same at
any mesh resolution. Friction, where wanted, is `clothjax.Friction`.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


def _vec(x) -> Array:
    return jnp.asarray(x, dtype=float).reshape(3)


class Collider(eqx.Module):
    """A rigid collider with a signed distance function (m, negative inside)."""

    @abc.abstractmethod
    def signed_distance(self, x: Float[Array, "N 3"]) -> Float[Array, " N"]:
        """Signed distance of each point to the collider surface, m."""


class Plane(Collider):
    """The half-space below a plane through `point` with upward unit `normal` (default: ground z = 0)."""

    point: Float[Array, "3"]
    normal: Float[Array, "3"]

    def __init__(self, point: ArrayLike = (0.0, 0.0, 0.0), normal: ArrayLike = (0.0, 0.0, 1.0)):
        self.point = _vec(point)
        n = _vec(normal)
        self.normal = n / jnp.linalg.norm(n)

    def signed_distance(self, x):
        return (x - self.point) @ self.normal


class Sphere(Collider):
    """A sphere of `radius` (m) about `centre`."""

    centre: Float[Array, "3"]
    radius: Float[Array, ""]

    def __init__(self, centre: ArrayLike, radius: ArrayLike):
        self.centre, self.radius = _vec(centre), jnp.asarray(radius, dtype=float)

    def signed_distance(self, x):
        return jnp.linalg.norm(x - self.centre, axis=-1) - self.radius


class Capsule(Collider):
    """A capsule: the points within `radius` of the segment a–b (a limb, a hanger bar)."""

    a: Float[Array, "3"]
    b: Float[Array, "3"]
    radius: Float[Array, ""]

    def __init__(self, a: ArrayLike, b: ArrayLike, radius: ArrayLike):
        self.a, self.b, self.radius = _vec(a), _vec(b), jnp.asarray(radius, dtype=float)

    def signed_distance(self, x):
        ab = self.b - self.a
        t = jnp.clip(((x - self.a) @ ab) / jnp.dot(ab, ab), 0.0, 1.0)
        return jnp.linalg.norm(x - (self.a + t[:, None] * ab), axis=-1) - self.radius


class SupportDisc(Collider):
    """A vertical cylinder (a support disc on its pedestal) with a rounded rim.

    The top face is the plane z = `top`, the axis passes through `centre` (x, y), the radius
    is `radius`; the edge of the top face is rounded with radius `rim` so that cloth drapes
    over it smoothly; the solid extends `height` below the top.
    """

    centre: Float[Array, "2"]
    top: Float[Array, ""]
    radius: Float[Array, ""]
    rim: Float[Array, ""]
    height: Float[Array, ""]

    def __init__(self, radius: ArrayLike, *, centre: ArrayLike = (0.0, 0.0), top: ArrayLike = 0.0,
                 rim: ArrayLike = 1e-3, height: ArrayLike = 0.5):
        self.centre = jnp.asarray(centre, dtype=float).reshape(2)
        self.top, self.radius = jnp.asarray(top, dtype=float), jnp.asarray(radius, dtype=float)
        self.rim, self.height = jnp.asarray(rim, dtype=float), jnp.asarray(height, dtype=float)

    def signed_distance(self, x):
        # Rounded cylinder: a cylinder shrunk by `rim`, then inflated by `rim`.
        r = jnp.linalg.norm(x[:, :2] - self.centre, axis=-1)
        half = 0.5 * self.height
        z = x[:, 2] - (self.top - half)
        q = jnp.stack([r - (self.radius - self.rim), jnp.abs(z) - (half - self.rim)], -1)
        outside = jnp.linalg.norm(jnp.maximum(q, 0.0) + 1e-30, axis=-1)
        return jnp.minimum(jnp.max(q, axis=-1), 0.0) + outside - self.rim


@jax.jit
def compiled_distance(collider: "Collider", x: Float[Array, "M 3"]) -> Float[Array, " M"]:
    """`collider.signed_distance(x)` as one compiled program, m: run op by op, a distance
    compiles many small programs (a sampled body's ~50, 2.4 s)."""
    return collider.signed_distance(x)


def _cubic_bspline_weights(t: Float[Array, " M"]) -> Float[Array, "M 4"]:
    """Weights of the four coefficients around a point at fraction t of its cell (the
    uniform cubic B-spline: C², so the distance's Hessian, which Newton's steps and the
    implicit gradients use, has no jumps at cell faces)."""
    s = 1.0 - t
    t2, t3 = t * t, t * t * t
    return jnp.stack([s * s * s, 3 * t3 - 6 * t2 + 4, -3 * t3 + 3 * t2 + 3 * t + 1, t3], axis=-1) / 6.0


_PAD = 4
"""Samples `GridSDF` adds beyond each face of its grid (see its `__init__`)."""


class GridSDF(Collider):
    """A rigid solid given by its signed distance sampled on a regular grid (a body mesh).

    Between samples the distance is the interpolating tricubic B-spline (it passes through
    the samples and is C²: the contact force and its derivative have no jumps at cell
    faces; Catmull–Rom, used before 2026-12-25, is C¹ only, and a whole garment's implicit
    gradient in the density then disagreed with central differences by 18 % where the
    cloth lay at the contact margin); outside the grid it is the distance at the nearest
    grid point plus the distance to it. Build from a closed mesh with `GridSDF.from_mesh`,
    or from samples (on the host: the spline's coefficients are found once, by
    `scipy.ndimage.spline_filter`).

    Attributes:
        origin: (3,) position of coefficient (0, 0, 0), m: `_PAD` steps before the first
            sample in each axis.
        spacing: grid step, m.
        coefficients: (nx + 2 PAD, ny + 2 PAD, nz + 2 PAD) the B-spline's coefficients, m.
    """

    origin: Float[Array, "3"]
    spacing: Float[Array, ""]
    coefficients: Float[Array, "nx ny nz"]

    def __init__(self, origin: ArrayLike, spacing: ArrayLike, values: ArrayLike):
        """values: (nx, ny, nz) signed distances at the samples, m (negative inside)."""
        import numpy as np
        from scipy.ndimage import spline_filter

        # The spline continues past each face of the grid as its distance does, linearly
        # (odd reflection), for PAD samples: the coefficients near a face then hardly depend on
        # how the prefilter or the clamped gathers below end the grid (without, the
        # distance of a sphere's mesh was off by 1.4·10⁻⁴ m near the grid's faces).
        values = np.pad(np.asarray(values, dtype=np.float64), _PAD, mode="reflect", reflect_type="odd")
        self.origin = _vec(origin) - _PAD * jnp.asarray(spacing, dtype=float)
        self.spacing = jnp.asarray(spacing, dtype=float)
        self.coefficients = jnp.asarray(spline_filter(values, order=3, mode="mirror"))

    @classmethod
    def from_mesh(cls, mesh, spacing: float = 0.01, padding: float = 0.05) -> "GridSDF":
        """The signed distance of a closed (watertight) trimesh mesh, m, sampled every
        `spacing` m over its bounding box grown by `padding` m (exact within `padding` of
        the surface, see `clothjax.sdf`)."""
        import numpy as np

        from .sdf import signed_distance_grid

        vertices, faces = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)
        if not getattr(mesh, "is_watertight", True):
            raise ValueError("the collider mesh is not closed (watertight): its inside is undefined")
        if not (np.isfinite(spacing) and spacing > 0):
            raise ValueError(f"the SDF grid spacing must be a positive length, got {spacing}")
        origin, values = signed_distance_grid(vertices, faces, spacing, padding)
        return cls(origin, spacing, values)

    def signed_distance(self, x):
        shape = jnp.asarray(self.coefficients.shape)
        g = (x - self.origin) / self.spacing
        inside = jnp.clip(g, 0.0, (shape - 1).astype(g.dtype))
        r2 = jnp.sum(((g - inside) * self.spacing) ** 2, axis=-1)
        outside = jnp.where(r2 > 0, jnp.sqrt(jnp.where(r2 > 0, r2, 1.0)), 0.0)  # no NaN gradient at 0
        cell = jnp.clip(jnp.floor(inside), 0, shape - 2).astype(jnp.int32)
        t = inside - cell
        w = [_cubic_bspline_weights(t[:, k]) for k in range(3)]  # (M, 4) each
        offsets = jnp.arange(-1, 3)
        idx = [jnp.clip(cell[:, k, None] + offsets, 0, shape[k] - 1) for k in range(3)]  # (M, 4) each
        c = self.coefficients[idx[0][:, :, None, None], idx[1][:, None, :, None], idx[2][:, None, None, :]]
        return jnp.einsum("mi,mj,mk,mijk->m", w[0], w[1], w[2], c) + outside


ONSET = 3.0
"""Default `Contact.onset`, in contact margins: the penalty's stiffness builds up over the
first 1.5 mm of depth behind the default 0.5 mm margin, reaching k at 1 mm inside the
collider's surface. At the default k = 10⁶ N/m³, cloth resting under its own weight (~1.5 Pa)
sits 0.32 mm into the margin, 0.18 mm off the surface (0.58 mm with the softplus below);
pressed at 100 Pa, 0.32 mm inside it. Sewing stiffens the contact ten- or a hundred-fold
(`garment.SEAM_STIFFENING`): at 10⁷ N/m³ and 100 Pa, 0.02 mm off the surface.

Why a polynomial onset, and this wide: the penalty was smoothed by a softplus over a tenth
of the margin, whose exponential tail reached past the margin, ever stiffer inward (the
curvature grows e²-fold per 0.05 mm). Cloth resting on a body sat in that tail, and a
Newton step that overshot into it came back 0.025 mm a step: the 1 cm dress's fine solve
took 207 Newton steps, most of them short, its largest forces on particles 0.6–0.7 mm
from the skin (2026-12-25). With this onset, 86 steps (its seams closed after one
tightening, not two) and the coarse garment's 310 against 357; with the solver's damping
after a cut-short capped step too, 98 and 266 (85 s against 127 s; the skirt and shirt
about as before: 60 + 238 steps against 67 + 177, 106 + 265 against 109 + 254). The onset
is exactly zero beyond the margin: a particle that does not touch feels nothing."""


def _onset(s: Float[Array, " N"], width: Float[Array, ""]) -> Float[Array, " N"]:
    """Penetration p(s), m, of a particle s m inside the margin: 0 for s ≤ 0, w (r³ − r⁴/2) on
    r = s/w ∈ [0, 1] (p'' = 6 r (1 − r) / w: the stiffness builds up C²-smoothly), s − w/2
    beyond (the full penalty)."""
    r = jnp.maximum(s / width, 0.0)
    inner = jnp.minimum(r, 1.0)
    return width * jnp.where(r < 1.0, inner**3 - 0.5 * inner**4, r - 0.5)


class Contact(eqx.Module):
    """Penalty contact of all particles with a set of colliders.

    Attributes:
        colliders: the rigid solids.
        stiffness: penalty pressure per unit penetration, N/m³ (default 1e6: a 0.2 kg/m²
            fabric resting on a collider sinks 0.3 mm into the margin, see `ONSET`).
        margin: contact offset (half the cloth thickness), m.
        onset: depth behind the margin over which the penalty's stiffness builds up from
            zero, m (default `ONSET` × margin).
    """

    colliders: tuple[Collider, ...]
    stiffness: Float[Array, ""]
    margin: Float[Array, ""]
    onset: Float[Array, ""]

    def __init__(self, colliders, stiffness: ArrayLike = 1e6, margin: ArrayLike = 5e-4,
                 onset: ArrayLike | None = None):
        self.colliders = tuple(colliders)
        self.stiffness = jnp.asarray(stiffness, dtype=float)
        self.margin = jnp.asarray(margin, dtype=float)
        self.onset = ONSET * self.margin if onset is None else jnp.asarray(onset, dtype=float)

    def penetration(self, x: Float[Array, "N 3"]) -> Float[Array, " N"]:
        """Depth of each particle inside the contact margin of any collider, m (≥ 0; its
        stiffness's smooth onset, `ONSET`, included)."""
        depth = jnp.zeros(x.shape[0], dtype=x.dtype)
        for c in self.colliders:
            depth = depth + _onset(self.margin - c.signed_distance(x), self.onset)
        return depth

    def energy(self, x: Float[Array, "N 3"], area: Float[Array, " N"]) -> Float[Array, ""]:
        """Penalty energy, J, for particles of rest area `area` (m²)."""
        return 0.5 * self.stiffness * jnp.sum(area * self.penetration(x) ** 2)

    def hessian(self, x: Float[Array, "N 3"], area: Float[Array, " N"]) -> Float[Array, "N 3 3"]:
        """Per-particle 3×3 blocks of the penalty energy's exact Hessian, N/m: the energy is a
        sum over particles, so its Hessian is block diagonal, and a Hessian–vector product
        from these blocks evaluates no distance (the mannequin's formula made up about half
        the cost of each of the solver's products on the 1 cm skirt)."""
        def one(xi, ai):
            return jax.hessian(lambda y: 0.5 * self.stiffness * ai * self.penetration(y[None])[0] ** 2)(xi)

        return jax.vmap(one)(x, area)

    def tangent_stiffness(self, x: Float[Array, "N 3"], area: Float[Array, " N"]) -> Float[Array, "N 3 3"]:
        """Per-particle 3×3 tangent stiffness of the penalty (Gauss–Newton: k A ∇p ∇pᵀ), N/m."""
        def one(xi, ai):
            g = jax.grad(lambda y: self.penetration(y[None])[0])(xi)
            return self.stiffness * ai * jnp.outer(g, g)

        return jax.vmap(one)(x, area)
