"""The 4 x 20 environment grid and its heightfield terrain, generated in JAX.

Cell ``c = type * 20 + variant``; type 0 slope (deg), 1 stairs (step height, m),
2 uneven (max square height, m), 3 beam (width, m). Each world's terrain is a pure
function of (type, parameter, key), so a batch of worlds with different cells and noise
is one ``vmap``. Geometry choices the paper leaves open are in docs/environments.md.

Contact geometry (docs/choices.md, "Contact"): the heightfield's samples are read
as flat-topped columns, one per sample (``column_height``), which is exact for the stairs,
uneven squares and beam (all piecewise flat); a slope's incline is one rotated box per
world, the ``ramp`` geom (``ramp_pose``), on which the heightfield keeps only the flat start
pad. Both engines collide the feet with exactly this geometry: MJX through
``envs/a1/contact.py``, MuJoCo C through boxes built from the same columns
(``column_boxes``). MuJoCo's own heightfield collision (prisms between samples) made
ghost contacts with tilted normals on flat ground, and robots flipped on slopes that an
exact plane held (docs/benchmarks.md, "Contact fidelity").
"""

from __future__ import annotations

import re
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

ENV_TYPES = ("slope", "stairs", "uneven", "beam")
NUM_TYPES = 4
NUM_VARIANTS = 20
NUM_CELLS = NUM_TYPES * NUM_VARIANTS
# Parameter range of each type (paper Sec. IV-A): slope deg, stairs m, uneven m, beam m.
PARAM_LOW = np.array([-11.5, -0.1, -0.1, 0.25], dtype=np.float32)
PARAM_HIGH = np.array([11.5, 0.1, 0.1, 0.75], dtype=np.float32)
PARAM_UNITS = ("deg", "m", "m", "m")
# Training / evaluation noise: one cell's width of the parameter (paper Sec. III-B).
CELL_WIDTH = (PARAM_HIGH - PARAM_LOW) / (NUM_VARIANTS - 1)

# Heightfield sample grid (metres). x along the walking direction, y across it.
X_MIN, X_MAX, NX = -1.0, 3.0, 101  # 0.04 m along x
Y_MIN, Y_MAX, NY = -0.8, 0.8, 81  # 0.02 m across (beam edges need the finer step)
DX = (X_MAX - X_MIN) / (NX - 1)
DY = (Y_MAX - Y_MIN) / (NY - 1)
Z_BASE = -1.5  # world z of hfield value 0
Z_RANGE = 2.5  # world z of hfield value 1 is Z_BASE + Z_RANGE
START = (0.0, 0.0)  # robot's initial (x, y)
START_PAD = 0.35  # flat pad |x| <= START_PAD around the start, every type
STAIR_TREAD = 0.3  # m
SQUARE_SIZE = 0.2  # m, uneven terrain squares
BEAM_DROP = 1.0  # m below the beam top

XS = np.linspace(X_MIN, X_MAX, NX, dtype=np.float32)
YS = np.linspace(Y_MIN, Y_MAX, NY, dtype=np.float32)


class EnvTask(NamedTuple):
    """One world's environment: type index and its (possibly noisy) parameter."""

    env_type: jax.Array  # int32 ()
    param: jax.Array  # float32 ()


def cell_param(cell: jax.Array) -> jax.Array:
    """Nominal parameter of grid cell(s)."""
    t, v = cell // NUM_VARIANTS, cell % NUM_VARIANTS
    lo, w = jnp.asarray(PARAM_LOW)[t], jnp.asarray(CELL_WIDTH)[t]
    return lo + v * w


def cell_task(cell: jax.Array, key: jax.Array | None = None, noise: bool = False) -> EnvTask:
    """EnvTask of cell(s), with Gaussian noise of one cell width on the parameter if asked.

    A noisy beam width is kept >= 0.1 m so the beam exists.
    """
    cell = jnp.asarray(cell, jnp.int32)
    t = cell // NUM_VARIANTS
    p = cell_param(cell)
    if noise:
        if key is None:
            raise ValueError("cell_task: noise=True needs a PRNG key, got key=None")
        p = p + jax.random.normal(key, p.shape) * jnp.asarray(CELL_WIDTH)[t]
        p = jnp.where(t == 3, jnp.maximum(p, 0.1), p)
    return EnvTask(t, p.astype(jnp.float32))


