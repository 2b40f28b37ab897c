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

from ..creases import Creases
from ..mesh import Cloth, congruent_mesh, segment_count, triangulate
from scipy.spatial.transform import Rotation

from .pattern import SEAM_EASE, Pattern, PatternError, SeamSide, _cross, polygon_area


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
        stitch: (S,) the index of each pair's stitch in the pattern (−1: a pair joining a
            fold's two sides, or a tack).
        creases: the folds' crease hinges and the seams' bending hinges (`clothjax.Creases`;
            a seam's rest flat), or None.
    """

    cloth: Cloth
    positions: np.ndarray
    panel: np.ndarray
    panel_names: tuple[str, ...]
    seams: np.ndarray
    seam_length: np.ndarray
    stitch: np.ndarray
    creases: Creases | None = None

    @property
    def n_particles(self) -> int:
        """N, the number of particles of all panels."""
        return self.cloth.n_particles

    def seam_gaps(self, positions: np.ndarray) -> np.ndarray:
        """(S,) distance between the two particles of each seam pair, m."""
        x = np.asarray(positions)
        return np.linalg.norm(x[self.seams[:, 1]] - x[self.seams[:, 0]], axis=1)


def pieces(mesh: GarmentMesh) -> np.ndarray:
    """(N,) the piece of cloth each particle belongs to: the connected parts of the mesh's
    triangles (a panel, or one layer of a pleated panel between its fold lines)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(mesh.cloth.faces)
    rows, cols = f[:, [0, 1, 2]].ravel(), f[:, [1, 2, 0]].ravel()
    n = mesh.n_particles
    return connected_components(coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)), directed=False)[1]


def transfer(coarse: GarmentMesh, positions: np.ndarray, fine: GarmentMesh) -> np.ndarray:
    """(N_fine, 3) positions of `fine` interpolated from `positions` (N_coarse, 3) of
    `coarse`, another meshing of the same pattern: each fine particle takes the place of
    its material point (u, v) in the coarse triangle of the same piece of cloth that holds
    it (or the nearest), so a garment sewn on a coarse mesh starts the fine solve sewn.

    Pieces, not panels, because a pleated panel's layers share their material
    coordinates along each fold line: a point there belongs to the layer it was meshed in."""
    from ..mesh import barycentric

    positions = np.asarray(positions, float)
    uv_c, uv_f = np.asarray(coarse.cloth.uv), np.asarray(fine.cloth.uv)
    faces_c, faces_f = np.asarray(coarse.cloth.faces), np.asarray(fine.cloth.faces)
    piece_c, piece_f = pieces(coarse), pieces(fine)
    face_piece_c, face_piece_f = piece_c[faces_c[:, 0]], piece_f[faces_f[:, 0]]
    out = np.empty((fine.n_particles, 3))
    for q in np.unique(piece_f):
        members = np.flatnonzero(piece_f == q)
        panel = fine.panel[members[0]]
        centroids = uv_f[faces_f[face_piece_f == q]].mean(1)
        best, inside = None, -1
        for r in np.unique(piece_c[coarse.panel == panel]):
            _, w = barycentric(uv_c, faces_c[face_piece_c == r], centroids)
            count = int((w.min(1) > -1e-6).sum())
            if count > inside:
                best, inside = r, count
        if best is None:
            raise PatternError(f"panel {fine.panel_names[panel]!r} has no piece in the coarse mesh to start from")
        index, w = barycentric(uv_c, faces_c[face_piece_c == best], uv_f[members])
        out[members] = np.einsum("mk,mkc->mc", w, positions[index])
    return out


PREFOLD_OPENING = math.radians(15.0)
"""How far short of flat a pressed fold is placed, rad: the folded layers start apart (a
15° wedge) and the creases close them as the garment settles."""

TACK_LENGTH = 0.01
"""The length of seam a tack stands for, m (a bar tack): its pull is the seam stiffness
times this, whatever the mesh."""


