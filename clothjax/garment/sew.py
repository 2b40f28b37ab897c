"""Sewing: the placed panels and their seams as a `Scene` (the seed paper's 2D → 3D step).

The seam force is the seed paper's penalty f_penalty: each pair of matched seam particles
is joined by a spring of zero rest length, ½ k |x_a − x_b|², whose constant is the seam
stiffness (N/m per metre of seam, i.e. N/m²) times the length of seam the pair stands for,
so the pull along a seam is the same at any mesh resolution. Settling the scene
(`clothjax.settle`) with the body's colliders draws the flat panels together around the
body and drapes the garment in the same solve: f = f_grav + f_elast(X) + f_penalty(X).
"""

from __future__ import annotations

import numpy as np

from ..elements import Springs
from ..fabric import GRAVITY
from ..scene import Scene
from .meshing import GarmentMesh

SEAM_STIFFNESS = 3e4
"""Default seam stiffness, N/m²: a 1 cm stretch of seam pulls with 3 N per 1 cm of gap (far
stiffer than gravity on a garment, softer than the fabric's membrane). Measured: GarmentCode's
flare skirt sewn onto the mannequin keeps a largest gap of 1.4 mm (3.8 mm at 1e4 N/m², where
the eased waistband seam holds the membrane's push), in 321 Newton steps (373 at 1e4)."""


def seam_springs(mesh: GarmentMesh, stiffness: float = SEAM_STIFFNESS) -> Springs:
    """The seams as zero-length springs (the seam penalty), N/m per pair."""
    if not (np.isfinite(stiffness) and stiffness > 0):
        raise ValueError(f"seam stiffness must be a positive number of N/m², got {stiffness}")
    return Springs(mesh.seams, 0.0, stiffness * mesh.seam_length)


def garment_scene(mesh: GarmentMesh, *, colliders=(), held=None, positions=None,
                  seam_stiffness: float = SEAM_STIFFNESS, gravity=(0.0, 0.0, -GRAVITY),
                  solver: str = "sparse", **build) -> Scene:
    """The garment ready to sew and drape: its panels placed as in the pattern (or at
    `positions`, (N, 3) m), the seams as zero-length springs, the body as `colliders`.

    Other keyword arguments go to `Scene.build` (contact stiffness and margin, ...)."""
    springs = seam_springs(mesh, seam_stiffness) if len(mesh.seams) else None
    x0 = mesh.positions if positions is None else positions
    return Scene.build(mesh.cloth, positions=x0, held=held, colliders=tuple(colliders), springs=springs,
                       gravity=gravity, solver=solver, **build)
