"""Calibration: recovering fabric parameters from synthetic measurements of known fabrics."""


import equinox as eqx
import h5py
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

import clothjax as cj
import fitting
from clothjax import lab
from fitting import losses
from fitting.examples import reference_strip

M = 300  # points per synthetic scan (one size, so the compiled fits are shared between tests)


def scan(drape, seed=0, noise=5e-4, keep=None, outliers=0):
    """M noisy surface points of the overhang of a drape (optionally only where keep(points))."""
    rng = np.random.default_rng(seed)
    pts, _ = trimesh.sample.sample_surface(drape.to_trimesh(), 20 * M, seed=seed)
    pts = pts[pts[:, 0] > 0]
    if keep is not None:
        pts = pts[keep(pts)]
    pts = pts[:M] + rng.normal(0, noise, (M, 3))
    if outliers:
        lo, hi = pts.min(0), pts.max(0)
        pts[rng.choice(M, outliers, replace=False)] = rng.uniform(lo, hi, (outliers, 3))
    return pts


@pytest.fixture(scope="module")
def strips(cotton):
    return {d: reference_strip(cotton, direction=d) for d in ("warp", "weft")}


def test_cantilever_bend_recovered_within_uncertainty(cotton, strips):
    start = cotton.replace(bend=cotton.bend * 2.5)
    result = fitting.fit("cantilever", scan(strips["warp"]), fabric=start, free=("bend",), threads=2)
    assert result.converged, result.message
    fitted, sd = result.values["bend"][0], result.stderr["bend"][0]
    assert abs(fitted - 1.6e-5) < 3 * sd and sd < 0.02 * fitted
    np.testing.assert_allclose(result.fabric.bend[1] / result.fabric.bend[0], 1e-5 / 1.6e-5)  # ratio kept
    assert result.rms[0] == pytest.approx(5e-4, rel=0.2)  # down to the noise (its normal component)
    # the 15 cm strip is 7.5 bending lengths long: 32 even elements would err by ~6 %; its
    # mesh is graded for the bending length the scan shows, so it is fitted once, on 32
    kw = dict(result.terms[0].kwargs)
    c = float(lab.strip_bending_length(cotton, "warp"))
    assert "elements" not in kw and kw["grading"] == pytest.approx(lab.cantilever_grading(0.15, c), abs=0.3)
    # the optimiser's evaluations, 2 for the variable scaling, 2 for the uncertainty and 2
    # for the discretisation estimate (the strip on its own and on a finer mesh)
    assert result.n_evals == len(result.history) + 2 + 2 + 2 and result.seconds > 0
    assert 0 < result.discretisation["bend"][0] < min(sd, 0.01 * fitted)
    # its drapes solved one at a time: the same fit to the last bit
    serial = fitting.fit("cantilever", scan(strips["warp"]), fabric=start, free=("bend",), threads=1)
    assert serial.values["bend"][0] == fitted and serial.stderr["bend"][0] == sd
    assert serial.discretisation["bend"][0] == result.discretisation["bend"][0]
    with pytest.raises(ValueError, match="threads must be a positive integer"):
        fitting.fit("cantilever", scan(strips["warp"]), fabric=start, threads=0)


def test_a_second_fit_compiles_nothing(cotton, strips):
    # The optimiser evaluates the loss in a host callback, the uncertainty and the final
    # drapes outside it; jit keys its cache on the default device, which JAX sets inside
    # callbacks, so without care every program compiled twice (seconds each)
    from conftest import compilations

    pts = scan(strips["warp"])
    fitting.fit("cantilever", pts, fabric=cotton.replace(bend=cotton.bend * 2), free=("bend",))
    with compilations() as compiled:
        result = fitting.fit("cantilever", pts, fabric=cotton.replace(bend=cotton.bend / 2), free=("bend",))
    assert result.converged and np.isfinite(result.stderr["bend"]).all()
    assert sum(compiled) < 0.5, f"{len(compiled)} compilations took {sum(compiled):.1f} s"