def _uniform(lo: float, hi: float, length: float, spacing: float, inside=(), even: bool = False) -> np.ndarray:
    """Fractions from lo (included) to hi (excluded), at most `spacing` apart over an edge of
    `length` m, with every fraction of `inside` (strictly between lo and hi) among them;
    with `even`, each stretch between those split into an even number of parts where it
    needs more than one."""
    breaks = [lo]
    for f in sorted(f for f in inside if lo + 1e-9 < f < hi - 1e-9):
        if f > breaks[-1] + 1e-9:  # a fold's end and a tack may share a point
            breaks.append(f)
    breaks.append(hi)
    parts = []
    for a, b in zip(breaks[:-1], breaks[1:]):
        m = segment_count((b - a) * length, spacing)
        # even, so that a stretch's middle is a point: where a symmetric panel's outline
        # crosses its axis there, the panel is meshed symmetrically (`triangulate`'s mirror)
        m += m % 2 if even and m > 1 else 0
        parts.append(a + (b - a) * np.arange(m) / m)
    return np.concatenate(parts)


def mesh_pattern(pattern: Pattern, spacing: float = 0.01, *, min_angle: float = 30.0,
                 length_tolerance: float = SEAM_EASE, seam_bending: bool = False,
                 symmetric: bool = False) -> GarmentMesh:
    """Mesh every panel of the pattern with particles about `spacing` (m) apart, matched
    one to one along every stitch; triangles have no angle below `min_angle` (degrees).

    A panel with folds (pleats) is cut along them into pieces meshed on their own, whose
    particles along each fold are matched and joined like a seam's (`seams`, stitch −1),
    with a crease hinge per fold segment (`creases`); the pieces are placed folded about
    their folds (all but `PREFOLD_OPENING` of the pressed angle). Tacks join two outline
    particles (stitch −1). With `seam_bending`, every stitch gets a hinge per segment that
    bends like the cloth across it (`_seam_hinges`): without, a seam is a free hinge, along
    which a sewn garment folds at no cost (sleeves folded back through the bodice at the
    armholes; a two-panel cantilever kinked by 54° at its seam). With `symmetric`, a piece
    whose outline is mirror-symmetric is meshed symmetrically (`triangulate`'s `mirror`), a
    piece congruent to one meshed before is meshed alike (`congruent_mesh`: a left and a
    right sleeve), and each stretch of an edge has an even number of segments (so that an
    axis crossing it meets a point): a symmetric pattern then has a symmetric mesh, which
    Triangle alone does not give.

    Raises `PatternError` if the pattern does not validate (`Pattern.validate` with
    `length_tolerance`) or the spacing is not a positive length."""
    pattern.validate(length_tolerance)
    if not (np.isfinite(spacing) and spacing > 0):
        raise PatternError(f"spacing must be a positive length in metres, got {spacing}")
    names = tuple(pattern.panels)
    # Points the outline must have particles at: fold ends and tacks, as (edge, fraction).
    forced: dict[tuple[str, int], list[float]] = {}
    located: dict[tuple[str, int], tuple[int, float]] = {}  # (panel, point id) → (edge, fraction)
    for name in names:
        panel = pattern.panels[name]
        points = [p for fold in panel.folds for p in (fold.start, fold.end)] + [p for t in panel.tacks for p in t]
        for k, point in enumerate(points):
            e, f, _ = panel.locate(point)
            if f > 1.0 - 1e-9:  # an edge's end is the next edge's start
                e, f = (e + 1) % len(panel.edges), 0.0
            located[(name, k)] = (e, max(f, 0.0))
            forced.setdefault((name, e), []).append(max(f, 0.0))

    # For each (panel, edge): its stitched stretches (lo, hi, sampled fractions in [lo, hi)).
    # Both sides of a stitch are sampled at the same fractions of the stitch, including
    # every forced point of either side, so their particles still pair one to one.
    cuts: dict[tuple[str, int], list[tuple[float, float, np.ndarray]]] = {}
    for k, st in enumerate(pattern.stitches):
        length = max(pattern.side_length(st.a), pattern.side_length(st.b))
        flip = lambda side: side is st.b and st.reverse  # b's start meets a's end
        inside = []
        for side in (st.a, st.b):
            for f in forced.get((side.panel, side.edge), []):
                r = (f - side.start) / (side.end - side.start)
                if 1e-9 < r < 1 - 1e-9:
                    inside.append(1 - r if flip(side) else r)
        s_points = np.append(_uniform(0.0, 1.0, length, spacing, inside, symmetric), 1.0)
        for side in (st.a, st.b):
            t = 1.0 - s_points if flip(side) else s_points
            f = np.sort(side.start + t * (side.end - side.start))
            cuts.setdefault((side.panel, side.edge), []).append((f[0], f[-1], f[:-1]))

    uv, faces, grains, panel_of, positions = [], [], [], [], []
    where: dict[tuple[str, int], tuple[np.ndarray, np.ndarray]] = {}  # edge → (fractions, particle ids)
    seams, lengths, owner = [], [], []
    hinges, hinge_angle, hinge_length, hinge_direction, hinge_grain, hinge_width = [], [], [], [], [], []
    offset = 0
    meshed: list[tuple[np.ndarray, Cloth]] = []  # (outline, its mesh) of each piece triangulated
    for p_index, name in enumerate(names):
        panel = pattern.panels[name]
        outline, owners = [], []
        for e_index, edge in enumerate(panel.edges):
            extra = forced.get((name, e_index), [])
            fractions, at = [], 0.0
            for lo, hi, f in sorted(cuts.get((name, e_index), []), key=lambda c: c[0]):
                if lo > at + 1e-12:  # an unstitched stretch before this one
                    fractions.append(_uniform(at, lo, edge.length, spacing, extra, symmetric))
                fractions.append(f)
                at = hi
            if at < 1.0 - 1e-12:
                fractions.append(_uniform(at, 1.0, edge.length, spacing, extra, symmetric))
            f = np.concatenate(fractions)
            outline.append(edge.at_lengths(f))
            owners.append((e_index, f))
        ring = np.concatenate(outline)
        first = np.cumsum([0] + [len(f) for _, f in owners])

        def ring_index(e: int, frac: float) -> int:
            f = owners[e][1]
            i = int(np.argmin(np.abs(f - frac)))
            assert abs(f[i] - frac) < 1e-9, "a forced point was not sampled"
            return int(first[e] + i)

        ends = [tuple(ring_index(*located[(name, 2 * k + end)]) for end in (0, 1)) for k in range(len(panel.folds))]
        pieces, key_uv, fold_keys = _cut_along_folds(ring, ends, spacing)

        # Mesh each piece; place it through the folds between it and the panel's middle piece.
        ids = []
        # the two pieces on either side of each fold (a fold's start is on those two only)
        fold_sides = [[p for p, piece in enumerate(pieces) if keys[0] in piece] for keys in fold_keys]
        for piece, (rotation, shift) in zip(pieces, _fold_placements(panel, pieces, fold_keys, fold_sides, key_uv)):
            loop = np.array([key_uv[k] for k in piece])
            # A piece narrower than two spacings (a pleat's strip between its folds) gets
            # points inside it: a bending stencil needs three rows of points across.
            width = 2 * abs(polygon_area(loop)) / np.sum(np.linalg.norm(loop - np.roll(loop, -1, 0), axis=1))
            cloth = next((c for c in (congruent_mesh(old, len(shape), loop, grain=panel.grain)
                                      for shape, old in meshed) if c is not None), None) if symmetric else None
            if cloth is None:
                cloth = triangulate(loop, min(spacing, width / 2), grain=panel.grain, min_angle=min_angle,
                                    keep_outline=True, mirror=symmetric)
                if symmetric:
                    meshed.append((loop, cloth))
            ids.append({key: offset + i for i, key in enumerate(piece)})
            local = np.concatenate([cloth.uv, np.zeros((cloth.n_particles, 1))], 1) @ rotation.T + shift
            uv.append(cloth.uv)
            faces.append(cloth.faces + offset)
            offset += cloth.n_particles
            grains.append(np.full(len(cloth.faces), panel.grain))
            panel_of.append(np.full(cloth.n_particles, p_index))
            positions.append(panel.place(local))
        particle = {}  # ring key → particle (a fold's end: the first piece that has it)
        for piece_ids in ids:
            for key, pid in piece_ids.items():
                particle.setdefault(key, pid)
        for e_index, f in owners:
            run = [particle[("o", int(first[e_index] + i))] for i in range(len(f))]
            end_id = particle[("o", int(first[(e_index + 1) % len(owners)] % len(ring)))]
            where[(name, e_index)] = (np.append(f, 1.0), np.append(run, end_id))

        # each fold: its two sides joined like a seam, and a crease hinge per segment
        all_faces, all_uv = np.concatenate(faces[-len(pieces):]), np.concatenate(uv)
        for fold, keys, sides in zip(panel.folds, fold_keys, fold_sides):
            pair = np.array([[ids[sides[0]][key], ids[sides[1]][key]] for key in keys])
            n = len(keys) - 1
            w = np.full(n + 1, float(np.linalg.norm(fold.end - fold.start)) / n)
            w[[0, -1]] *= 0.5
            seams.append(pair)
            lengths.append(w)
            owner.append(np.full(n + 1, -1))
            direction = fold.end - fold.start
            hinges += _hinges(pair, all_faces, all_uv, direction)
            hinge_angle += [fold.angle] * n
            hinge_length += [float(np.linalg.norm(direction)) / n] * n
            hinge_direction += [math.atan2(direction[1], direction[0])] * n
            hinge_grain += [panel.grain] * n
            hinge_width += [fold.width] * n
        base = 2 * len(panel.folds)
        for k in range(len(panel.tacks)):
            a, b = (particle[("o", ring_index(*located[(name, base + 2 * k + end)]))] for end in (0, 1))
            if a != b:
                seams.append(np.array([[a, b]]))
                lengths.append(np.array([TACK_LENGTH]))
                owner.append(np.array([-1]))

    def side_ids(side: SeamSide) -> np.ndarray:
        f, ids = where[(side.panel, side.edge)]
        lo, hi = sorted((side.start, side.end))
        keep = (f >= lo - 1e-12) & (f <= hi + 1e-12)
        run = ids[keep]
        return run if side.start <= side.end else run[::-1]

    if seam_bending:
        all_uv, all_faces = np.concatenate(uv), np.concatenate(faces)
        grain_of = np.asarray([pattern.panels[n].grain for n in names])[np.concatenate(panel_of)]
        edge_faces: dict[tuple[int, int], list[np.ndarray]] = {}  # a mesh edge → its triangles
        for tri in all_faces:
            for i, j in ((0, 1), (1, 2), (2, 0)):
                edge_faces.setdefault((min(tri[i], tri[j]), max(tri[i], tri[j])), []).append(tri)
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
        if seam_bending:
            for hinge, length, direction, grain, width in _seam_hinges(a, b, edge_faces, all_uv, grain_of):
                hinges.append(hinge)
                hinge_angle.append(0.0)
                hinge_length.append(length)
                hinge_direction.append(direction)
                hinge_grain.append(grain)
                hinge_width.append(width)
    cat = lambda parts, shape, dtype: np.concatenate(parts) if parts else np.zeros(shape, dtype)
    creases = None
    if hinges:
        # a fold's hinge lies in one panel; a seam's joins two, each with its own direction
        # and grain across the line: the rigidity across is the mean of the two sides'
        two = lambda v: np.broadcast_to(np.asarray(v, float), (2,))
        creases = Creases.build(np.array(hinges), hinge_angle, hinge_length,
                                np.array([two(d) for d in hinge_direction]), np.array([two(g) for g in hinge_grain]),
                                hinge_width)
    return GarmentMesh(
        cloth=Cloth(np.concatenate(uv), np.concatenate(faces), np.concatenate(grains)),
        positions=np.concatenate(positions),
        panel=np.concatenate(panel_of),
        panel_names=names,
        seams=cat(seams, (0, 2), np.int64).astype(np.int64),
        seam_length=cat(lengths, (0,), float),
        stitch=cat(owner, (0,), np.int64),
        creases=creases,
    )


