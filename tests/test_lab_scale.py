"""Calibration at lab scale: meshes sized from the specimen, one compile per mesh topology,
bounded compiled-program caches, and the fit's discretisation error."""

import gc

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj
import fitting
from clothjax import lab
from clothjax.compiled import LRUJit, lru_jit
from clothjax.solve import _settle
from fitting.calibrate import _evaluate_term


def elastica_points(length, gamma, across=5, along=21, width=0.025):
    """Noise-free points of the exact heavy elastica of a strip (m), (along·across, 3)."""
    nodes = np.asarray(lab.heavy_elastica(gamma, n=200)) * length
    s, k = np.linspace(0, 1, nodes.shape[0]), np.linspace(0, 1, along)
    x, z = np.interp(k, s, nodes[:, 0]), -np.interp(k, s, nodes[:, 1])
    return np.concatenate([np.stack([x, np.full(along, v), z], 1) for v in np.linspace(0, width, across)])


def test_cantilever_elements_come_from_the_specimen():
    assert lab.cantilever_elements(0.022, 0.025) == (lab.CANTILEVER_ELEMENTS, lab.CANTILEVER_ACROSS)
    assert lab.cantilever_elements(0.15, 0.05) == (32, 5)
    assert lab.cantilever_elements(0.30, 0.025) == (60, 5)  # never coarser than CANTILEVER_SPACING
    assert lab.cantilever_elements(0.10, 0.025, resolution=0.005) == (20, 5)  # spaced evenly both ways
    assert lab.cantilever_elements(0.10, 0.025, elements=(12, 3)) == (12, 3)
    with pytest.raises(ValueError, match="not both"):
        lab.cantilever_elements(0.10, 0.025, resolution=0.005, elements=(12, 3))
    with pytest.raises(ValueError, match="elements"):
        lab.cantilever_elements(0.10, 0.025, elements=(1, 3))
    with pytest.raises(ValueError, match="elements"):
        lab.cantilever("cotton", elements="many")


def test_strips_of_any_length_share_one_mesh_topology(cotton):
    (cloth_a, a), (cloth_b, b) = lab.cantilever_scene(0.03, 0.025), lab.cantilever_scene(0.11, 0.04, "weft")
    assert a.layout == b.layout and cloth_a.faces.shape == cloth_b.faces.shape
    np.testing.assert_array_equal(cloth_a.faces, cloth_b.faces)
    np.testing.assert_array_equal(a.free, b.free)  # ordered by cell indices, not by coordinates
    assert not np.allclose(a.positions, b.positions)
    lab.cantilever(cotton, length=0.03)
    kept = _settle.n_programs
    lab.cantilever(cotton, length=0.11, width=0.04, direction="weft")
    assert _settle.n_programs == kept  # the same compiled solver


def test_a_cantilever_from_a_given_setup_is_the_same_drape(cotton):
    plain = lab.cantilever(cotton, length=0.05)
    setup = lab.cantilever_scene(0.05)
    given = lab.cantilever(cotton, setup=setup, start=plain.positions, max_steps=0)
    np.testing.assert_array_equal(given.positions, plain.positions)
    assert float(lab.bending_length(given)) == pytest.approx(float(lab.bending_length(plain)), rel=1e-12)
    with pytest.raises(ValueError, match="start"):
        lab.cantilever(cotton, setup=setup)


def test_lru_jit_keeps_the_most_recent_programs_and_still_differentiates():
    calls = []

    @lru_jit(maxsize=2)
    def f(x, power):
        calls.append(x.shape)  # traced once per structure
        return {"value": jnp.sum(x**power), "power": power}

    for n in (2, 3, 4, 2):
        out = f(jnp.arange(n, dtype=float), 2)
        assert out["power"] == 2 and float(out["value"]) == sum(k * k for k in range(n))
    assert f.n_programs == 2 and len(calls) == 4  # (2,) was dropped for (4,), then traced again
    f(jnp.arange(4.0), 2)
    assert len(calls) == 4  # (4,) was kept
    grad = jax.grad(lambda x: f(x, 3)["value"])(jnp.arange(3.0))
    np.testing.assert_allclose(grad, 3 * np.arange(3.0) ** 2)
    batch = jax.vmap(lambda x: f(x, 2)["value"])(jnp.ones((5, 3)))
    np.testing.assert_allclose(batch, 3.0)
    assert isinstance(f, LRUJit) and f.__name__ == "f"
    with pytest.raises(ValueError, match="maxsize"):
        LRUJit(lambda x: x, maxsize=0)