@pytest.mark.parametrize("factor", [10.0, 0.1])
def test_bend_from_the_exact_heavy_elastica(factor):
    # noise-free points of the exact inextensible strip (solve_bvp), 10x too stiff or too soft
    from conftest import heavy_elastica_centreline

    gamma, length, density = 8.0, 0.15, 0.2
    bend = density * cj.GRAVITY * length**3 / gamma
    x, drop = heavy_elastica_centreline(gamma)
    pts = np.array([(length * a, y, -length * b) for a, b in zip(x, drop) for y in np.linspace(0, 0.025, 11)])
    result = fitting.fit("cantilever", pts, fabric=cj.Fabric(density, 5000, 50, factor * bend), free=("bend",))
    assert result.converged
    assert result.values["bend"][0] == pytest.approx(bend, rel=0.01)


def test_partial_scan_and_outliers(cotton, strips):
    # one half of the strip seen, 5 % stray points: the one-sided, robust loss copes
    pts = scan(strips["warp"], seed=3, keep=lambda p: p[:, 1] < 0.0125, outliers=15)
    result = fitting.fit("cantilever", pts, fabric=cotton.replace(bend=cotton.bend * 0.4), free=("bend",))
    assert result.converged
    assert result.values["bend"][0] == pytest.approx(1.6e-5, rel=0.03)


@pytest.mark.slow
def test_joint_warp_weft(cotton, strips):
    start = cotton.replace(bend=2e-5)
    result = fitting.fit_joint(
        [("cantilever", scan(strips["warp"], 1), {"direction": "warp"}),
         ("cantilever", scan(strips["weft"], 2), {"direction": "weft"})],
        fabric=start, free=("bend_warp", "bend_weft"))
    assert result.converged
    for name, true in (("bend_warp", 1.6e-5), ("bend_weft", 1e-5)):
        assert abs(result.values[name] - true) < 4 * result.stderr[name]
    assert result.correlation.shape == (2, 2) and abs(result.correlation[0, 1]) < 0.5


def test_custom_scene_callable(cotton):
    short = lambda fabric: lab.cantilever(fabric, length=0.08, throw=False)
    pts = scan(short(cotton), seed=4)
    result = fitting.fit(short, pts, fabric=cotton.replace(bend=4e-5), free="bend")
    assert result.values["bend"][0] == pytest.approx(1.6e-5, rel=0.05)


def test_shear_from_a_strip_is_not_identifiable(cotton, strips):
    with pytest.warns(fitting.IdentifiabilityWarning, match="shear"):
        result = fitting.fit("cantilever", scan(strips["warp"]), fabric=cotton, free=("bend", "shear"), maxiter=8)
    assert not result.identifiable["shear"] and result.identifiable["bend"]


def test_save_report_and_checkpoint_resume(cotton, strips, tmp_path):
    pts = scan(strips["warp"])
    ckpt = tmp_path / "fit.checkpoint.h5"
    seen = []
    with pytest.raises(fitting.FitInterrupted):
        fitting.fit("cantilever", pts, fabric=cotton.replace(bend=5e-5), checkpoint=ckpt,
                    progress=seen.append, should_stop=lambda: len(seen) >= 3)
    free, best, history = fitting.read_checkpoint(ckpt)  # complete, readable
    assert free == ("bend",) and len(history) == 3
    assert float(best.bend[0]) == pytest.approx(min(history, key=lambda h: h["loss"])["bend_warp_N_m"])
    result = fitting.fit("cantilever", pts, fabric=cotton.replace(bend=5e-5), checkpoint=ckpt, resume=True)
    assert result.converged and result.history[:3] == history
    assert result.values["bend"][0] == pytest.approx(1.6e-5, rel=0.02)

    out = result.save(tmp_path / "fit.h5")
    with h5py.File(out) as f:
        assert f.attrs["free"] == "bend" and f.attrs["converged"]
        assert f["values/bend"].shape == (2,) and f["stderr/bend"].shape == (2,)
        assert f["terms/0/target"].shape == (M, 3) and "positions" in f["terms/0"]
        assert len(f["history/loss"]) == len(result.history)
        assert f.attrs["fabric/bend_warp_N_m"] == pytest.approx(result.values["bend"][0])
    png = result.report(tmp_path / "fit.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "bend_warp" in result.summary() and "±" in result.summary() and "KES B" in result.summary()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fit.checkpoint.h5", "fit.h5", "fit.png"]