def _cut_along_folds(ring: np.ndarray, ends: list[tuple[int, int]], spacing: float):
    """Cut a panel's outline loop (M, 2) along its folds, given as the ring indices of their
    ends, into the loops of its pieces.

    Returns the pieces (lists of point keys: ("o", i) the ring's point i, ("f", k, j) fold
    k's j-th inner point), each key's (u, v), and each fold's keys from start to end."""
    pieces = [[("o", i) for i in range(len(ring))]]
    key_uv = {("o", i): ring[i] for i in range(len(ring))}
    fold_keys = []
    for k, (ip, iq) in enumerate(ends):
        n = segment_count(float(np.linalg.norm(ring[iq] - ring[ip])), spacing)
        inner = [("f", k, j) for j in range(1, n)]
        for j, key in enumerate(inner, 1):
            key_uv[key] = ring[ip] + (ring[iq] - ring[ip]) * j / n
        keys = [("o", ip)] + inner + [("o", iq)]
        fold_keys.append(keys)
        # folds cross no other fold: both ends lie on one piece, which the fold cuts in two
        c = next(c for c in pieces if keys[0] in c and keys[-1] in c)
        a, b = c.index(keys[0]), c.index(keys[-1])
        rot = c[a:] + c[:a]  # from the fold's start round to it
        b = (b - a) % len(c)
        pieces.remove(c)
        pieces += [rot[: b + 1] + inner[::-1], rot[b:] + [keys[0]] + inner]
    return pieces, key_uv, fold_keys


