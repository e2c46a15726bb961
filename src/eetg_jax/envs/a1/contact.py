"""Foot-terrain contact in MJX: a sphere against the heightfield read as columns.

MJX (like MuJoCo C) collides a sphere with a heightfield through the triangular prisms
between samples, one convex collision per prism. Where a foot overlaps the edge of a
neighbouring prism it gets an extra "ghost" contact whose normal leans by up to ~25
degrees even on flat ground (measured: docs/benchmarks.md, "Contact fidelity"); under
any tangential load (a slope, tilted gravity, a push-off) those normals throw robots that
an exact plane keeps upright. This module replaces MJX's (heightfield, sphere) collision
function with an exact one for this project's terrain, in which every sample is the flat
top of a column (``terrain.column_height``; stairs, squares and beams are piecewise flat,
a slope's incline is the separate ramp box):

- the column under the sphere's centre gives one contact, normal straight up;
- a neighbouring column that is higher gives the exact sphere-box contact with it (its
  wall or its top edge); equal or lower neighbours give none, so no internal edges.

MuJoCo C collides the feet with boxes built from the same columns
(``terrain.column_boxes``), so both engines see the same solid. ``install()`` puts the
function into MJX's collision table (a private dict of mujoco-mjx, pinned in
pyproject.toml); ``tests/test_contact.py`` checks it against closed-form contacts.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax._setup import quiet_optional_backends
from eetg_jax.envs.a1 import terrain

with quiet_optional_backends():
    from mujoco.mjx._src import collision_driver, math
    from mujoco.mjx._src.collision_convex import collider
    from mujoco.mjx._src.types import GeomType


FOOT_RADIUS_MAX = 0.02  # m: the A1's foot spheres (envs/a1/a1.xml); A1Env checks it


def _reach(radius: float, tick: float) -> int:
    """Columns on each side that a sphere centred in its own column can touch."""
    return int(np.floor(radius / tick)) + 1


@collider(ncon=4)
def hfield_sphere_columns(h, s, subgrid_size):
    """Contacts (dist (4,), pos (4, 3), frame (4, 3, 3)) of a sphere with the heightfield
    ``h`` read as columns; the 4 deepest of the own column and its higher neighbours."""
    del subgrid_size  # MJX's prism sub-grid; the column reach is computed below
    # sphere centre in the heightfield frame
    p = h.mat.T @ (s.pos - h.pos)
    r = s.size[0]
    ncol, nrow = h.ncol, h.nrow
    dx = 2.0 * h.size[0] / (ncol - 1)
    dy = 2.0 * h.size[1] / (nrow - 1)
    c0 = jnp.clip(jnp.round((p[0] + h.size[0]) / dx), 0, ncol - 1).astype(jnp.int32)
    r0 = jnp.clip(jnp.round((p[1] + h.size[1]) / dy), 0, nrow - 1).astype(jnp.int32)
    top0 = h.data[c0, r0] * h.size[2]

    # the own column: a face contact, normal up
    dist_own = p[2] - r - top0
    pos_own = jnp.array([p[0], p[1], top0 + 0.5 * dist_own])

    # neighbours: the exact distance to each higher column's box (the reach is static:
    # the terrain's sample steps and the largest foot radius, checked by A1Env)
    kx, ky = _reach(FOOT_RADIUS_MAX, terrain.DX), _reach(FOOT_RADIUS_MAX, terrain.DY)
    dc, dr = np.meshgrid(np.arange(-kx, kx + 1), np.arange(-ky, ky + 1), indexing="ij")
    keep = (dc != 0) | (dr != 0)
    dc, dr = jnp.asarray(dc[keep]), jnp.asarray(dr[keep])

    def neighbour(a, b):
        c, rr = c0 + a, r0 + b
        valid = (c >= 0) & (c < ncol) & (rr >= 0) & (rr < nrow)
        c, rr = jnp.clip(c, 0, ncol - 1), jnp.clip(rr, 0, nrow - 1)
        top = h.data[c, rr] * h.size[2]
        xc, yc = dx * c - h.size[0], dy * rr - h.size[1]
        lo = jnp.array(
            [jnp.maximum(xc - dx / 2, -h.size[0]), jnp.maximum(yc - dy / 2, -h.size[1]), -h.size[3]]
        )
        hi = jnp.array([jnp.minimum(xc + dx / 2, h.size[0]), jnp.minimum(yc + dy / 2, h.size[1]), top])
        q = jnp.clip(p, lo, hi)  # closest point of the column's box to the centre
        n, d = math.normalize_with_norm(p - q)
        dist = jnp.where(valid & (top > top0 + 1e-6) & (d > 1e-9), d - r, 1.0)
        return dist, 0.5 * (q + p - n * r), n

    dist_n, pos_n, n_n = jax.vmap(neighbour)(dc, dr)
    dist = jnp.concatenate([dist_own[None], dist_n])
    pos = jnp.concatenate([pos_own[None], pos_n])
    n = jnp.concatenate([jnp.array([[0.0, 0.0, 1.0]]), n_n])
    _, idx = jax.lax.top_k(-dist, 4)
    dist, pos, n = dist[idx], pos[idx], n[idx]
    # back to the world frame
    pos = jax.vmap(lambda x: h.mat @ x + h.pos)(pos)
    n = jax.vmap(lambda x: h.mat @ x)(n)
    return dist, pos, jax.vmap(math.make_frame)(n)


def install() -> None:
    """Makes MJX collide spheres with heightfields through ``hfield_sphere_columns``."""
    collision_driver._COLLISION_FUNC[(GeomType.HFIELD, GeomType.SPHERE)] = hfield_sphere_columns