@pytest.mark.parametrize("free,match", [
    (("bend", "bend_warp"), "choose one"), (("thickness",), "unknown parameter"), ((), "nothing to fit"),
    (("bend", "bend"), "twice"),
])
def test_bad_free_names(cotton, free, match):
    with pytest.raises(ValueError, match=match):
        fitting.fit("cantilever", np.zeros((5, 3)), fabric=cotton, free=free)


@pytest.mark.parametrize("target,match", [
    (np.full((10, 3), np.nan), "NaN"), (np.zeros((10, 2)), "shadow|theta"), (np.zeros((0, 3)), "empty|at least"),
    ("/no/such/scan.ply", "no such file"),
])
def test_bad_targets(cotton, target, match):
    with pytest.raises((ValueError, FileNotFoundError), match=match):
        fitting.fit("cantilever", target, fabric=cotton)


def test_target_in_millimetres_is_caught(cotton, strips):
    with pytest.raises(ValueError, match="millimetres"):
        fitting.fit("cantilever", 1e3 * scan(strips["warp"]), fabric=cotton)


# ------------------------------------------------------------------------------ losses
@pytest.mark.parametrize("batch_size", [256, 8])  # one batch; a loop over batches
def test_point_to_surface_matches_trimesh(cotton, batch_size):
    d = lab.cantilever(cotton)  # triangles of 4.7 × 5 mm: the reference sampling is 0.13 mm apart
    rng = np.random.default_rng(0)
    pts = np.asarray(d.positions)[rng.choice(d.positions.shape[0], 50)] + rng.normal(0, 2e-3, (50, 3))
    ours = np.asarray(losses.point_to_surface(pts, d.positions, d.faces, batch_size=batch_size))
    # reference: the nearest of a dense barycentric sampling of every triangle
    a, b = np.meshgrid(np.linspace(0, 1, 41), np.linspace(0, 1, 41))
    keep = a + b <= 1
    w = np.stack([1 - a[keep] - b[keep], a[keep], b[keep]], 1)
    tri = np.asarray(d.positions)[np.asarray(d.faces)]
    samples = np.einsum("sk,fkc->fsc", w, tri).reshape(-1, 3)
    reference = np.sqrt(((pts[:, None] - samples[None]) ** 2).sum(-1).min(1))
    assert np.all(ours <= reference + 1e-12) and np.all(reference - ours < 1e-4)  # h/40 = 0.13 mm


def test_robust_residuals():
    r = np.array([0.01, 1.0, 30.0])
    rho = np.asarray(losses.robust(r))
    assert rho[0] == pytest.approx(0.01, rel=1e-4) and rho[1] == pytest.approx(1.0, rel=0.03)
    assert rho[2] ** 2 < 0.25 * 30.0**2  # an outlier counts linearly, not quadratically


def test_cusick_contour_is_rotation_invariant(cotton):
    from fitting.terms import make_term

    d = lab.cusick(cotton, resolution=0.012)
    _, r = lab.shadow_profile(d, 360)
    turned = fitting.ShadowContour(theta=-(2 * np.pi * np.arange(360) / 360 + 1.234), radius=np.asarray(r))
    term = make_term("cusick", turned, {"resolution": 0.012, "noise": 1e-3}, cotton, 5e-4)
    assert np.max(np.abs(np.asarray(term.residuals(term.drape(cotton))))) < 1e-3 / float(term.noise)
    assert int(term.nodes) == lab.node_count(d)  # counted on the measured outline, for refold