def test_threads_calling_a_new_program_at_once_compile_it_once():
    import threading
    import time

    from fitting.threads import each

    traced = []

    @lru_jit
    def f(x):
        traced.append(threading.get_ident())
        time.sleep(0.2)  # a slow trace: the other threads arrive while it runs
        return jnp.sum(x**2)

    out = each(lambda k: float(f(jnp.full(3, float(k)))), range(6), threads=3)
    assert out == [3.0 * k * k for k in range(6)]  # in order
    assert len(traced) == 1
    assert each(lambda k: k + 1, [], threads=4) == [] and each(lambda k: k + 1, [1, 2], threads=1) == [2, 3]


def _mappings() -> int:
    with open("/proc/self/maps") as f:
        return sum(1 for _ in f)


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


@pytest.mark.slow
def test_thirty_fits_of_different_strips_reuse_their_programs_and_memory_stays_bounded(cotton):
    # coarse strips (8 × 2 elements) keep this quick; the compiled programs are the same kind
    from conftest import compilations

    lengths = np.linspace(0.04, 0.12, 30)
    density, bend = float(cotton.density), float(cotton.bend[0])

    def one(length):
        gamma = density * cj.GRAVITY * length**3 / bend
        result = fitting.fit_joint([("cantilever", elastica_points(length, gamma),
                                     {"length": float(length), "elements": (8, 2)})],
                                   fabric=cotton.replace(bend=cotton.bend * 2), free=("bend",), uncertainty=False)
        assert result.converged, result.message
        return result

    one(lengths[0])
    gc.collect()
    maps0, rss0, programs = _mappings(), _rss_mb(), _evaluate_term.n_programs
    with compilations() as compiled:
        results = [one(length) for length in lengths[1:]]
    gc.collect()
    assert _evaluate_term.n_programs == programs
    assert sum(compiled) < 1.0, f"{len(compiled)} compilations took {sum(compiled):.1f} s"
    assert _mappings() - maps0 < 200
    assert _rss_mb() - rss0 < 200
    # each fit had its own strip, and the coarse mesh's error grows as the strip outgrows
    # the bending length (the clamp's boundary layer gets fewer elements)
    assert [dict(r.terms[0].kwargs)["length"] for r in results] == pytest.approx(list(lengths[1:]))
    errors = np.array([r.values["bend"][0] / bend - 1 for r in results])
    assert np.all(errors > 0) and np.all(np.diff(errors) > 0)


def test_the_discretisation_error_is_estimated_and_in_the_uncertainty(cotton):
    # on 8 elements the strip is 3 % too soft-looking: the estimate must see that
    length, gamma = 0.05, 10.6
    bend = float(cotton.density) * cj.GRAVITY * length**3 / gamma
    start = cotton.replace(bend=jnp.array([2 * bend, 2 * bend]))
    result = fitting.fit("cantilever", elastica_points(length, gamma), fabric=start, free=("bend",),
                         length=length, elements=(8, 2))
    assert result.converged, result.message
    error = result.values["bend"][0] - bend
    estimate = result.discretisation["bend"][0]
    assert 0.01 < error / bend < 0.06
    assert estimate == pytest.approx(error, rel=0.35)
    assert result.stderr["bend"][0] >= abs(estimate)
    assert "discretisation" in result.summary()
    refined = fitting.fit("cantilever", elastica_points(length, gamma), fabric=start, free=("bend",),
                          length=length, elements=(8, 2), discretisation=False)
    assert refined.discretisation["bend"][0] == 0.0
    assert refined.stderr["bend"][0] < result.stderr["bend"][0]


