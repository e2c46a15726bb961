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
  wall or its top edge); equal or lower neighbours give none, and a higher column's
  sides towards columns as high are no walls, so a flat run has no internal edges.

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


FOOT_RADIUS_MAX = 0.02  # m: the A1's foot spheres (models/a1/a1.xml); A1Env checks it


def _reach(radius: float, tick: float) -> int:
    """Columns on each side that a sphere centred in its own column can touch."""
    return int(np.floor(radius / tick)) + 1


def column_contacts(p: jax.Array, r: jax.Array, data: jax.Array, size, ncol: int, nrow: int):
    """(dist (4,), pos (4, 3), normal (4, 3)) in the heightfield frame of a sphere (centre
    ``p``, radius ``r``) and the columns of ``data`` [ncol, nrow] (MJX's layout, heights
    in units of ``size[2]``); the 4 deepest of the own column and its higher neighbours."""
    dx = 2.0 * size[0] / (ncol - 1)
    dy = 2.0 * size[1] / (nrow - 1)
    c0 = jnp.clip(jnp.round((p[0] + size[0]) / dx), 0, ncol - 1).astype(jnp.int32)
    r0 = jnp.clip(jnp.round((p[1] + size[1]) / dy), 0, nrow - 1).astype(jnp.int32)

    def height(c, rr):
        return data[jnp.clip(c, 0, ncol - 1), jnp.clip(rr, 0, nrow - 1)] * size[2]

    top0 = height(c0, r0)
    # the own column: a face contact, normal up
    dist_own = p[2] - r - top0
    pos_own = jnp.stack([p[0], p[1], top0 + 0.5 * dist_own])

    # neighbours: the exact distance to each higher column's box (the reach is static:
    # the terrain's sample steps and the largest foot radius, checked by A1Env)
    kx, ky = _reach(FOOT_RADIUS_MAX, terrain.DX), _reach(FOOT_RADIUS_MAX, terrain.DY)
    dc, dr = np.meshgrid(np.arange(-kx, kx + 1), np.arange(-ky, ky + 1), indexing="ij")
    keep = (dc != 0) | (dr != 0)
    far = 10.0

    def neighbour(a, b):
        c, rr = c0 + a, r0 + b
        valid = (c >= 0) & (c < ncol) & (rr >= 0) & (rr < nrow)
        top = height(c, rr)
        xc, yc = dx * c - size[0], dy * rr - size[1]
        # A side whose neighbour is as high is no wall: the box runs on through it, so a
        # flat run of columns has no internal edges (the owner of the point reports it).
        lo = jnp.stack(
            [
                jnp.where(height(c - 1, rr) >= top, -far, xc - dx / 2),
                jnp.where(height(c, rr - 1) >= top, -far, yc - dy / 2),
                jnp.full_like(top, -size[3]),
            ]
        )
        hi = jnp.stack(
            [
                jnp.where(height(c + 1, rr) >= top, far, xc + dx / 2),
                jnp.where(height(c, rr + 1) >= top, far, yc + dy / 2),
                top,
            ]
        )
        q = jnp.clip(p, lo, hi)  # closest point of the (run of) column(s) to the centre
        owned = (jnp.abs(q[0] - xc) <= dx / 2 + 1e-7) & (jnp.abs(q[1] - yc) <= dy / 2 + 1e-7)
        n, d = math.normalize_with_norm(p - q)
        live = valid & owned & (top > top0 + 1e-6) & (d > 1e-9)
        return jnp.where(live, d - r, 1.0), 0.5 * (q + p - n * r), n

    dist_n, pos_n, n_n = jax.vmap(neighbour)(jnp.asarray(dc[keep]), jnp.asarray(dr[keep]))
    dist = jnp.concatenate([dist_own[None], dist_n])
    pos = jnp.concatenate([pos_own[None], pos_n])
    n = jnp.concatenate([jnp.array([[0.0, 0.0, 1.0]]), n_n])
    _, idx = jax.lax.top_k(-dist, 4)
    return dist[idx], pos[idx], n[idx]


@collider(ncon=4)
def hfield_sphere_columns(h, s, subgrid_size):
    """MJX's (heightfield, sphere) collision function: ``column_contacts`` in the world
    frame, as (dist (4,), pos (4, 3), frame (4, 3, 3))."""
    del subgrid_size  # MJX's prism sub-grid; the column reach is static (column_contacts)
    p = h.mat.T @ (s.pos - h.pos)  # the sphere's centre in the heightfield frame
    dist, pos, n = column_contacts(p, s.size[0], h.data, h.size, h.ncol, h.nrow)
    pos = jax.vmap(lambda x: h.mat @ x + h.pos)(pos)
    n = jax.vmap(lambda x: h.mat @ x)(n)
    return dist, pos, jax.vmap(math.make_frame)(n)


def install() -> None:
    """Makes MJX collide spheres with heightfields through ``hfield_sphere_columns``."""
    collision_driver._COLLISION_FUNC[(GeomType.HFIELD, GeomType.SPHERE)] = hfield_sphere_columns