def test_refold_forms_the_measured_number_of_folds(cotton):
    # at 12 mm, seed 0 forms 9 folds and seed 1 forms 8: a measured 8 is found on seed 1,
    # whose mesh is turned, and turned back onto the term's (seed 0) mesh
    from fitting.terms import Term, refold, run_scene

    kwargs = (("resolution", 0.012),)
    own = run_scene("cusick", cotton, kwargs)
    assert lab.node_count(own) == 9
    term = Term("cusick", kwargs, "contour", jnp.zeros(12), jnp.asarray(1e-3), own.positions, jnp.asarray(8))
    drape = run_scene("cusick", cotton, kwargs, start=refold(term, cotton).start)
    assert bool(drape.converged) and lab.node_count(drape) == 8
    unknown = refold(eqx.tree_at(lambda t: t.nodes, term, jnp.asarray(-1)), cotton)  # a scan: the seed's own folds
    np.testing.assert_allclose(np.asarray(unknown.start), np.asarray(own.positions), atol=1e-6)


@pytest.mark.slow
def test_cusick_bend_from_another_drape(cotton):
    # the measured drape has other folds (seed 7) than the simulation (seed 0)
    _, r = lab.shadow_profile(lab.cusick(cotton, seed=7), 360)
    result = fitting.fit("cusick", np.asarray(r) + np.random.default_rng(0).normal(0, 1e-3, 360),
                         fabric=cotton.replace(bend=cotton.bend * 2), free=("bend",), noise=1e-3)
    assert result.values["bend"][0] == pytest.approx(1.6e-5, rel=0.15)


def test_cusick_scan_any_rotation(cotton):
    # a dense 3D scan of a Cusick drape, turned and mirrored: compared by its shadow
    d = lab.cusick(cotton, resolution=0.012, seed=1)
    pts, _ = trimesh.sample.sample_surface(d.to_trimesh(), 40000, seed=0)
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) > 0.095]  # the overhang
    pts = pts * np.array([1, -1, 1]) + np.random.default_rng(0).normal(0, 5e-4, pts.shape)
    c, s = np.cos(2.0), np.sin(2.0)
    pts = pts @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
    result = fitting.fit("cusick", pts, fabric=cotton.replace(bend=cotton.bend * 1.6), free=("bend",),
                         resolution=0.012, seed=1)
    assert result.converged, result.message
    assert abs(result.values["bend"][0] - 1.6e-5) < 3 * result.stderr["bend"][0]


@pytest.mark.slow
def test_cusick_stderr_includes_the_fold_pattern(cotton):
    # measured folds (seed 3) differ from the simulated ones (seed 0): the fitted bend
    # depends on that, and the stderr must say how much
    from fitting.calibrate import Problem, _uncertainty

    _, r = lab.shadow_profile(lab.cusick(cotton, resolution=0.012, seed=3), 360)
    target = np.asarray(r) + np.random.default_rng(1).normal(0, 1e-3, 360)
    result = fitting.fit("cusick", target, fabric=cotton.replace(bend=cotton.bend * 1.5), free=("bend",),
                         noise=1e-3, resolution=0.012)
    assert result.converged, result.message
    err = abs(result.values["bend"][0] - 1.6e-5)
    assert err < 2 * result.stderr["bend"][0]
    problem = Problem(fitting.Parameters(("bend",), result.fabric), result.terms)
    x = np.zeros(1)
    residuals = np.asarray(problem.residuals(x))
    _, sd_without, _, _ = _uncertainty(problem, x, residuals, fold_repeats=0)
    _, sd_with, _, _ = _uncertainty(problem, x, residuals, fold_repeats=4)
    assert sd_with[0] > sd_without[0]


