import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj
from clothjax import mesh


@pytest.fixture(scope="module")
def hanging():
    cloth = mesh.rectangle(0.1, 0.1, 0.02)
    held = np.zeros(cloth.n_particles, bool)
    held[0] = True  # pinned at one corner: it swings
    scene = cj.Scene.build(cloth, held=held)
    fabric = cj.Fabric(density=0.2, stretch=200.0, shear=5.0, bend=1e-5, damping=0.0)
    return scene, fabric


def energies(scene, fabric, traj):
    return jax.vmap(lambda x, v: cj.total_energy(scene, fabric, x, v))(traj.positions, traj.velocities)


def test_energy_is_conserved_without_damping(hanging):
    scene, fabric = hanging
    ts = jnp.linspace(0.0, 0.3, 31)
    traj = cj.simulate(scene, fabric, 0.3, dt=1e-4, solver=diffrax.Tsit5(),
                       stepsize_controller=diffrax.PIDController(rtol=1e-9, atol=1e-12),
                       saveat=diffrax.SaveAt(ts=ts))
    e = energies(scene, fabric, traj)
    potential = jax.vmap(lambda x: scene.potential_energy(x, fabric))(traj.positions)
    swing = float(potential.max() - potential.min())
    assert swing > 1e-4  # the cloth really moved
    assert float(e.max() - e.min()) < 1e-8 * swing


def test_symplectic_euler_energy_stays_bounded(hanging):
    scene, fabric = hanging
    dt = 0.5 * float(cj.stable_time_step(scene, fabric))
    traj = cj.simulate(scene, fabric, 0.3, dt=dt, saveat=diffrax.SaveAt(ts=jnp.linspace(0, 0.3, 61)))
    e = energies(scene, fabric, traj)
    potential = jax.vmap(lambda x: scene.potential_energy(x, fabric))(traj.positions)
    assert float(e.max() - e.min()) < 1e-2 * float(potential.max() - potential.min())


def test_damping_dissipates(hanging):
    scene, fabric = hanging
    damped = fabric.replace(damping=5.0)
    dt = 0.5 * float(cj.stable_time_step(scene, damped))
    traj = cj.simulate(scene, damped, 0.5, dt=dt, saveat=diffrax.SaveAt(ts=jnp.linspace(0, 0.5, 11)))
    e = energies(scene, damped, traj)
    assert np.all(np.diff(np.asarray(e)) < 1e-12)


def test_blow_up_is_reported(hanging):
    scene, fabric = hanging
    dt = 20 * float(cj.stable_time_step(scene, fabric))
    with pytest.raises(Exception, match="simulate blew up"):
        cj.simulate(scene, fabric, 0.5, dt=dt).positions.block_until_ready()


def test_provot_limits_elongation(hanging):
    scene, fabric = hanging
    dt = 0.5 * float(cj.stable_time_step(scene, fabric))
    traj = cj.simulate(scene, fabric, 0.3, dt=dt, solver=cj.SymplecticEuler(max_strain=0.001, iterations=8))
    x = traj.positions[-1]
    strain = jnp.linalg.norm(x[scene.edges[:, 1]] - x[scene.edges[:, 0]], axis=1) / scene.edge_rest - 1
    free = cj.simulate(scene, fabric, 0.3, dt=dt).positions[-1]
    strain_free = jnp.linalg.norm(free[scene.edges[:, 1]] - free[scene.edges[:, 0]], axis=1) / scene.edge_rest - 1
    assert float(strain_free.max()) > 0.003  # without the limit the cloth stretches more
    assert float(strain.max()) < 0.0015
    np.testing.assert_allclose(x[0], scene.positions[0])  # the pin did not move


def test_gradient_through_simulation(hanging):
    scene, fabric = hanging
    dt = 0.5 * float(cj.stable_time_step(scene, fabric))

    def lowest(log_bend):
        f = fabric.replace(bend=1e-5 * jnp.exp(log_bend), damping=1.0)
        return jnp.min(cj.simulate(scene, f, 0.05, dt=dt).positions[-1][:, 2])

    g = jax.grad(lowest)(0.0)
    fd = (lowest(1e-4) - lowest(-1e-4)) / 2e-4
    np.testing.assert_allclose(g, fd, rtol=1e-3)


def test_gradient_with_respect_to_density(hanging):
    # the accelerations divide by the masses of the free particles only (held ones are
    # masked, their 1/m never enters the derivative)
    scene, fabric = hanging
    dt = 0.5 * float(cj.stable_time_step(scene, fabric))

    def lowest(log_density):
        f = fabric.replace(density=fabric.density * jnp.exp(log_density), damping=1.0)
        return jnp.min(cj.simulate(scene, f, 0.05, dt=dt).positions[-1][:, 2])

    g = jax.grad(lowest)(0.0)
    fd = (lowest(1e-4) - lowest(-1e-4)) / 2e-4
    assert np.isfinite(g) and abs(g) > 0
    np.testing.assert_allclose(g, fd, rtol=1e-3)
