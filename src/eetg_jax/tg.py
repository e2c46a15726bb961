"""The open-loop foot trajectory generator of the paper, Eq. (1).

A TG genotype is ``x = [swing s, turn t, lift l, y offset, gait]`` (paper Sec. III-A),
stored as a float vector of length 5; the gait gene is a float in ``[0, 4)`` whose floor
is the gait index, so variation operators can treat all five genes alike.

Eq. (1), followed literally: for ``phi in [0, pi]`` the foot is on the ground at height
``h`` and x moves back from ``s`` to ``0`` (this pushes the body forward); for
``phi in [pi, 2 pi]`` z is lifted by ``l * beta2`` and x moves forward from ``0`` to ``s``.
The sentence of the paper calling ``[0, pi]`` "swing" has the labels swapped relative to
the equation; we follow the equation.
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np

F0 = 1.25  # base frequency (Hz), paper Sec. III-A

GAIT_NAMES = ("walk", "trot", "bound", "pronk")
# Phase offsets in cycles, leg order FR FL RR RL (DESIGN.md).
GAIT_PHASES = np.array(
    [
        [0.0, 0.25, 0.5, 0.75],  # walk
        [0.0, 0.5, 0.5, 0.0],  # trot
        [0.0, 0.5, 0.0, 0.5],  # bound
        [0.0, 0.0, 0.0, 0.0],  # pronk
    ],
    dtype=np.float32,
)

PARAM_NAMES = ("swing", "turn", "lift", "y", "gait")
# Genotype bounds; the gait gene's upper bound is open (floor(4) is not a gait).
TG_LOW = np.array([0.0, 0.0, 0.0, -0.05, 0.0], dtype=np.float32)
TG_HIGH = np.array([0.08, 0.15, 0.2, 0.12, 4.0], dtype=np.float32)
GAIT_GENE_MAX = np.float32(4.0 - 1e-3)
GENOTYPE_SIZE = 5


def clip_genotype(x: jax.Array) -> jax.Array:
    """Clips genotypes (..., 5) to the TG ranges (gait gene to [0, 4))."""
    hi = jnp.asarray(TG_HIGH).at[4].set(GAIT_GENE_MAX)
    return jnp.clip(x, jnp.asarray(TG_LOW), hi)


def gait_index(x: jax.Array) -> jax.Array:
    """Gait index (...,) int32 from genotypes (..., 5)."""
    return jnp.clip(jnp.floor(x[..., 4]), 0, 3).astype(jnp.int32)


def phase_offsets(x: jax.Array) -> jax.Array:
    """Initial leg phases phi_{i,0} in radians, shape (..., 4)."""
    return 2.0 * jnp.pi * jnp.asarray(GAIT_PHASES)[gait_index(x)]


def random_genotypes(key: jax.Array, n: int) -> jax.Array:
    """n genotypes drawn uniformly from the TG ranges, shape (n, 5)."""
    u = jax.random.uniform(key, (n, GENOTYPE_SIZE))
    hi = jnp.asarray(TG_HIGH).at[4].set(GAIT_GENE_MAX)
    return jnp.asarray(TG_LOW) + u * (hi - jnp.asarray(TG_LOW))


def foot_targets(x: jax.Array, phi: jax.Array, hip_y: jax.Array, h: float) -> jax.Array:
    """Nominal foot positions in each hip frame, Eq. (1).

    Args:
      x: genotype (5,).
      phi: leg phases (4,) in radians (any real value; wrapped here).
      hip_y: (4,) nominal lateral foot position of each leg in its hip frame
        (signed: + for left legs), before the y offset.
      h: nominal foot height in the hip frame (negative, metres).

    Returns:
      (4, 3) foot targets (x, y, z) in the hip frames, leg order FR FL RR RL.
    """
    s, t, lift, y_off = x[0], x[1], x[2], x[3]
    phi = jnp.mod(phi, 2.0 * jnp.pi)
    beta1 = (jnp.sin(phi + jnp.pi / 2) - 1.0) / 2.0  # in [-1, 0]
    beta2 = (jnp.sin(2.0 * phi + jnp.pi / 2) - 1.0) / 2.0  # in [-1, 0]
    lifted = phi > jnp.pi  # Eq. (1)'s second case: foot in the air
    fx = s * beta1 + s
    side = jnp.sign(hip_y)
    # y offset and turn act mirrored per side: positive = away from the body centre.
    y_delta = hip_y + side * y_off
    fy = jnp.where(lifted, y_delta - side * t * beta2, y_delta)
    fz = jnp.where(lifted, h - lift * beta2, h)
    return jnp.stack([fx, fy, fz], axis=-1)


def advance_phase(phi: jax.Array, f_res: jax.Array, dt: float) -> jax.Array:
    """phi_i <- phi_i + 2 pi (f0 + f_i) dt; frequencies are clipped at zero so a leg
    never runs backwards."""
    freq = jnp.maximum(F0 + f_res, 0.0)
    return jnp.mod(phi + 2.0 * jnp.pi * freq * dt, 2.0 * jnp.pi)


def parse_tg(spec: str) -> np.ndarray:
    """Parses ``swing=0.05,turn=0,lift=0.08,y=0,gait=trot`` into a genotype (5,).

    Missing keys default to 0 (gait to trot). Raises ValueError naming the bad key or
    value and the allowed range.
    """
    values = {"swing": 0.0, "turn": 0.0, "lift": 0.0, "y": 0.0, "gait": 1.0}
    if not isinstance(spec, str):
        raise ValueError(f"TG spec {spec!r} is not a string like swing=0.05,gait=trot")
    seen = set()
    for part in filter(None, (p.strip() for p in spec.split(","))):
        if "=" not in part:
            raise ValueError(
                f"TG spec item {part!r} is not KEY=VALUE (keys: {', '.join(PARAM_NAMES)})"
            )
        k, v = (s.strip() for s in part.split("=", 1))
        if k not in values:
            raise ValueError(f"unknown TG parameter {k!r}; allowed: {', '.join(PARAM_NAMES)}")
        if k in seen:
            raise ValueError(f"TG spec {spec!r} names {k} twice; give each parameter once")
        seen.add(k)
        if k == "gait":
            if v in GAIT_NAMES:
                values[k] = float(GAIT_NAMES.index(v))
            elif re.fullmatch(r"[0-3]", v):
                values[k] = float(v)
            else:
                raise ValueError(f"unknown gait {v!r}; allowed: {', '.join(GAIT_NAMES)} or 0..3")
            continue
        try:
            values[k] = float(v)
        except ValueError:
            raise ValueError(f"TG parameter {k}={v!r} is not a number") from None
        i = PARAM_NAMES.index(k)
        if not TG_LOW[i] - 1e-9 <= values[k] <= TG_HIGH[i] + 1e-9:
            raise ValueError(
                f"TG parameter {k}={values[k]} out of range [{TG_LOW[i]:g}, {TG_HIGH[i]:g}] m"
            )
    return np.array([values[k] for k in PARAM_NAMES], dtype=np.float32)


def format_tg(x) -> str:
    """Inverse of parse_tg, for logs and CLI output."""
    x = np.asarray(x, dtype=np.float64)
    g = GAIT_NAMES[int(np.clip(np.floor(x[4]), 0, 3))]
    return f"swing={x[0]:.4f},turn={x[1]:.4f},lift={x[2]:.4f},y={x[3]:.4f},gait={g}"