class _Patchwork:
    """A loss in the shape of a garment's: 5 + ½ (y₀ − 1)² + (y₀ − 1)⁴ / 10 − `jumps`·⌊4y₀⌋
    (patches a quarter wide, each lower than the one to its left by 2 % of the loss, as a
    garment's are by ~1 % above the noise's floor) + `kink`·|y₀ − 1| (a
    gradient that jumps at the minimum), + (y₁ + y₀/2 + 1/2)² with a second parameter;
    the gradient is the patches' own. With jumps = 0.1 and one parameter, jax's BFGS from
    y = 3 ends with a failed line search at 1.017 after 43 evaluations (measured)."""

    n_residuals = 1

    def __init__(self, jumps=0.0, kink=0.0, size=1):
        self.jumps, self.kink, self.size, self.calls = jumps, kink, size, 0

    def evaluate(self, x):
        self.calls += 1
        y = np.asarray(x, dtype=float)
        u = y[0] - 1
        value = 5.0 + 0.5 * u**2 + 0.1 * u**4 - self.jumps * np.floor(4 * y[0]) + self.kink * abs(u)
        grad = np.array([u + 0.4 * u**3 + self.kink * np.sign(u)] + [0.0] * (self.size - 1))
        if self.size == 2:
            w = y[1] + 0.5 * y[0] + 0.5
            value, grad = value + w**2, grad + 2 * w * np.array([0.5, 1.0])
        return None, value, grad, ()

    bounded = staticmethod(lambda y: jnp.asarray(y))
    bounded_slope = staticmethod(lambda y: np.ones(np.size(y)))


@pytest.mark.parametrize("jumps", [0.0, 0.1])
def test_gradient_only_minimisation_ignores_the_jumps_of_a_patchwork_loss(jumps):
    """Where the loss jumps between patches but its gradient does not (a garment's fold
    patterns), the gradient-only quasi-Newton ends at the gradient's zero, in few
    evaluations."""
    from fitting.calibrate import _gradient_only

    loss = _Patchwork(jumps)
    res = _gradient_only(loss, np.array([3.0]), maxiter=40, gtol=1e-6, xtol=1e-6, on_evaluation=lambda y, v: None)
    assert res.status == 0 and not res.jump
    assert abs(res.x[0] - 1) < 1e-6
    assert res.nfev == loss.calls <= 10


@pytest.mark.parametrize("size", [1, 2])
def test_gradient_only_minimisation_ends_where_the_gradient_changes_sign_across_a_jump(size):
    """A gradient that jumps from −0.3 to +0.3 at the minimum never falls below gtol: the
    minimisation ends there, bracketed to xtol, and says so; with a second parameter
    coupled to the first, only once that one is settled too."""
    from fitting.calibrate import _gradient_only

    loss = _Patchwork(0.1, kink=0.3, size=size)
    res = _gradient_only(loss, np.array([3.0, 1.0][:size]), maxiter=40, gtol=1e-4, xtol=1e-4,
                         on_evaluation=lambda y, v: None)
    assert res.status == 0 and res.jump
    np.testing.assert_allclose(res.x, [1.0, -1.0][:size], atol=3e-4)
    assert res.nfev <= (20 if size == 1 else 60)


class _FarSideFlat(_Patchwork):
    """2 + (y − 6.5)₊ / 20 − 1.5 (1 − ((y − 4.5)/2)²)₊: a basin round 4.5, and left of it,
    as for a garment far too soft, a loss that is higher but flat."""

    def evaluate(self, x):
        self.calls += 1
        y = float(np.asarray(x)[0])
        u = (y - 4.5) / 2
        inside = abs(u) < 1
        value = 2 + 0.05 * max(0.0, y - 6.5) - 1.5 * max(0.0, 1 - u**2)
        grad = 0.05 * (y > 6.5) + 1.5 * u * inside
        return None, value, np.array([grad]), ()