def _slope(param, key, X, Y):
    del key, Y
    run = jnp.maximum(X - START_PAD, 0.0)
    return run * jnp.tan(jnp.deg2rad(param))


def _stairs(param, key, X, Y):
    del key, Y
    # First riser at the pad's end; a negative step height makes a descending flight,
    # so the robot starts on top.
    n = jnp.where(X >= START_PAD, jnp.floor((X - START_PAD) / STAIR_TREAD) + 1.0, 0.0)
    return n * param


def square_index(x, y):
    """Index of the uneven-terrain square holding (x, y); the 1e-4 keeps samples that
    sit on a square's edge in one square whatever the float rounding."""
    ix = jnp.floor((x - X_MIN) / SQUARE_SIZE + 1e-4).astype(jnp.int32)
    iy = jnp.floor((y - Y_MIN) / SQUARE_SIZE + 1e-4).astype(jnp.int32)
    return ix, iy


def _uneven(param, key, X, Y):
    # Squares of fixed size with heights U(0, max); max < 0 gives holes.
    ix, iy = square_index(X, Y)
    n = int(np.ceil((X_MAX - X_MIN) / SQUARE_SIZE)) + 1
    m = int(np.ceil((Y_MAX - Y_MIN) / SQUARE_SIZE)) + 1
    u = jax.random.uniform(key, (n, m))
    h = u[ix, iy] * param
    return jnp.where(jnp.abs(X) <= START_PAD, 0.0, h)


def _beam(param, key, X, Y):
    del key, X
    return jnp.where(jnp.abs(Y) <= param / 2.0, 0.0, -BEAM_DROP)


def heights(task: EnvTask, key: jax.Array) -> jax.Array:
    """Terrain heights (NX, NY) in metres at the sample grid XS x YS (a slope's incline
    included: the terrain as a function, for plots and tests; contact uses
    ``contact_heights`` and the ramp)."""
    X, Y = jnp.meshgrid(jnp.asarray(XS), jnp.asarray(YS), indexing="ij")
    branches = [lambda p, k, f=f: f(p, k, X, Y) for f in (_slope, _stairs, _uneven, _beam)]
    return jax.lax.switch(task.env_type, branches, task.param, key).astype(jnp.float32)


# ------------------------------------------------------------------ contact geometry
# A slope's incline starts at the pad's last column edge, flush with the pad.
RAMP_X0 = float(XS[XS <= START_PAD].max() + DX / 2)  # 0.34 m
RAMP_HALF = (1.6, 0.8, 0.25)  # half sizes (m): 3.2 m along the incline, as wide as the field
RAMP_PARK_Z = -10.0  # where the ramp waits, far below everything, in worlds that are no slope
NO_COLUMN = Z_BASE  # column height under a slope's incline (the ramp carries the robot)


def contact_heights(task: EnvTask, key: jax.Array) -> jax.Array:
    """Column heights (NX, NY) the feet collide with: ``heights`` with a slope's incline
    lowered to the heightfield's floor (the ramp geom stands there instead)."""
    h = heights(task, key)
    X = jnp.asarray(XS)[:, None]
    return jnp.where((task.env_type == 0) & (X > RAMP_X0), NO_COLUMN, h).astype(jnp.float32)


def ramp_angle(task: EnvTask) -> jax.Array:
    """The incline (rad) of a slope world; 0 elsewhere."""
    return jnp.where(task.env_type == 0, jnp.deg2rad(task.param), 0.0)


def ramp_pose(task: EnvTask) -> tuple[jax.Array, jax.Array]:
    """(pos (3,), quat (4,)) of the ramp box: its top face starts at (RAMP_X0, 0, 0) and
    rises at the slope's angle; parked at RAMP_PARK_Z in the other worlds."""
    th = ramp_angle(task)
    along = jnp.stack([jnp.cos(th), 0.0 * th, jnp.sin(th)])
    normal = jnp.stack([-jnp.sin(th), 0.0 * th, jnp.cos(th)])
    pos = jnp.array([RAMP_X0, 0.0, 0.0]) + RAMP_HALF[0] * along - RAMP_HALF[2] * normal
    pos = jnp.where(task.env_type == 0, pos, jnp.array([RAMP_X0, 0.0, RAMP_PARK_Z]))
    # a rotation by -th about y takes +x to (cos th, 0, sin th)
    quat = jnp.stack([jnp.cos(th / 2), 0.0 * th, -jnp.sin(th / 2), 0.0 * th])
    return pos.astype(jnp.float32), quat.astype(jnp.float32)


