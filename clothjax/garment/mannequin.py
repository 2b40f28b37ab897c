"""A built-in parametric mannequin: a smooth, closed body from a few measurements.

Nothing to download: the body is a signed-distance function (z up, m, standing on z = 0,
facing −y, its left side at +x, as GarmentCode's bodies are once turned z up), built from
measurements with GarmentCode's names where they exist:

- the torso is lofted through elliptical cross-sections at the crotch, hips, waist, bust,
  armpits and neck, whose perimeters are the measured girths (Ramanujan's perimeter) and
  whose widths-to-depths are typical of adult bodies;
- legs, arms (in an A-pose at `arm_pose_angle` below the horizontal), neck and head are
  tapered capsules and an ellipsoid, blended into the torso with a smooth minimum, so the
  surface is smooth (a cloth slides over the joins). The thighs have the measured thigh
  girth (GarmentCode's `leg_circ`) and stand apart: they meet only at the crotch, so a
  trouser leg can pass between them.

The distance is exact in sign and its zero set is the skin; near the skin (where contact
acts) it is the first-order distance of each part, accurate to a few per cent of the
depth, which is all a penalty contact needs.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..contact import Collider, GridSDF, compiled_distance

# Landmark heights as fractions of the body height (adult averages, after the proportions
# of GarmentCode's mean body: waist at 108.8 cm of 172 cm).
_LEVELS = {"crotch": 0.47, "hips": 0.52, "waist": 0.632, "bust": 0.72, "armpit": 0.76, "neck": 0.835}
# Width (x) over depth (y) of the torso's cross-sections.
_ASPECT = {"crotch": 1.45, "hips": 1.4, "waist": 1.35, "bust": 1.3, "armpit": 1.45, "neck": 1.1}


def _ellipse_axes(girth: float, aspect: float) -> tuple[float, float]:
    """Semi-axes (a, b) with a/b = aspect and Ramanujan perimeter = girth."""
    unit = math.pi * (3 * (aspect + 1) - math.sqrt((3 * aspect + 1) * (aspect + 3)))  # perimeter at b = 1
    b = girth / unit
    return aspect * b, b


def _smooth_min(a, b, k):
    h = jnp.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1 - h)


def _capsule(x, p, q, r0, r1):
    """Distance to a capsule from p (radius r0) to q (radius r1), first order."""
    pq = q - p
    t = jnp.clip(((x - p) @ pq) / jnp.dot(pq, pq), 0.0, 1.0)
    axis = p + t[:, None] * pq
    return jnp.linalg.norm(x - axis + 1e-30, axis=-1) - (r0 + t * (r1 - r0))


@jax.jit
def _torso_and_legs(body: "Mannequin", x):
    return body._torso_and_legs(x)


class Mannequin(Collider):
    """A parametric standing body (see the module's docstring). Build with `Mannequin.make`.

    Attributes:
        levels: (L,) heights of the torso's cross-sections, m.
        axes: (L, 2) their semi-axes (width, depth), m.
        centre_y: (L,) their centres' y (the torso leans: the bust forward), m.
        parts: (P, 8) tapered capsules: start (3), end (3), start radius, end radius, m.
        head: (6,) head ellipsoid: centre (3), semi-axes (3), m.
        blend: smoothing width of the joins, m.
        height: standing height, m.
    """

    levels: Float[Array, " L"]
    axes: Float[Array, "L 2"]
    centre_y: Float[Array, " L"]
    parts: Float[Array, "P 8"]
    head: Float[Array, "6"]
    blend: Float[Array, ""]
    height: Float[Array, ""]

    @classmethod
    def make(cls, height: float = 1.72, bust: float = 0.92, waist: float = 0.76, hips: float = 0.99,
             thigh: float | None = None, arm_pose_angle: float = 45.0, blend: float = 0.02) -> "Mannequin":
        """A body of `height` (m) with bust, waist, hip and thigh girths (m; the thigh's 2 cm
        below the crotch, default 0.57 of the hips), arms `arm_pose_angle` degrees below the horizontal.
        Defaults: an average adult, close to GarmentCode's mean body (172 cm, waist line at
        108.8 cm)."""
        thigh = 0.57 * hips if thigh is None else thigh
        values = {"height": height, "bust": bust, "waist": waist, "hips": hips, "thigh": thigh}
        for name, v in values.items():
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"the mannequin's {name} must be a positive length in metres, got {v}")
        if not 1.0 <= height <= 2.3:
            raise ValueError(f"the mannequin's height must be 1.0–2.3 m, got {height}")
        for name in ("bust", "waist", "hips"):
            if not 0.25 * height <= values[name] <= 1.0 * height:
                raise ValueError(f"the mannequin's {name} girth {values[name]} m is implausible for a "
                                 f"{height} m body (girths are in metres)")
        if not 0.35 * hips <= thigh <= 0.75 * hips:
            raise ValueError(f"the mannequin's thigh girth {thigh} m is implausible for {hips} m hips "
                             f"(0.35–0.75 of the hips; girths are in metres)")
        if not 0.0 <= arm_pose_angle <= 90.0:
            raise ValueError(f"arm_pose_angle must be 0–90 degrees, got {arm_pose_angle}")
        girth = {"crotch": 0.93 * hips, "hips": hips, "waist": waist, "bust": bust,
                 "armpit": 0.95 * bust, "neck": 0.21 * height}
        names = list(_LEVELS)
        levels = np.array([_LEVELS[n] * height for n in names])
        axes = np.array([_ellipse_axes(girth[n], _ASPECT[n]) for n in names])
        centre_y = np.array([0.0, 0.01, 0.0, -0.012, 0.0, 0.01]) * height / 1.72  # front is −y
        crotch, armpit = levels[0], levels[4]
        hip_a = axes[1, 0]
        ankle, top, foot = 0.035 * height / 1.72, crotch + 0.02, 0.06
        # the legs taper linearly; the thigh girth is theirs 2 cm below the crotch
        t = 0.04 / (top - foot)
        thigh_r = (thigh / (2 * math.pi) - t * ankle) / (1 - t)
        # At least a quarter of the blend from the midline (the smooth minimum of two equal
        # distances lies k/4 below them), so the blend fills only the crotch, not the gap
        # between the thighs below it.
        leg_x = max(0.5 * hip_a, thigh_r + 0.25 * blend)
        legs = [((s * leg_x, 0.0, top), (s * leg_x, 0.0, foot), thigh_r, ankle) for s in (-1, 1)]
        shoulder_x = axes[4, 0] * 1.05
        arm = 0.33 * height
        angle = math.radians(arm_pose_angle)
        # The arms' roots 3 cm above the armpits: their tops then lie below GarmentCode's
        # shoulder seams (placed at 1.39–1.42 m on its 172 cm mean body). 5 cm put a bump
        # at 1.41 m under them, and its jumpsuit's shoulder seams slid off, under the arms.
        root = armpit + 0.03 * height / 1.72
        arms = [((s * (shoulder_x - 0.03), 0.0, root),
                 (s * (shoulder_x + arm * math.cos(angle)), 0.0, root - arm * math.sin(angle)),
                 0.055 * height / 1.72, 0.03 * height / 1.72) for s in (-1, 1)]
        neck = [((0.0, 0.0, levels[5] - 0.02), (0.0, 0.0, levels[5] + 0.07 * height / 1.72),
                 axes[5, 0], axes[5, 0] * 0.95)]
        parts = np.array([[*p, *q, r0, r1] for p, q, r0, r1 in legs + arms + neck])
        head = np.array([0.0, -0.005, 0.905 * height, 0.075 * height / 1.72, 0.09 * height / 1.72,
                         0.115 * height / 1.72])
        return cls(jnp.asarray(levels), jnp.asarray(axes), jnp.asarray(centre_y), jnp.asarray(parts),
                   jnp.asarray(head), jnp.asarray(blend, dtype=float), jnp.asarray(height, dtype=float))

    def _torso(self, x):
        z = jnp.clip(x[:, 2], self.levels[0], self.levels[-1])
        # piecewise-cubic (smoothstep) interpolation between the cross-sections
        k = jnp.clip(jnp.searchsorted(self.levels, z) - 1, 0, self.levels.shape[0] - 2)
        z0, z1 = self.levels[k], self.levels[k + 1]
        s = (z - z0) / (z1 - z0)
        s = s * s * (3 - 2 * s)
        a = self.axes[k, 0] + s * (self.axes[k + 1, 0] - self.axes[k, 0])
        b = self.axes[k, 1] + s * (self.axes[k + 1, 1] - self.axes[k, 1])
        cy = self.centre_y[k] + s * (self.centre_y[k + 1] - self.centre_y[k])
        u, v = x[:, 0] / a, (x[:, 1] - cy) / b
        q = jnp.sqrt(u * u + v * v + 1e-30)
        grad = jnp.sqrt((u / a) ** 2 + (v / b) ** 2 + 1e-30) / q  # |∇q| in the section
        side = (q - 1.0) / grad
        # closed above the neck and below the crotch by flat caps (hidden by the blends)
        cap = jnp.maximum(self.levels[0] - x[:, 2], x[:, 2] - self.levels[-1])
        return jnp.maximum(side, cap)

    def _torso_and_legs(self, x):
        d = self._torso(x)
        for i in range(2):  # the first two parts are the legs
            p = self.parts[i]
            d = _smooth_min(d, _capsule(x, p[:3], p[3:6], p[6], p[7]), self.blend)
        return d

    def signed_distance(self, x):
        """(M,) signed distance of points (M, 3) to the skin, m (negative inside)."""
        d = self._torso_and_legs(x)
        for i in range(2, self.parts.shape[0]):
            p = self.parts[i]
            d = _smooth_min(d, _capsule(x, p[:3], p[3:6], p[6], p[7]), self.blend)
        c, r = self.head[:3], self.head[3:]
        y = (x - c) / r
        q = jnp.sqrt(jnp.sum(y * y, axis=-1) + 1e-30)
        head = (q - 1.0) * q / jnp.sqrt(jnp.sum((y / r) ** 2, axis=-1) + 1e-30)
        return _smooth_min(d, head, self.blend)

    def sampled(self, spacing: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
        """The distance sampled every `spacing` m over the body's box (grown by three
        samples and the blend): (origin (3,) m, values (nx, ny, nz) m)."""
        if not (np.isfinite(spacing) and 0 < spacing <= 0.05):
            raise ValueError(f"the mannequin's sampling spacing must be 0–0.05 m, got {spacing}")
        parts, head = np.asarray(self.parts), np.asarray(self.head)
        ends = np.concatenate([parts[:, :3] - parts[:, 6:7], parts[:, 3:6] + parts[:, 6:7],
                               parts[:, :3] + parts[:, 6:7], parts[:, 3:6] - parts[:, 6:7],
                               head[None, :3] + head[None, 3:], head[None, :3] - head[None, 3:]])
        width = float(np.max(np.asarray(self.axes)))
        lo = np.minimum(ends.min(0), [-width, -width, 0.0]) - 3 * spacing - float(self.blend)
        hi = np.maximum(ends.max(0), [width, width, 0.0]) + 3 * spacing + float(self.blend)
        n = np.ceil((hi - lo) / spacing).astype(int) + 1
        grid = np.stack(np.meshgrid(*[lo[d] + spacing * np.arange(n[d]) for d in range(3)], indexing="ij"), -1)
        flat = grid.reshape(-1, 3)
        chunk = 1 << 18  # one compiled shape for every chunk: the last one padded
        padded = np.concatenate([flat, np.repeat(flat[-1:], -len(flat) % chunk, 0)])
        values = np.concatenate([np.asarray(compiled_distance(self, jnp.asarray(padded[k:k + chunk])))
                                 for k in range(0, len(padded), chunk)])[:len(flat)]
        return lo, values.reshape(n)

    def to_grid(self, spacing: float = 0.01) -> GridSDF:
        """The body as a `GridSDF`: its distance sampled every `spacing` m, interpolated by
        a tricubic B-spline. Within 0.18 mm of the analytic distance near the skin (99th
        percentile at 1 cm; largest 1.5 mm, at the creases where the torso's caps meet the
        legs and neck), and quicker to compile and evaluate (2026-12-25, runs alternated):
        the contact's Hessian–vector product on 7,000 particles compiles in 0.7–0.9 s
        against 2.2 s and runs in 1.4–2.2 ms against 2.4–2.6 ms; the 2 cm skirt's whole
        solver compiles in 5.7–7.6 s against 8.9–12.1 s. `sew` uses it only for the coarse
        mesh it sews first (`sew.COARSE_BODY_SPACING`); the garment settles against the
        formula (see `body_and_mesh`)."""
        origin, values = self.sampled(spacing)
        return GridSDF(origin, spacing, values)

    def to_trimesh(self, spacing: float = 0.01):
        """The skin as a closed triangle mesh (`trimesh.Trimesh`, m, z up): the zero set of
        the distance sampled every `spacing` m (marching tetrahedra, `sdf.isosurface`)."""
        import trimesh

        from ..sdf import isosurface

        origin, values = self.sampled(spacing)
        vertices, faces = isosurface(values, origin, spacing)
        return trimesh.Trimesh(vertices, faces)

    def girth(self, z: float, samples: int = 720) -> float:
        """The torso's horizontal girth at height z (m): the perimeter of its section,
        measured on the distance field (to check the measurements; legs included below the
        hips, arms left out)."""
        angles = np.linspace(0, 2 * np.pi, samples, endpoint=False)
        directions = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], 1)
        lo, hi = np.zeros(samples), np.full(samples, 0.5)
        for _ in range(50):  # bisection from outside in, along rays from the axis
            mid = 0.5 * (lo + hi)
            pts = directions * mid[:, None] + np.array([0.0, 0.0, z])
            inside = np.asarray(_torso_and_legs(self, jnp.asarray(pts))) < 0
            lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
        ring = directions * (0.5 * (lo + hi))[:, None]
        return float(np.sum(np.linalg.norm(np.roll(ring, -1, 0) - ring, axis=1)))