def test_gradient_only_line_search_is_bounded_where_the_loss_has_risen(monkeypatch):
    """Doubling its step from y = 11 while the slope is negative, the first search lands in
    the basin (4.6), then beyond it (−1.8), where the loss is higher but flat: a search on
    slopes alone ends there; bounded by the loss's rise, it finds the basin's minimum."""
    import fitting.calibrate as calibrate

    ignore = lambda y, v: None
    res = calibrate._gradient_only(_FarSideFlat(), np.array([11.0]), 40, 1e-6, 1e-6, ignore)
    assert res.status == 0 and abs(res.x[0] - 4.5) < 1e-4
    monkeypatch.setattr(calibrate, "JUMP_ALLOWANCE", np.inf)
    res = calibrate._gradient_only(_FarSideFlat(), np.array([11.0]), 40, 1e-6, 1e-6, ignore)
    assert res.x[0] < 2.5 and res.fun == 2.0


class _JumpUp(_Patchwork):
    """5 + (y − `centre`)²/2, plus 5 below y = 1 (a much worse fold pattern); the gradient
    is the smooth part's."""

    def __init__(self, centre):
        super().__init__()
        self.centre = centre

    def evaluate(self, x):
        self.calls += 1
        y = float(np.asarray(x)[0])
        return None, 5 + 0.5 * (y - self.centre) ** 2 + 5.0 * (y < 1), np.array([y - self.centre]), ()


def test_gradient_only_minimisation_fails_at_a_jump_up_that_its_gradient_would_cross():
    """From y = 3, with the minimum at 2 the search ends there; with it at 0, beyond the
    jump up at 1 that the gradient would cross, it pins the jump and reports a failure
    (status 4), not a minimum."""
    from fitting.calibrate import _gradient_only

    ignore = lambda y, v: None
    res = _gradient_only(_JumpUp(2.0), np.array([3.0]), 40, 1e-6, 1e-6, ignore)
    assert res.status == 0 and abs(res.x[0] - 2) < 1e-6
    res = _gradient_only(_JumpUp(0.0), np.array([3.0]), 40, 1e-6, 1e-6, ignore)
    assert res.status == 4 and not res.jump
    assert 1.0 <= res.x[0] < 1.001  # stopped on the good side, next to the jump


def test_not_converged_is_reported(cotton, strips):
    result = fitting.fit("cantilever", scan(strips["warp"]), fabric=cotton.replace(bend=cotton.bend * 3), maxiter=1)
    assert not result.converged and "did not converge" in result.message


# ------------------------------------------------------------------------------ garments
class _Sewn:
    """Stands in for a sewn garment of 4 particles where only the checks look at it."""

    mesh = type("Mesh", (), {"n_particles": 4})()
    positions = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.5]])
    scene = None


@pytest.mark.parametrize("kwargs,target,match", [
    ({}, _Sewn.positions, "needs garment="),
    ({"garment": _Sewn(), "length": 0.1}, _Sewn.positions, "unknown arguments of the garment scene: length"),
    ({"garment": _Sewn(), "tether": -1.0}, _Sewn.positions, "tether must be a positive"),
    ({"garment": _Sewn(), "max_steps": 0}, _Sewn.positions, "max_steps must be a whole number"),
    ({"garment": _Sewn()}, np.full(360, 0.1), "3D scan"),
    ({"garment": _Sewn(), "registered": True}, _Sewn.positions[[0, 1, 2, 3, 3]],
     r"registered garment scan has one point per particle of the sewn garment, \(4, 3\)"),
    ({"garment": _Sewn(), "registered": "yes"}, _Sewn.positions, "registered must be True, False or None"),
    ({"garment": _Sewn()}, _Sewn.positions[[0, 1, 2, 3, 3]], "no scene to settle in"),
    ({"garment": _Sewn(), "registered": False}, _Sewn.positions[:3],
     r"unregistered garment scan needs at least one point per particle of the sewn garment \(4\)"),
    ({"garment": _Sewn()}, _Sewn.positions[:2], "at least 3 points"),
    ({"garment": _Sewn()}, 1e3 * _Sewn.positions, "millimetres"),
])
def test_garment_fit_bad_input_names_the_problem(cotton, kwargs, target, match):
    with pytest.raises(ValueError, match=match):
        fitting.fit("garment", target, fabric=cotton, **kwargs)


