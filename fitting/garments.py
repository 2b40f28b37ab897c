"""A sewn garment as a fit's scene: its drape for any fabric, on the fold pattern of a scan.

A garment sewn from flat pattern pieces is multistable: sewn in fabrics 5 % apart, the
shipped skirt comes out ~5 mm apart (RMS), more than tripling its bend moves it, so a fit
that sews again at every fabric fits the fold pattern, not the fabric. Nor does
continuing from one drape help: from a skirt sewn 3× too stiff, the true fabric settles
4–14 mm away from the true skirt.

Worse, with no friction some of a garment's shape is not set by its fabric at all. The
skirt settled from three scans of one drape (1 mm noise each), in the true fabric and
with nothing holding it, came to rest turned about the body by 0.02–0.5° (up to 2.6 mm
at the hem), its folds 0.16–0.64 mm apart beyond that: where it stops depends on the start's
noise, and a fit follows it (8 % off in bend on one scan).

So each evaluation starts from the measurement and keeps it where the fabric has no say.
The garment is settled with every particle tethered to its scanned position
(`clothjax.Tethers`), at 1000× then 100×, 10× and 1× `TETHER`: the stiff tethers put it
on the scan's fold pattern (within ~0.3 mm of the true drape at 1 mm noise on the 2 cm
skirt: the cloth's own stiffness smooths the noise out) and the last, weak ones hold its
turn and its folds' drift. The drape is that last equilibrium; its implicit gradient comes
from `settle` as for the lab scenes.

That needs a registered scan: one measured point per particle of the sewn garment's mesh
(a template registered to the scan, or markers). With an unregistered point cloud (the
tethers pulling each particle to its nearest scanned point), the skirt released from
them left the scan's fold pattern (2.6 mm from a 1 mm-noise scan at the true bend) and
the loss was smallest at 1.5× the bend: not offered.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from clothjax import Drape, Fabric, Scene, settle

TETHER = 1.0
"""Stiffness of the tethers that hold the drape to its scan, N/m³: a 1 mm offset pulls with
10⁻³ N/m², 1/2000 of the weight of a 0.2 kg/m² fabric. At 0.1 N/m³ the skirt drifted
again (up to 1.3 mm from the true drape, and a loss with jumps)."""

LOOSENING = (1000.0, 100.0, 10.0, 1.0)
"""The tethers' stiffness at each settle of an evaluation, × `TETHER`: pulled onto the
scan first (10³ N/m³: a 1 mm pull holds half a 0.2 kg/m² fabric's weight), then loosened."""

MAX_STEPS = 3000
"""Newton steps at most in each settle of an evaluation."""


class GarmentSetup(eqx.Module):
    """A sewn garment and its registered scan, as data for the fit's compiled programs.

    Attributes:
        scene: the `Scene` the garment was sewn in (`SewnGarment.scene`: seams and contact
            as tightened).
        faces: (F, 3) its triangles; uv: (N, 2) its material coordinates, m.
        scan: (N, 3) the measured position of every particle, m (z up).
    """

    scene: Scene
    faces: Int[Array, "F 3"]
    uv: Float[Array, "N 2"]
    scan: Float[Array, "N 3"]

    @classmethod
    def from_sewn(cls, sewn, scan) -> "GarmentSetup":
        """From a `clothjax.garment.SewnGarment` and its registered scan (N, 3), m."""
        scan = np.asarray(scan, dtype=float)
        n = int(sewn.mesh.n_particles)
        if scan.ndim != 2 or scan.shape != (n, 3):
            raise ValueError(f"a garment scan must be registered to the sewn garment: one point per particle, "
                             f"({n}, 3) m, got shape {scan.shape}")
        if not np.all(np.isfinite(scan)):
            raise ValueError("the garment scan contains NaN or infinite coordinates")
        if sewn.scene is None:
            raise ValueError("the sewn garment has no scene to settle in (sew it with clothjax.garment.sew)")
        return cls(sewn.scene, jnp.asarray(sewn.mesh.cloth.faces), jnp.asarray(sewn.mesh.cloth.uv),
                   jnp.asarray(scan))


def garment_drape(fabric: Fabric, setup: GarmentSetup, settled: Float[Array, "N 3"] | None = None, *,
                  tether: float = TETHER, max_steps: int = MAX_STEPS) -> Drape:
    """The garment's drape in `fabric`, held to its scan by tethers of `tether` N/m³ (see
    the module's text), from the scan through the `LOOSENING` settles.

    `settled`: that drape's equilibrium, found earlier: only differentiated there
    (`settle`'s max_steps=0). Does not raise: `converged` says whether every settle did."""
    held = setup.scene.tethered(setup.scan, tether)
    if settled is not None:
        eq = settle(held, fabric, settled, max_steps=0, throw=False)
        converged = eq.converged
    else:
        x, converged = setup.scan, jnp.asarray(True)
        for factor in LOOSENING:
            # only the stiffness changes: every settle runs the same compiled solver
            scene = eqx.tree_at(lambda s: s.tethers.stiffness, held, jnp.asarray(factor * tether, dtype=float))
            eq = settle(scene, fabric, x, max_steps=max_steps, throw=False)
            x, converged = eq.positions, converged & eq.converged
    return Drape(positions=eq.positions, faces=setup.faces, uv=setup.uv, fabric=fabric,
                 held=~setup.scene.is_free, steps=eq.steps, residual=eq.residual, converged=converged,
                 kind="garment")


__all__ = ["GarmentSetup", "LOOSENING", "MAX_STEPS", "TETHER", "garment_drape"]