RAMP_SIZE = 7  # a terrain vector is a world's hfield_data, then the ramp's pos (3), quat (4)


def terrain_vector(hfield: jax.Array, task: EnvTask) -> jax.Array:
    """One world's whole contact terrain as a flat vector (what the C backend and the
    renderer load): its hfield_data, then the ramp's pos and quat."""
    pos, quat = ramp_pose(task)
    return jnp.concatenate([hfield, pos, quat])


def load_terrain_vector(m, world: np.ndarray, ramp_geom: int) -> None:
    """Writes a terrain vector into an MjModel: hfield_data and the ramp's pose."""
    m.hfield_data[:] = world[:-RAMP_SIZE]
    m.geom_pos[ramp_geom] = world[-RAMP_SIZE:-4]
    m.geom_quat[ramp_geom] = world[-4:]


def column_index(x, y):
    """(i, j) of the column (sample) under world (x, y): the nearest sample, clipped."""
    i = jnp.clip(jnp.round((x - X_MIN) / DX), 0, NX - 1).astype(jnp.int32)
    j = jnp.clip(jnp.round((y - Y_MIN) / DY), 0, NY - 1).astype(jnp.int32)
    return i, j


def column_height(h: jax.Array, x, y) -> jax.Array:
    """Height of the column under world (x, y) from column heights (NX, NY)."""
    i, j = column_index(x, y)
    return h[i, j]


def ground_height(h: jax.Array, task: EnvTask, x, y) -> jax.Array:
    """The contact surface's height under world (x, y): the column there, or the ramp
    above it (h: ``contact_heights`` of the world, e.g. ``from_hfield_data(hfield)``)."""
    th = ramp_angle(task)
    ramp = jnp.where((task.env_type == 0) & (x > RAMP_X0), (x - RAMP_X0) * jnp.tan(th), -jnp.inf)
    return jnp.maximum(column_height(h, x, y), ramp)


def column_boxes(h: np.ndarray, max_boxes: int) -> np.ndarray:
    """Column heights (NX, NY) -> boxes [max_boxes, 6] (centre x, y, z, half sizes) that
    fill the same solid: each run of equal columns along y is one box, and consecutive x
    rows that are equal share theirs (MuJoCo C has a broadphase, so a few hundred static
    boxes cost little; vectorised numpy run lengths, as the C backend loads terrain per
    world). Unused rows are 1 mm boxes parked at RAMP_PARK_Z (not zero-sized: MuJoCo reads
    a bounding radius of 0 as unbounded). Raises ValueError if the terrain needs more."""
    h = np.asarray(h, np.float32)
    xe = np.concatenate([[X_MIN], (XS[1:] + XS[:-1]) / 2, [X_MAX]])  # column edges
    ye = np.concatenate([[Y_MIN], (YS[1:] + YS[:-1]) / 2, [Y_MAX]])
    new_row = np.concatenate([[True], np.any(h[1:] != h[:-1], axis=1)])
    i0s = np.flatnonzero(new_row)
    i1s = np.append(i0s[1:], NX)
    rows = h[i0s]  # [R, NY]: one per block of equal x rows
    starts = np.concatenate([np.ones((rows.shape[0], 1), bool), rows[:, 1:] != rows[:, :-1]], 1)
    r, j0 = np.nonzero(starts)  # runs along y, row by row (row-major: the boxes' order)
    j1 = np.append(j0[1:], NY)
    j1[np.append(r[1:] != r[:-1], True)] = NY  # a row's last run ends at its edge
    v = rows[r, j0]  # float32, as the box sizes have always been computed
    keep = ~(v <= Z_BASE + 1e-6)  # the heightfield's floor: nothing to stand on
    r, j0, j1, v = r[keep], j0[keep], j1[keep], v[keep]
    x0, x1, y0, y1 = xe[i0s[r]], xe[i1s[r]], ye[j0], ye[j1]
    out = np.stack(
        [
            (x0 + x1) / 2,
            (y0 + y1) / 2,
            ((v + Z_BASE) / 2).astype(np.float64),
            (x1 - x0) / 2,
            (y1 - y0) / 2,
            ((v - Z_BASE) / 2).astype(np.float64),
        ],
        axis=1,
    )
    if len(out) > max_boxes:
        raise ValueError(f"terrain needs {len(out)} boxes; the C model holds {max_boxes}")
    boxes = np.full((max_boxes, 6), 0.001)
    boxes[:, :3] = [0.0, 0.0, RAMP_PARK_Z]
    boxes[: len(out)] = out
    return boxes