class _StripAsGarment:
    """A cantilever strip in a sewn garment's clothes: the garment scene's machinery
    (tethers, loosening, implicit gradient, repeats) on a scene that solves in seconds."""

    def __init__(self, fabric):
        cloth, self.scene = lab.cantilever_scene()
        self.mesh = type("Mesh", (), {"n_particles": cloth.n_particles, "cloth": cloth})()
        self.positions = np.asarray(cj.settle(self.scene, fabric).positions)
        self.fabric = fabric


def test_garment_scene_fits_a_registered_scan(cotton):
    """The garment scene on a strip: its scan (the drape at the true bend, 1 mm noise) fitted
    from 1.5× the bend recovers it within its standard error, which counts the drapes from
    the scan re-noised; from a noise-free scan at the true fabric, the tethered drape is the
    scan itself, and continued from there at a nearby fabric, the drape from the scan."""
    from fitting.garments import GarmentSetup, garment_drape

    truth = _StripAsGarment(cotton)
    setup = GarmentSetup.from_sewn(truth, truth.positions)
    exact = garment_drape(cotton, setup)
    np.testing.assert_allclose(exact.positions, truth.positions, atol=1e-9)
    # continued from a drape at a nearby fabric (the uncertainty's differences), the strip,
    # which has one equilibrium, settles where it would from its scan
    stiffer = cotton.replace(bend=1.01 * cotton.bend)
    continued = garment_drape(stiffer, setup, start=exact.positions)
    assert bool(continued.converged)
    np.testing.assert_allclose(continued.positions, garment_drape(stiffer, setup).positions, atol=1e-7)
    assert float(np.max(np.abs(continued.positions - exact.positions))) > 1e-5
    points = truth.positions + np.random.default_rng(0).normal(0.0, 1e-3, truth.positions.shape)
    start = cotton.replace(bend=1.5 * cotton.bend)
    result = fitting.fit("garment", points, fabric=start, free=("bend",), garment=_StripAsGarment(start),
                         noise=1e-3, discretisation=False)
    assert result.converged, result.message
    fitted, sd = float(result.values["bend"][0] / cotton.bend[0]), float(result.relative_stderr()["bend"][0])
    assert 0 < sd < 0.05
    assert abs(fitted - 1) < 3 * sd


def test_scanned_points_project_along_the_surface_normal():
    """A particle's foot on a scanned plane: straight down onto it (its place along the
    plane kept), even from a noisy scan; none for a particle beyond the scan's reach."""
    from scipy.spatial import cKDTree

    from fitting.garments import REACH, project_onto_scan

    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-0.1, 0.1, (4000, 2)), np.zeros(4000)]
    x = np.array([[0.01, 0.02, 0.004], [-0.03, 0.05, -0.002], [0.0, 0.0, 2 * REACH]])
    feet, seen = project_onto_scan(x, cKDTree(plane), plane)
    np.testing.assert_allclose(feet[:2], np.c_[x[:2, :2], np.zeros(2)], atol=1e-12)
    np.testing.assert_array_equal(seen, [1.0, 1.0, 0.0])
    np.testing.assert_array_equal(feet[2], x[2])
    noisy = plane + rng.normal(0.0, 1e-3, plane.shape)
    feet, _ = project_onto_scan(x[:2], cKDTree(noisy), noisy)
    np.testing.assert_allclose(feet[:, :2], x[:2, :2], atol=5e-4)
    assert np.all(np.abs(feet[:, 2]) < 1e-3)