def test_grading_is_checked_and_sized_from_the_bending_length():
    assert lab.cantilever_grading(0.02, 0.025) == 0.0  # no longer than c: evenly spaced
    assert lab.cantilever_grading(0.10, 0.025) == pytest.approx(lab.CANTILEVER_GRADING * np.log(4.0))
    assert lab.cantilever_grading(1.0, 0.01) == lab.MAX_GRADING
    for bad in (-1.0, float("nan"), "steep", 60.0):
        with pytest.raises(ValueError, match="grading"):
            lab.cantilever_scene(0.05, grading=bad)
    with pytest.raises(ValueError, match="grading"):
        lab.cantilever_scene(0.05, mesh="delaunay", grading=1.0)


def test_a_graded_strip_resolves_a_long_strips_clamp_on_the_same_mesh_topology():
    c, length = 0.02, 0.12  # six bending lengths: the strip bends in a layer of about c at the clamp
    bend = 0.2 * cj.GRAVITY * c**3
    fabric = cj.Fabric(density=0.2, stretch=(5000.0, 3000.0), shear=50.0, bend=(bend, bend))
    nodes = np.asarray(lab.heavy_elastica(jnp.asarray((length / c) ** 3), n=2000))
    exact = np.degrees(np.arctan2(nodes[-1, 1], nodes[-1, 0]))
    even = lab.cantilever(fabric, length=length)
    kept = _settle.n_programs
    graded = lab.cantilever(fabric, length=length, grading=lab.cantilever_grading(length, c))
    assert _settle.n_programs == kept  # the grading is data: the same compiled solver
    np.testing.assert_array_equal(even.faces, graded.faces)
    u = np.unique(np.asarray(graded.uv[:, 0]))
    steps = np.diff(u[u >= 0])
    assert np.all(np.diff(steps) > 0) and steps[-1] > 20 * steps[0]  # finest at the clamp
    assert abs(float(lab.chord_angle(even)) - exact) > 0.1
    assert abs(float(lab.chord_angle(graded)) - exact) < 0.03


def test_a_fit_grades_each_strip_for_the_bending_length_its_measurement_shows(cotton):
    from fitting.terms import make_terms, scan_bending_length

    c, length = 0.02, 0.10
    bend = float(cotton.density) * cj.GRAVITY * c**3
    points = elastica_points(length, (length / c) ** 3)
    assert scan_bending_length(points, length) == pytest.approx(c, rel=0.02)  # the exact elastica's
    assert lab.bending_length_from_chord(length, 89.9) != lab.bending_length_from_chord(length, 89.9)  # NaN
    (term,) = make_terms("cantilever", points, {"length": length}, cotton, 5e-4)
    assert dict(term.kwargs)["grading"] == pytest.approx(lab.cantilever_grading(length, c), abs=0.3)
    (chosen,) = make_terms("cantilever", points, {"length": length, "elements": (32, 5)}, cotton, 5e-4)
    assert "grading" not in dict(chosen.kwargs)  # a mesh the user chose is kept
    terms = make_terms("cantilever", fitting.BendingLength(warp=0.02, weft=0.015), {}, cotton, 5e-4)
    assert [dict(t.kwargs)["grading"] for t in terms] == pytest.approx([lab.cantilever_grading(2.0, 1.0)] * 2)
    # the long strip is fitted once, on its graded default mesh, to well within 1 %
    start = cotton.replace(bend=jnp.array([2 * bend, 2 * bend]))
    result = fitting.fit("cantilever", points, fabric=start, free=("bend",), length=length)
    assert result.converged, result.message
    fitted_on = dict(result.terms[0].kwargs)
    assert "elements" not in fitted_on and fitted_on["grading"] == dict(term.kwargs)["grading"]  # not refitted
    assert abs(result.values["bend"][0] / bend - 1) < 0.005
    assert abs(result.discretisation["bend"][0]) < 0.005 * bend
