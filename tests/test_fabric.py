import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clothjax as cj
from clothjax.fabric import GRAVITY, KES_B, KES_G, KES_W


def test_scalars_broadcast_to_warp_weft_pairs():
    f = cj.Fabric(density=0.2, stretch=1000.0, shear=20.0, bend=1e-5)
    assert f.stretch.shape == (2,) and f.bend.shape == (2,)
    np.testing.assert_allclose(f.bend, [1e-5, 1e-5])
    g = cj.Fabric(density=0.2, stretch=(1000.0, 500.0), shear=20.0, bend=(2e-5, 1e-5))
    np.testing.assert_allclose(g.stretch, [1000.0, 500.0])


@pytest.mark.parametrize("field,value", [
    ("density", 0.0), ("density", -0.1), ("density", np.nan), ("stretch", (1000.0, -1.0)),
    ("shear", np.inf), ("bend", 0.0), ("bend", (1e-5, np.nan)), ("damping", -1.0),
])
def test_bad_values_name_the_field(field, value):
    kw = dict(density=0.2, stretch=1000.0, shear=20.0, bend=1e-5, damping=0.5)
    kw[field] = value
    with pytest.raises(ValueError, match=f"Fabric.{field}"):
        cj.Fabric(**kw)


def test_wrong_shape_is_an_error():
    with pytest.raises(ValueError, match="Fabric.bend"):
        cj.Fabric(density=0.2, stretch=1000.0, shear=20.0, bend=(1e-5, 1e-5, 1e-5))


def test_kes_units():
    f = cj.Fabric.from_kes(B=(0.1, 0.05), G=1.0, W=20.0, EMT=5.0)
    np.testing.assert_allclose(f.bend, [0.1 * 9.80665e-5, 0.05 * 9.80665e-5])
    np.testing.assert_allclose(f.density, 0.2)  # 20 mg/cm² = 0.2 kg/m²
    np.testing.assert_allclose(f.shear, 0.980665 * 180 / np.pi)  # 1 gf/cm/deg in N/m/rad
    np.testing.assert_allclose(f.stretch, 4.903325 * 100 / 0.05)  # 500 gf/cm at 5 %
    np.testing.assert_allclose(KES_B, 9.80665e-5)
    np.testing.assert_allclose(KES_W, 0.01)
    np.testing.assert_allclose(KES_G, 56.1879, rtol=1e-5)
    back = f.to_kes()
    np.testing.assert_allclose(back["B"], [0.1, 0.05])
    np.testing.assert_allclose(back["EMT"], [5.0, 5.0])


def test_cantilever_conversion_round_trip():
    f = cj.Fabric.from_cantilever(bending_length=(0.025, 0.02), gsm=200, stretch=1000.0, shear=20.0)
    np.testing.assert_allclose(f.density, 0.2)
    np.testing.assert_allclose(f.bend, 0.2 * GRAVITY * np.array([0.025, 0.02]) ** 3)
    np.testing.assert_allclose(f.bending_length, [0.025, 0.02])


def test_transforms_pass_through_construction():
    def tip(b):
        return jnp.sum(cj.Fabric(density=0.2, stretch=1000.0, shear=20.0, bend=b).bending_length)

    g = jax.grad(tip)(1e-5)
    np.testing.assert_allclose(g, 2 * (1 / 3) * (1e-5) ** (-2 / 3) / (0.2 * GRAVITY) ** (1 / 3), rtol=1e-10)
    batch = jax.vmap(lambda b: cj.Fabric(density=0.2, stretch=1000.0, shear=20.0, bend=b))(jnp.array([1e-5, 2e-5]))
    assert batch.bend.shape == (2, 2)
    assert jax.jit(lambda f: f.bend.sum())(batch) > 0
    stacked = cj.Fabric.stack([cj.named_fabrics()["cotton"], cj.named_fabrics()["silk"]])
    assert stacked.density.shape == (2,)
