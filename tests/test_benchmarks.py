"""The MuJoCo comparison builds the drape it claims to (benchmarks/mujoco_cusick.py)."""

import sys
from pathlib import Path

import numpy as np
import pytest

import clothjax as cj

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import mujoco_cusick  # noqa: E402


def test_shell_has_the_fabric_stretch_and_bending():
    fabric = cj.Fabric(density=0.2, stretch=4000.0, shear=2000.0, bend=1.3e-5)
    t, young = mujoco_cusick.shell(fabric)
    np.testing.assert_allclose(young * t, 4000.0, rtol=1e-12)
    np.testing.assert_allclose(young * t**3 / 12, 1.3e-5, rtol=1e-12)


def test_mujoco_model_has_the_scene_masses_pins_and_start():
    pytest.importorskip("mujoco")
    fabric = cj.Fabric(density=0.2, stretch=4000.0, shear=2000.0, bend=1.3e-5)
    cloth, scene = mujoco_cusick.cusick_geometry(0)
    model, data, free, bodies, _ = mujoco_cusick.mujoco_model(cloth, scene, fabric, 0.02)
    assert len(free) == int((~np.asarray(scene.held)).sum()) == model.nbody - 1
    np.testing.assert_allclose(model.body_mass[bodies], np.asarray(scene.mass(fabric))[free], rtol=1e-12)
    start = cj.lab.cusick_start(cloth, 0.15, 0.09, 0)
    rest = np.c_[np.asarray(cloth.uv), np.zeros(len(cloth.uv))]
    x, steps, _, settled = mujoco_cusick.mujoco_settle(model, data, free, bodies, start, rest, 5.0, max_time=0.0)
    assert steps == 0 and not settled
    np.testing.assert_allclose(x, start, atol=1e-9)  # the held points are at rest, the free ones at the start