def _hinges(pair: np.ndarray, faces: np.ndarray, uv: np.ndarray, direction: np.ndarray) -> list[list[int]]:
    """The crease hinges (`Creases` order: the left side's a₀, a₁, o_a, then the right
    side's b₀, b₁, o_b) of one fold, from its matched particles (K, 2) in order along the
    fold (`direction` in (u, v)) and the triangles of its pieces (F, 3)."""
    hinges = []
    for j in range(len(pair) - 1):
        sides = []
        for s in (0, 1):
            a0, a1 = pair[j, s], pair[j + 1, s]
            tri = faces[np.isin(faces, [a0, a1]).sum(1) == 2][0]  # the one triangle on the segment
            third = int(tri[(tri != a0) & (tri != a1)][0])
            sides.append((_cross(direction, uv[third] - uv[a0]) > 0, [int(a0), int(a1), third]))
        (left, first), (_, second) = sides
        hinges.append(first + second if left else second + first)
    return hinges


def _seam_hinges(a: np.ndarray, b: np.ndarray, faces: dict, uv: np.ndarray, grain: np.ndarray):
    """The bending across a seam: a hinge (`Creases` order) per segment of the stitch whose
    matched particles are `a` and `b` (K,), resting flat (the sewn cloth continues smoothly
    across the seam), with the width of a discrete-shell hinge, w = (A₁ + A₂) / (3ℓ) (Grinspun
    et al. 2003: the bending energy ½ B κ² over the hinge's third of its two triangles), so
    that the seam bends like the cloth on either side instead of being a free hinge.

    A hinge of two triangles on opposite sides of the seam line has fold angle 0 when the
    cloth continues flat across it, whichever side is taken as left and whichever way each
    panel's front faces: `fold_angles` measures the two normals geometrically.

    `faces` maps each mesh edge (i < j) to its triangles; `grain` is each particle's, rad.
    Yields (hinge (6,), rest length ℓ m, the line's direction in each side's (u, v) (2,)
    rad, each side's grain (2,) rad, width w m) for every segment whose two edges are
    each on one triangle (both sides' boundary)."""
    for j in range(len(a) - 1):
        sides = []
        for s0, s1 in ((a[j], a[j + 1]), (b[j], b[j + 1])):
            on = faces.get((min(s0, s1), max(s0, s1)), [])
            if len(on) != 1:
                break
            third = int(on[0][(on[0] != s0) & (on[0] != s1)][0])
            d, o = uv[s1] - uv[s0], uv[third] - uv[s0]
            sides.append(([int(s0), int(s1), third], float(np.linalg.norm(d)), abs(_cross(d, o)) / 2,
                          math.atan2(d[1], d[0]), float(grain[third])))
        if len(sides) < 2:
            continue
        (ia, la, area_a, da, ga), (ib, lb, area_b, db, gb) = sides
        length = 0.5 * (la + lb)
        yield ia + ib, length, (da, db), (ga, gb), (area_a + area_b) / (3.0 * length)