def test_garment_scene_registers_and_fits_an_unregistered_point_cloud(cotton):
    """A scan that is a cloud of points anywhere on the drape (not one per particle, 1 mm
    noise): registered to the garment sewn 1.5× too stiff, its points land within the
    noise of the true surface; fitted from there, bend comes back within its standard
    error."""
    from fitting.garments import GarmentSetup, surface_points

    truth = _StripAsGarment(cotton)
    points = surface_points(truth.positions, truth.mesh.cloth.faces, 16 * truth.mesh.n_particles, 1e-3)
    start = cotton.replace(bend=1.5 * cotton.bend)
    garment = _StripAsGarment(start)
    setup = GarmentSetup.from_sewn(garment, points)
    faces = jnp.asarray(truth.mesh.cloth.faces)
    off = losses.point_to_surface(setup.scan, jnp.asarray(truth.positions), faces)
    before = losses.point_to_surface(jnp.asarray(garment.positions), jnp.asarray(truth.positions), faces)
    rms = lambda d: float(jnp.sqrt(jnp.mean(d**2)))
    assert rms(off) < min(0.5e-3, 0.25 * rms(before))
    assert float(jnp.min(setup.seen)) == 1.0
    result = fitting.fit("garment", points, fabric=start, free=("bend",), garment=garment, noise=1e-3,
                         discretisation=False)
    assert result.converged, result.message
    fitted, sd = float(result.values["bend"][0] / cotton.bend[0]), float(result.relative_stderr()["bend"][0])
    assert 0 < sd < 0.05
    assert abs(fitted - 1) < 3 * sd
    with pytest.raises(ValueError, match=r"within 2 cm of only 0.0 % of the sewn garment's particles: is it in"):
        GarmentSetup.from_sewn(garment, points + [0.0, 0.0, 1.0])


@pytest.mark.slow
def test_garment_fit_recovers_bend_from_a_scan_of_the_sewn_skirt(cotton):
    """Issue 15's garment fit: the skirt sewn in cotton at 2 cm, scanned with 1 mm noise on
    every particle; sewn again 3× too stiff (another fold pattern, 5 mm RMS away), the fit
    from there recovers bend within 5 % (measured: +3.9 % ± 2.0 %, the worst of three scans,
    `experiments/garment_fit.py`): its standard error counts the drift of the folds."""
    from clothjax import garment

    skirt = garment.shipped("skirt")
    truth = garment.sew(skirt, cotton, resolution=0.02)
    points = truth.positions + np.random.default_rng(0).normal(0.0, 1e-3, truth.positions.shape)
    start = cotton.replace(bend=3 * cotton.bend)
    sewn = garment.sew(skirt, start, resolution=0.02)
    assert np.sqrt(np.mean(np.sum((sewn.positions - truth.positions) ** 2, 1))) > 3e-3
    result = fitting.fit("garment", points, fabric=start, free=("bend",), garment=sewn, noise=1e-3)
    assert result.converged, result.message
    fitted = float(result.values["bend"][0] / cotton.bend[0])
    assert abs(fitted - 1) < 0.05
    assert abs(fitted - 1) < 3 * float(result.relative_stderr()["bend"][0])


@pytest.mark.slow
def test_garment_fit_recovers_bend_from_an_unregistered_scan_of_the_sewn_skirt(cotton):
    """The same from a point cloud: 20 points per particle spread over the true skirt's
    surface, 1 mm noise, registered to the skirt sewn 3× too stiff, then fitted: bend
    within 5 % and 3 standard errors (measured: +1.8 % ± 3.4 % in 25 evaluations, ~12 min,
    `experiments/garment_fit.py --cloud 20`; fitted by BFGS on the loss's values instead,
    it stuck at a jump between fold patterns at +4 % and did not end)."""
    from clothjax import garment
    from fitting.garments import surface_points

    skirt = garment.shipped("skirt")
    truth = garment.sew(skirt, cotton, resolution=0.02)
    points = surface_points(truth.positions, truth.mesh.cloth.faces, 20 * truth.mesh.n_particles, 1e-3)
    start = cotton.replace(bend=3 * cotton.bend)
    sewn = garment.sew(skirt, start, resolution=0.02)
    result = fitting.fit("garment", points, fabric=start, free=("bend",), garment=sewn, noise=1e-3)
    assert result.converged, result.message
    fitted = float(result.values["bend"][0] / cotton.bend[0])
    assert abs(fitted - 1) < 0.05
    assert abs(fitted - 1) < 3 * float(result.relative_stderr()["bend"][0])