def to_hfield_data(h: jax.Array) -> jax.Array:
    """Heights (NX, NY) -> MuJoCo hfield_data (NY * NX,), normalised to [0, 1].

    MuJoCo stores rows along y (``data[r * ncol + c]``, c indexing x).
    """
    return jnp.clip((h - Z_BASE) / Z_RANGE, 0.0, 1.0).T.reshape(-1)


def from_hfield_data(data: jax.Array) -> jax.Array:
    """Heights [NX, NY] (m) back from a world's flat ``hfield_data`` (to_hfield_data's
    inverse, up to its clipping)."""
    return data.reshape(NY, NX).T * Z_RANGE + Z_BASE


def support_top(task: EnvTask) -> jax.Array:
    """Height the trunk must stay above (plus a clearance): the beam top on beams, so a
    robot over the drop counts as fallen; -inf elsewhere."""
    return jnp.where(task.env_type == 3, 0.0, -jnp.inf)


def parse_env(spec: str) -> tuple[int, float, int | None]:
    """Parses ``TYPE:INDEX`` or ``TYPE=VALUE`` into (type, parameter, cell or None).

    Raises ValueError naming the bad part and what is allowed.
    """
    m = re.fullmatch(r"\s*([a-z]+)\s*([:=])\s*(\S+)\s*", spec)
    if not m:
        raise ValueError(
            f"bad environment spec {spec!r}: use TYPE:INDEX (stairs:19) or TYPE=VALUE (slope=-5.0)"
        )
    name, sep, val = m.groups()
    if name not in ENV_TYPES:
        raise ValueError(f"unknown environment type {name!r}; allowed: {', '.join(ENV_TYPES)}")
    t = ENV_TYPES.index(name)
    if sep == ":":
        if not re.fullmatch(r"\d+", val) or not 0 <= int(val) < NUM_VARIANTS:
            raise ValueError(f"bad cell index {val!r} for {name}; allowed: 0..{NUM_VARIANTS - 1}")
        cell = t * NUM_VARIANTS + int(val)
        return t, float(cell_param(jnp.int32(cell))), cell
    try:
        p = float(val)
    except ValueError:
        raise ValueError(f"environment value {val!r} is not a number") from None
    if not PARAM_LOW[t] - 1e-6 <= p <= PARAM_HIGH[t] + 1e-6:
        raise ValueError(
            f"{name}={p} out of range [{PARAM_LOW[t]:g}, {PARAM_HIGH[t]:g}] {PARAM_UNITS[t]}"
        )
    return t, p, None


def spec_task(spec: str, key: jax.Array | None = None, noise: bool = False) -> tuple[EnvTask, int]:
    """(EnvTask, nominal cell) of an environment spec (``parse_env``); ``noise`` adds
    the training/evaluation noise with ``key``. A raw ``TYPE=VALUE`` parameter's nominal
    cell (for the Enc. one-hot) is the type's first cell."""
    env_type, param, cell = parse_env(spec)
    if cell is not None:
        return cell_task(jnp.int32(cell), key, noise=noise), cell
    task = EnvTask(jnp.int32(env_type), jnp.float32(param))
    if noise:
        if key is None:
            raise ValueError("spec_task: noise=True needs a PRNG key, got key=None")
        task = task._replace(param=task.param + jax.random.normal(key) * CELL_WIDTH[env_type])
    return task, env_type * NUM_VARIANTS


def cell_name(cell: int) -> str:
    t, v = divmod(int(cell), NUM_VARIANTS)
    return f"{ENV_TYPES[t]}:{v}"
