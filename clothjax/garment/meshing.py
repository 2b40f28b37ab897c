"""A sewing pattern's panels as one cloth, with matching particles along the stitches.

Each stitched stretch is sampled with the same number of points as its partner, evenly in
arc length, so that the seam's particles pair one to one; the rest of every outline is
split at most `spacing` apart; then each panel is triangulated (`mesh.triangulate`) with
its outline kept. The panels become one `Cloth` (each in its own material coordinates; the
panels are not connected), placed in the world by their placements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..mesh import Cloth, triangulate
from .pattern import SEAM_EASE, Pattern, PatternError, SeamSide


@dataclass(frozen=True, eq=False)
class GarmentMesh:
    """The particles of a meshed pattern.

    Attributes:
        cloth: every panel's triangles in one `Cloth` (material coordinates per panel, m;
            each triangle carries its panel's grain).
        positions: (N, 3) the flat panels in their placements, m (the start of sewing).
        panel: (N,) index of each particle's panel in `panel_names`.
        panel_names: the panels, in the pattern's order.
        seams: (S, 2) particle pairs sewn together (each stitch's points, matched).
        seam_length: (S,) the length of seam each pair stands for, m.
        stitch: (S,) the index of each pair's stitch in the pattern.
    """

    cloth: Cloth
    positions: np.ndarray
    panel: np.ndarray
    panel_names: tuple[str, ...]
    seams: np.ndarray
    seam_length: np.ndarray
    stitch: np.ndarray

    @property
    def n_particles(self) -> int:
        """N, the number of particles of all panels."""
        return self.cloth.n_particles

    def seam_gaps(self, positions: np.ndarray) -> np.ndarray:
        """(S,) distance between the two particles of each seam pair, m."""
        x = np.asarray(positions)
        return np.linalg.norm(x[self.seams[:, 1]] - x[self.seams[:, 0]], axis=1)


def _segments(length: float, spacing: float) -> int:
    return max(1, int(math.ceil(length / spacing - 1e-9)))


def mesh_pattern(pattern: Pattern, spacing: float = 0.01, *, min_angle: float = 30.0,
                 length_tolerance: float = SEAM_EASE) -> GarmentMesh:
    """Mesh every panel of the pattern with particles about `spacing` (m) apart, matched
    one to one along every stitch; triangles have no angle below `min_angle` (degrees).

    Raises `PatternError` if the pattern does not validate (`Pattern.validate` with
    `length_tolerance`) or the spacing is not a positive length."""
    pattern.validate(length_tolerance)
    if not (np.isfinite(spacing) and spacing > 0):
        raise PatternError(f"spacing must be a positive length in metres, got {spacing}")
    # For each (panel, edge): the breaks of its stitched stretches and their point counts.
    cuts: dict[tuple[str, int], list[tuple[float, float, int]]] = {}
    for k, st in enumerate(pattern.stitches):
        n = _segments(max(pattern.side_length(st.a), pattern.side_length(st.b)), spacing)
        for side in (st.a, st.b):
            cuts.setdefault((side.panel, side.edge), []).append((min(side.start, side.end),
                                                                  max(side.start, side.end), n))

    names = tuple(pattern.panels)
    uv, faces, grains, panel_of, positions = [], [], [], [], []
    where: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}  # edge → (fractions, particle ids)
    offset = 0
    for p_index, name in enumerate(names):
        panel = pattern.panels[name]
        outline, owners = [], []
        for e_index, edge in enumerate(panel.edges):
            stretches = sorted(cuts.get((name, e_index), []))
            fractions, at = [], 0.0
            for lo, hi, n in stretches:
                if lo > at + 1e-12:  # an unstitched stretch before this one
                    m = _segments((lo - at) * edge.length, spacing)
                    fractions.append(at + (lo - at) * np.arange(m) / m)
                fractions.append(lo + (hi - lo) * np.arange(n) / n)
                at = hi
            if at < 1.0 - 1e-12:
                m = _segments((1.0 - at) * edge.length, spacing)
                fractions.append(at + (1.0 - at) * np.arange(m) / m)
            f = np.concatenate(fractions)
            outline.append(edge.at_lengths(f))
            owners.append((e_index, f))
        ring = np.concatenate(outline)
        cloth = triangulate(ring, spacing, grain=panel.grain, min_angle=min_angle, keep_outline=True)
        start = 0
        for e_index, f in owners:
            ids = offset + start + np.arange(len(f))
            end_id = offset + (start + len(f)) % len(ring)  # the next edge's first point
            where[(name, e_index)] = (np.append(f, 1.0), np.append(ids, end_id))
            start += len(f)
        uv.append(cloth.uv)
        faces.append(cloth.faces + offset)
        grains.append(np.full(len(cloth.faces), panel.grain))
        panel_of.append(np.full(cloth.n_particles, p_index))
        positions.append(panel.place(cloth.uv))
        offset += cloth.n_particles

    def side_ids(side: SeamSide) -> np.ndarray:
        f, ids = where[(side.panel, side.edge)]
        lo, hi = sorted((side.start, side.end))
        keep = (f >= lo - 1e-12) & (f <= hi + 1e-12)
        run = ids[keep]
        return run if side.start <= side.end else run[::-1]

    seams, lengths, owner = [], [], []
    for k, st in enumerate(pattern.stitches):
        a, b = side_ids(st.a), side_ids(st.b)
        if st.reverse:
            b = b[::-1]
        if len(a) != len(b):  # cannot happen: both sides were sampled alike
            raise PatternError(f"stitch {k}: its sides were sampled unequally ({len(a)} and {len(b)} points)")
        n = len(a) - 1
        share = 0.5 * (pattern.side_length(st.a) + pattern.side_length(st.b)) / n
        w = np.full(n + 1, share)
        w[[0, -1]] *= 0.5
        keep = a != b  # a dart's tip is one particle
        seams.append(np.stack([a, b], 1)[keep])
        lengths.append(w[keep])
        owner.append(np.full(int(keep.sum()), k))
    cat = lambda parts, shape, dtype: np.concatenate(parts) if parts else np.zeros(shape, dtype)
    return GarmentMesh(
        cloth=Cloth(np.concatenate(uv), np.concatenate(faces), np.concatenate(grains)),
        positions=np.concatenate(positions),
        panel=np.concatenate(panel_of),
        panel_names=names,
        seams=cat(seams, (0, 2), np.int64).astype(np.int64),
        seam_length=cat(lengths, (0,), float),
        stitch=cat(owner, (0,), np.int64),
    )
