"""Leg IK/FK and the TG of Eq. (1)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax import tg
from eetg_jax.envs.a1 import kinematics


def test_fk_ik_round_trip():
    key = jax.random.key(0)
    lo = jnp.array([-0.6, -0.5, -2.6])
    hi = jnp.array([0.6, 2.0, -1.0])
    q = lo + jax.random.uniform(key, (200, 4, 3)) * (hi - lo)
    l_hip = jnp.asarray(kinematics.L_HIP)
    p = kinematics.foot_position_in_hip_frame(q, l_hip)
    q2 = kinematics.joint_angles_from_foot(p, l_hip)
    p2 = kinematics.foot_position_in_hip_frame(q2, l_hip)
    np.testing.assert_allclose(p2, p, atol=2e-5)


X = np.array([0.06, 0.1, 0.08, 0.02, 1.0], np.float32)  # trot
HIP_Y = jnp.asarray(kinematics.L_HIP)
H = -0.25


def _feet(phi):
    return np.asarray(tg.foot_targets(jnp.asarray(X), jnp.full((4,), phi), HIP_Y, H))


def test_eq1_stance_half_moves_foot_back_on_the_ground():
    f0, f_mid, f_pi = _feet(0.0), _feet(np.pi / 2), _feet(np.pi - 1e-4)
    np.testing.assert_allclose(f0[:, 0], X[0], atol=1e-6)  # x = s at phi = 0
    np.testing.assert_allclose(f_pi[:, 0], 0.0, atol=1e-5)  # x = 0 at phi = pi
    assert np.all(f_mid[:, 0] < f0[:, 0])
    np.testing.assert_allclose(f_mid[:, 2], H)  # on the ground: z = h
    np.testing.assert_allclose(f_mid[:, 1], HIP_Y + np.sign(HIP_Y) * X[3], atol=1e-6)


def test_eq1_lifted_half_raises_foot_by_lift_and_turns_outwards():
    f = _feet(1.5 * np.pi)
    np.testing.assert_allclose(f[:, 2], H + X[2], atol=1e-6)  # peak lift at 3pi/2
    np.testing.assert_allclose(f[:, 0], X[0] / 2, atol=1e-6)
    np.testing.assert_allclose(np.abs(f[:, 1]), np.abs(HIP_Y) + X[3] + X[1], atol=1e-6)


def test_gait_phase_offsets():
    for g in range(len(tg.GAIT_NAMES)):
        x = jnp.array([0, 0, 0, 0, g + 0.5])
        np.testing.assert_allclose(tg.phase_offsets(x), 2 * np.pi * tg.GAIT_PHASES[g])
    np.testing.assert_allclose(tg.GAIT_PHASES[1], [0, 0.5, 0.5, 0])  # trot: FR+RL, FL+RR


def test_phase_advances_at_f0():
    phi = tg.advance_phase(jnp.zeros(4), jnp.zeros(4), 0.1)
    np.testing.assert_allclose(phi, 2 * np.pi * 1.25 * 0.1, rtol=1e-6)


def test_parse_tg_and_errors():
    x = tg.parse_tg("swing=0.05,turn=0,lift=0.08,y=0,gait=bound")
    np.testing.assert_allclose(x, [0.05, 0, 0.08, 0, 2])
    assert tg.parse_tg(tg.format_tg(x)).tolist() == pytest.approx(x.tolist())
    with pytest.raises(ValueError, match=r"swing=0.5 out of range \[0, 0.08\]"):
        tg.parse_tg("swing=0.5")
    with pytest.raises(ValueError, match="unknown TG parameter 'speed'"):
        tg.parse_tg("speed=1")
    with pytest.raises(ValueError, match="unknown gait 'gallop'"):
        tg.parse_tg("gait=gallop")
