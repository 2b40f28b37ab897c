"""The body a garment is sewn onto: a closed mesh in clothjax's frame, and its collider.

Body meshes come in other frames: GarmentCode's bodies (and most scans) are y up, often in
centimetres or millimetres. `load_body` reads any mesh trimesh reads, scales it to metres,
turns it z up, and checks that it is a plausible closed body.
"""

from __future__ import annotations

import os

import numpy as np

from ..contact import GridSDF
from .garmentcode import Y_UP_TO_Z_UP

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
"""Length units of body files, in metres."""

HEIGHTS = (0.3, 2.6)
"""Plausible body heights, m (a child's mannequin to a tall adult): outside, the units are wrong."""


def _as_mesh(source):
    import trimesh

    if isinstance(source, trimesh.Trimesh):
        return source.copy()
    path = os.fspath(source)
    if not os.path.exists(path):
        raise ValueError(f"{path}: no such body file")
    try:
        mesh = trimesh.load(path, force="mesh", process=True)
    except Exception as err:  # trimesh raises many kinds on a bad file
        raise ValueError(f"{path}: not a readable mesh ({err})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path}: holds no triangle mesh")
    return mesh


def load_body(source, *, units: str = "m", up: str = "y"):
    """A body mesh (a path trimesh reads, or a `trimesh.Trimesh`) in clothjax's frame: z up, m.

    Args:
        units: the file's length unit, "m", "cm" or "mm".
        up: the file's up axis, "y" (GarmentCode's bodies, most scans) or "z".

    Raises `ValueError` with one line: a missing or unreadable file, a mesh that is not
    closed (its inside is undefined), or a height outside `HEIGHTS` (wrong units)."""
    if units not in UNITS:
        raise ValueError(f"body units must be one of {', '.join(UNITS)}, got {units!r}")
    if up not in ("y", "z"):
        raise ValueError(f"the body's up axis must be 'y' or 'z', got {up!r}")
    mesh = _as_mesh(source)
    vertices = np.asarray(mesh.vertices, dtype=np.float64) * UNITS[units]
    if not np.all(np.isfinite(vertices)):
        raise ValueError("the body mesh has NaN or infinite vertices")
    if up == "y":
        vertices = vertices @ Y_UP_TO_Z_UP.T
    mesh.vertices = vertices
    if not mesh.is_watertight:
        raise ValueError("the body mesh is not closed (watertight): its inside is undefined")
    height = float(np.ptp(vertices[:, 2]))
    if not HEIGHTS[0] <= height <= HEIGHTS[1]:
        raise ValueError(f"the body is {height:.3g} m tall: check its units (--body-units m|cm|mm) "
                         f"and up axis (--body-up y|z)")
    return mesh


def body_collider(body, spacing: float = 0.01, padding: float = 0.05) -> GridSDF:
    """The body (a mesh from `load_body`) as a collider: its signed distance on a grid of
    `spacing` m, exact within `padding` m of the skin."""
    return GridSDF.from_mesh(body, spacing=spacing, padding=padding)
