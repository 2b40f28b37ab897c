import contextlib
import os
from pathlib import Path

# The tests keep their compiled programs in the project's own cache directory, not the
# user's (set before clothjax is imported, which turns the cache on): test workers and the
# command-line tests' subprocesses share what one of them compiled.
os.environ.setdefault("CLOTHJAX_CACHE", str(Path(__file__).resolve().parents[1] / ".pytest_cache" / "clothjax-jax"))

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid, solve_bvp

import clothjax as cj


@pytest.fixture(scope="session")
def cotton():
    return cj.named_fabrics()["cotton"]


def heavy_elastica_centreline(gamma: float, n: int = 151) -> tuple[np.ndarray, np.ndarray]:
    """(x/L, drop/L) at n points along the heavy elastica, by scipy's solve_bvp."""
    s = np.linspace(0.0, 1.0, 401)
    theta0 = np.minimum(gamma * (1 - (1 - s) ** 3) / 6, 1.5)
    sol = solve_bvp(lambda s, y: np.vstack([y[1], -gamma * (1 - s) * np.cos(y[0])]),
                    lambda a, b: np.array([a[0], b[1]]), s, np.vstack([theta0, np.gradient(theta0, s)]),
                    tol=1e-10, max_nodes=200000)
    assert sol.status == 0, sol.message
    fine = np.linspace(0.0, 1.0, n)
    theta = sol.sol(fine)[0]
    return (cumulative_trapezoid(np.cos(theta), fine, initial=0.0),
            cumulative_trapezoid(np.sin(theta), fine, initial=0.0))


def heavy_elastica_chord_angle(gamma: float) -> float:
    """Chord angle (degrees below the horizontal) of the heavy elastica, by scipy's solve_bvp.

    With θ the downward slope angle and s in units of L: θ'' = −Γ (1 − s) cos θ,
    θ(0) = 0, θ'(1) = 0, Γ = ρ g L³ / B. Started from the small-deflection beam
    θ = Γ (1 − (1 − s)³) / 6 so that the solver stays on the drooping branch.
    """
    s = np.linspace(0.0, 1.0, 401)
    theta0 = np.minimum(gamma * (1 - (1 - s) ** 3) / 6, 1.5)
    guess = np.vstack([theta0, np.gradient(theta0, s)])
    sol = solve_bvp(lambda s, y: np.vstack([y[1], -gamma * (1 - s) * np.cos(y[0])]),
                    lambda a, b: np.array([a[0], b[1]]), s, guess, tol=1e-10, max_nodes=200000)
    assert sol.status == 0, sol.message
    fine = np.linspace(0.0, 1.0, 20001)
    theta = sol.sol(fine)[0]
    assert np.all(theta >= -1e-12) and np.all(theta <= np.pi / 2 + 1e-9)
    x = cumulative_trapezoid(np.cos(theta), fine, initial=0.0)
    drop = cumulative_trapezoid(np.sin(theta), fine, initial=0.0)
    return float(np.degrees(np.arctan2(drop[-1], x[-1])))


def flat(cloth):
    """The flat pattern at z = 0: (N, 3) positions."""
    return jnp.asarray(np.concatenate([cloth.uv, np.zeros((cloth.n_particles, 1))], 1))


def rotation(axis, angle):
    """The rotation matrix about `axis` by `angle` (rad)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


@contextlib.contextmanager
def compilations():
    """Collect the seconds of every XLA compilation inside the block (a list)."""
    from jax import monitoring

    seen = []

    def listen(event, seconds, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            seen.append(seconds)

    monitoring.register_event_duration_secs_listener(listen)
    try:
        yield seen
    finally:
        monitoring.unregister_event_duration_listener(listen)