def _fold_placements(panel, pieces, fold_keys, fold_sides, key_uv) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each piece's rigid placement in the panel's flat frame, (3, 3) rotation and (3,)
    shift applied to (u, v, 0): the piece under the panel's centroid stays flat; every other
    is turned about the folds between it and that one, by each fold's angle less
    `PREFOLD_OPENING`."""
    from matplotlib.path import Path

    loops = [np.array([key_uv[k] for k in piece]) for piece in pieces]
    area = [abs(polygon_area(p)) for p in loops]
    # the piece under the panel's centroid stays where the pattern places the panel (a
    # skirt panel's centre between its pleats), else the largest
    ring = panel.outline(64)
    cross = _cross(ring, np.roll(ring, -1, 0))
    centroid = np.sum((ring + np.roll(ring, -1, 0)) * cross[:, None], 0) / (3 * np.sum(cross))
    under = [p for p, loop in enumerate(loops) if Path(loop).contains_point(centroid)]
    placed = {under[0] if under else int(np.argmax(area)): (np.eye(3), np.zeros(3))}
    while len(placed) < len(pieces):
        before = len(placed)
        for fold, keys, (p, q) in zip(panel.folds, fold_keys, fold_sides):
            if (p in placed) == (q in placed):
                continue
            parent, child = (p, q) if p in placed else (q, p)
            rotation, shift = placed[parent]
            start, end = key_uv[keys[0]], key_uv[keys[-1]]
            axis = np.append((end - start) / np.linalg.norm(end - start), 0.0)
            # the child's side of the fold: its outline's next point beyond the fold's start
            loop = pieces[child]
            i = loop.index(keys[0])
            beside = next(k for k in (loop[i - 1], loop[(i + 1) % len(loop)]) if k not in keys)
            left = _cross(end - start, key_uv[beside] - start) > 0
            turn = math.copysign(min(abs(fold.angle), math.pi - PREFOLD_OPENING), fold.angle)
            # a valley fold lifts the child to the front
            r = Rotation.from_rotvec((turn if left else -turn) * axis).as_matrix()
            pivot = np.append(start, 0.0)
            # x ↦ rotation (r (x − pivot) + pivot) + shift
            placed[child] = (rotation @ r, rotation @ (pivot - r @ pivot) + shift)
        if len(placed) == before:  # cannot happen: folds cut one panel into connected pieces
            raise PatternError("a panel's folds cut it into pieces that no fold joins")
    return [placed[p] for p in range(len(pieces))]
