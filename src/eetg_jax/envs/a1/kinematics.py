"""Analytic A1 leg kinematics in each hip frame (models/a1/a1_facts.md section 6).

Leg order FR FL RR RL; joint angles (abduction, thigh, knee) per leg.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

L_UP = 0.2
L_LOW = 0.2
THIGH_OFFSET = 0.08505
# +1 for left legs (FL, RL), -1 for right legs.
SIDE = np.array([-1.0, 1.0, -1.0, 1.0], dtype=np.float32)
L_HIP = SIDE * THIGH_OFFSET  # (4,)
HIP_POS = np.array(
    [[0.183, -0.047, 0.0], [0.183, 0.047, 0.0], [-0.183, -0.047, 0.0], [-0.183, 0.047, 0.0]],
    dtype=np.float32,
)
STAND_ANGLES = np.tile(np.array([0.0, 0.9, -1.8], dtype=np.float32), 4)


def foot_position_in_hip_frame(q: jnp.ndarray, l_hip: jnp.ndarray) -> jnp.ndarray:
    """FK: joint angles (..., 3) -> foot centre (..., 3) in the hip frame."""
    qa, qh, qk = q[..., 0], q[..., 1], q[..., 2]
    leg = jnp.sqrt(L_UP**2 + L_LOW**2 + 2 * L_UP * L_LOW * jnp.cos(qk))
    phi = qh + qk / 2
    x = -leg * jnp.sin(phi)
    c = leg * jnp.cos(phi)
    y = jnp.cos(qa) * l_hip + jnp.sin(qa) * c
    z = jnp.sin(qa) * l_hip - jnp.cos(qa) * c
    return jnp.stack([x, y, z], axis=-1)


def joint_angles_from_foot(p: jnp.ndarray, l_hip: jnp.ndarray) -> jnp.ndarray:
    """IK: foot centre (..., 3) in the hip frame -> joint angles (..., 3).

    Unreachable targets are clamped to the workspace (arccos/arcsin arguments clipped).
    """
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    cos_k = (x**2 + y**2 + z**2 - l_hip**2 - L_UP**2 - L_LOW**2) / (2 * L_UP * L_LOW)
    qk = -jnp.arccos(jnp.clip(cos_k, -1.0, 1.0))
    leg = jnp.maximum(jnp.sqrt(L_UP**2 + L_LOW**2 + 2 * L_UP * L_LOW * jnp.cos(qk)), 1e-6)
    qh = jnp.arcsin(jnp.clip(-x / leg, -1.0, 1.0)) - qk / 2
    c = leg * jnp.cos(qh + qk / 2)
    qa = jnp.arctan2(c * y + l_hip * z, l_hip * y - c * z)
    return jnp.stack([qa, qh, qk], axis=-1)


def legs_ik(feet_hip: jnp.ndarray) -> jnp.ndarray:
    """(4, 3) foot targets in the hip frames -> (12,) joint targets."""
    return joint_angles_from_foot(feet_hip, jnp.asarray(L_HIP)).reshape(-1)


def legs_fk(q: jnp.ndarray) -> jnp.ndarray:
    """(12,) joint angles -> (4, 3) foot positions in the base frame."""
    return foot_position_in_hip_frame(q.reshape(4, 3), jnp.asarray(L_HIP)) + jnp.asarray(HIP_POS)
