"""The MJCF A1 against a1_facts.md (MuJoCo C, no JAX)."""

import mujoco
import numpy as np
import pytest
from mujoco import mjx

from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1 import kinematics
from eetg_jax.envs.a1.env import load_mj_model


def _model_data(q):
    m = load_mj_model(EnvConfig())
    d = mujoco.MjData(m)
    d.qpos[:3] = (0, 0, 0.5)
    d.qpos[3:7] = (1, 0, 0, 0)
    d.qpos[7:] = q
    mujoco.mj_forward(m, d)
    return m, d


def test_total_mass_and_trunk():
    m, _ = _model_data(kinematics.STAND_ANGLES)
    assert abs(m.body_subtreemass[1] - 12.453) < 1e-3
    assert abs(m.body_mass[m.body("trunk").id] - 4.713) < 1e-6


def test_hip_positions_and_joint_ranges():
    m, d = _model_data(kinematics.STAND_ANGLES)
    for i, leg in enumerate(("FR", "FL", "RR", "RL")):
        np.testing.assert_allclose(
            d.xpos[m.body(f"{leg}_hip").id] - d.xpos[1], kinematics.HIP_POS[i], atol=1e-6
        )
        assert np.allclose(
            m.jnt_range[m.joint(f"{leg}_calf_joint").id], (-2.69653369433, -0.916297857297)
        )
        assert np.allclose(
            m.jnt_range[m.joint(f"{leg}_hip_joint").id], (-0.802851455917, 0.802851455917)
        )
    assert np.allclose(m.actuator_ctrlrange, [[-33.5, 33.5]] * 12)


def test_foot_at_standing_pose_matches_facts_and_fk():
    m, d = _model_data(kinematics.STAND_ANGLES)
    for i, leg in enumerate(("FR", "FL", "RR", "RL")):
        foot = d.site_xpos[m.site(f"{leg}_foot_site").id] - d.xpos[1]
        expect = kinematics.HIP_POS[i] + np.array([0.0, kinematics.L_HIP[i], -0.2486])
        np.testing.assert_allclose(foot, expect, atol=2e-4)
    np.testing.assert_allclose(
        np.asarray(kinematics.legs_fk(np.asarray(kinematics.STAND_ANGLES)))[:, 2],
        -0.2486,
        atol=2e-4,
    )


def test_only_feet_collide():
    m, _ = _model_data(kinematics.STAND_ANGLES)
    colliding = [
        m.geom(i).name for i in range(m.ngeom) if m.geom_contype[i] or m.geom_conaffinity[i]
    ]
    # the terrain: the heightfield (as columns) and a slope's ramp
    assert sorted(colliding) == sorted(
        ["floor", "ramp", "FR_foot", "FL_foot", "RR_foot", "RL_foot"]
    )


def test_max_contact_points_caps_mjx_contact_slots():
    def slots(n):
        d = mjx.make_data(mjx.put_model(load_mj_model(EnvConfig(max_contact_points=n)), impl="jax"))
        return d._impl.contact.dist.shape[0]

    assert slots(0) == 20  # 4 feet x (4 column contact slots + 1 on the ramp)
    assert slots(8) == 8
    with pytest.raises(ValueError, match="max_contact_points=21"):
        load_mj_model(EnvConfig(max_contact_points=21))


def test_models_dir_is_the_top_level_folder_and_a1_xml_is_its_generators_output(tmp_path):
    """models/a1/ holds the MJCF, its generator and its facts (one copy, the package data)."""
    import importlib.util
    from pathlib import Path

    from eetg_jax.envs.a1.env import MODELS_DIR

    root = Path(__file__).resolve().parents[1]
    assert MODELS_DIR == root / "models" / "a1"
    for name in ("a1.xml", "scene.xml", "make_a1.py", "a1_facts.md"):
        assert (MODELS_DIR / name).is_file(), name
    spec = importlib.util.spec_from_file_location("make_a1", MODELS_DIR / "make_a1.py")
    make_a1 = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_a1)
    make_a1.main(tmp_path / "a1.xml")
    assert (tmp_path / "a1.xml").read_text() == (MODELS_DIR / "a1.xml").read_text()


def test_pyproject_lists_every_package_and_ships_the_models():
    """The package list is explicit (the models/ mapping): a package added under src/ must
    be named there, or a non-editable install would lack it."""
    import tomllib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    tool = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = {
        ".".join(p.parent.relative_to(root / "src").parts)
        for p in (root / "src").rglob("__init__.py")
    }
    assert set(tool["packages"]) == found | {"eetg_jax.models.a1"}
    assert tool["package-dir"]["eetg_jax.models.a1"] == "models/a1"
    assert "*.xml" in tool["package-data"]["eetg_jax.models.a1"]
