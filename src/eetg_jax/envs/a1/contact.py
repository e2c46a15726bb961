"""Foot-terrain contact in MJX: a sphere against the heightfield's columns as MuJoCo C's
sphere-box collision sees them.

MJX (like MuJoCo C) collides a sphere with a heightfield through the triangular prisms
between samples, one convex collision per prism. Where a foot overlaps the edge of a
neighbouring prism it gets an extra "ghost" contact whose normal leans by up to ~25
degrees even on flat ground (measured: docs/benchmarks.md, "Contact fidelity"). This
project reads every sample as the flat top of a column (``terrain.column_height``), and
MuJoCo C collides the feet with boxes built from those columns (``terrain.column_boxes``:
a run of equal columns along y is one box, consecutive equal x rows share theirs). This
module gives MJX the same contacts, box by box (``tests/test_contact.py`` compares them
with MuJoCo C's, contact by contact):

- every C box that the sphere's horizontal extent reaches is rebuilt from the columns
  around the sphere (the same run rules, read on a small patch: a face beyond the patch
  is more than 6 cm away, where no contact can reach it);
- each box gives MuJoCo's sphere-box contact (``mjraw_SphereBox``): the nearest point of
  the box, or, with the centre inside it, the nearest face (a foot driven into a riser is
  pushed back through the riser, not up by the step height);
- the field stops at its border (the outermost columns are half as wide, as C's boxes
  are), and columns at the heightfield's floor (a slope's incline, where the ramp geom
  stands) are no boxes.

``install()`` puts the function into MJX's collision table (a private dict of mujoco-mjx)
for the project's heightfield only (its grid and size); any other heightfield keeps
MJX's own collision. It refuses a mujoco-mjx other than ``MJX_VERSION`` (pinned in
pyproject.toml), whose private table may have changed.
"""

from __future__ import annotations

import importlib.metadata

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax._setup import quiet_optional_backends
from eetg_jax.envs.a1 import terrain

with quiet_optional_backends():
    from mujoco.mjx._src import collision_driver, math
    from mujoco.mjx._src.collision_convex import collider
    from mujoco.mjx._src.collision_convex import hfield_sphere as _MJX_OWN  # prisms
    from mujoco.mjx._src.types import GeomType


MJX_VERSION = "3.17.0"  # the mujoco-mjx whose private collision table install() edits
FOOT_RADIUS_MAX = 0.02  # m: the A1's foot spheres (models/a1/a1.xml); A1Env checks it
NCON = 4  # contacts per sphere: MJX's own (heightfield, sphere) slot count, kept
# Columns a sphere's horizontal extent (2 r) can overlap: 2 along x, 3 along y. On the
# project's terrains that is at most 4 boxes (a y run is >= 5 columns: the narrowest
# beam), so NCON slots hold every contact; tests/test_contact.py checks C never has more.
WIN_X = int(np.floor(2 * FOOT_RADIUS_MAX / terrain.DX + 1e-6)) + 1
WIN_Y = int(np.floor(2 * FOOT_RADIUS_MAX / terrain.DY + 1e-6)) + 1
# Patch margin read around the window for the boxes' extents: 1 column along x, 2 along
# y, so a face taken as "beyond" is >= 6 cm from the centre.
EXT_X, EXT_Y = 1, 2
FAR = 100.0  # a box face beyond the patch
ABSENT = -1.0  # patch value of a column that is no box (off the field, or at the floor)


def _runs(eq: list, start: int) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """(first, last, open_lo, open_hi) of the run through index ``start`` along a line
    whose neighbours are equal where ``eq[i]`` (i, i + 1); open: it reaches the patch's
    end (the box goes on beyond it)."""
    lo, open_lo = jnp.int32(start), jnp.bool_(True)
    for i in range(start - 1, -1, -1):
        open_lo = open_lo & eq[i]
        lo = jnp.where(open_lo, i, lo)
    hi, open_hi = jnp.int32(start), jnp.bool_(True)
    for i in range(start, len(eq)):
        open_hi = open_hi & eq[i]
        hi = jnp.where(open_hi, i + 1, hi)
    return lo, hi, open_lo, open_hi


def sphere_box(p: jax.Array, r: jax.Array, lo: jax.Array, hi: jax.Array):
    """MuJoCo's sphere-box contact (``mjraw_SphereBox``) for an axis-aligned box [lo, hi]:
    (dist, pos (3,), normal (3,) from the box to the sphere)."""
    q = jnp.clip(p, lo, hi)
    n_out, d = math.normalize_with_norm(p - q)
    # centre inside: out through the nearest face (MuJoCo's order -x, +x, -y, +y, -z, +z)
    faces = jnp.stack([p - lo, hi - p], axis=1).reshape(-1)
    k = jnp.argmin(faces)
    closest = faces[k]
    n_in = jnp.zeros(3).at[k // 2].set(jnp.where(k % 2 == 0, -1.0, 1.0))
    inside = d <= 1e-9
    n = jnp.where(inside, n_in, n_out)
    dist = jnp.where(inside, -closest - r, d - r)
    pos = jnp.where(inside, p - n_in * (r - closest) / 2, p - n_out * (d + r) / 2)
    return dist, pos, n


def column_contacts(p: jax.Array, r: jax.Array, data: jax.Array, size, ncol: int, nrow: int):
    """(dist (NCON,), pos (NCON, 3), normal (NCON, 3)) in the heightfield frame of a sphere
    (centre ``p``, radius ``r`` <= FOOT_RADIUS_MAX) and the column boxes of ``data``
    [ncol, nrow] (MJX's layout, heights in units of ``size[2]``): one sphere-box contact
    per box the sphere reaches, the NCON deepest; dist 1 in unused slots."""
    dx = 2.0 * size[0] / (ncol - 1)
    dy = 2.0 * size[1] / (nrow - 1)
    # the first column the sphere's extent reaches (unclipped: it may be off the field)
    cl = jnp.round((p[0] - r + size[0]) / dx).astype(jnp.int32)
    rl = jnp.round((p[1] - r + size[1]) / dy).astype(jnp.int32)
    ci = cl - EXT_X + jnp.arange(WIN_X + 2 * EXT_X)
    ri = rl - EXT_Y + jnp.arange(WIN_Y + 2 * EXT_Y)
    on = ((ci >= 0) & (ci < ncol))[:, None] & ((ri >= 0) & (ri < nrow))[None, :]
    top = data[jnp.clip(ci, 0, ncol - 1)[:, None], jnp.clip(ri, 0, nrow - 1)[None, :]] * size[2]
    patch = jnp.where(on & (top > 1e-6), top, ABSENT)  # C has no box at the floor
    # C's boxes: runs of equal columns along y, shared by consecutive x rows that are
    # equal (read on the patch's width)
    row_eq = [jnp.all(patch[i] == patch[i + 1]) for i in range(patch.shape[0] - 1)]

    def box(a: int, b: int):
        i0, i1, open0, open1 = _runs(row_eq, a)
        col_eq = [patch[a, j] == patch[a, j + 1] for j in range(patch.shape[1] - 1)]
        j0, j1, openj0, openj1 = _runs(col_eq, b)
        lo = jnp.stack(
            [
                jnp.where(open0, -FAR, jnp.maximum(dx * (ci[i0] - 0.5) - size[0], -size[0])),
                jnp.where(openj0, -FAR, jnp.maximum(dy * (ri[j0] - 0.5) - size[1], -size[1])),
                0.0,  # C's boxes stand on the heightfield's floor
            ]
        )
        hi = jnp.stack(
            [
                jnp.where(open1, FAR, jnp.minimum(dx * (ci[i1] + 0.5) - size[0], size[0])),
                jnp.where(openj1, FAR, jnp.minimum(dy * (ri[j1] + 0.5) - size[1], size[1])),
                patch[a, b],
            ]
        )
        return lo, hi, patch[a, b] > ABSENT

    cands = [box(EXT_X + a, EXT_Y + b) for a in range(WIN_X) for b in range(WIN_Y)]
    dists, poss, ns = [], [], []
    for k, (lo, hi, live) in enumerate(cands):
        # one contact per box: the first candidate column of it reports it
        for lo2, hi2, _ in cands[:k]:
            live = live & ~(jnp.all(lo2 == lo) & jnp.all(hi2 == hi))
        dist, pos, n = sphere_box(p, r, lo, hi)
        dists.append(jnp.where(live, dist, 1.0))
        poss.append(pos)
        ns.append(n)
    dist, pos, n = jnp.stack(dists), jnp.stack(poss), jnp.stack(ns)
    _, idx = jax.lax.top_k(-dist, NCON)
    return dist[idx], pos[idx], n[idx]


@collider(ncon=NCON)
def hfield_sphere_columns(h, s, subgrid_size):
    """MJX's (heightfield, sphere) collision function: ``column_contacts`` in the world
    frame, as (dist (NCON,), pos (NCON, 3), frame (NCON, 3, 3))."""
    del subgrid_size  # MJX's prism sub-grid; the column window is static (column_contacts)
    p = h.mat.T @ (s.pos - h.pos)  # the sphere's centre in the heightfield frame
    dist, pos, n = column_contacts(p, s.size[0], h.data, h.size, h.ncol, h.nrow)
    pos = jax.vmap(lambda x: h.mat @ x + h.pos)(pos)
    n = jax.vmap(lambda x: h.mat @ x)(n)
    return dist, pos, jax.vmap(math.make_frame)(n)


def is_project_hfield(m, hfield_id: int) -> bool:
    """Whether heightfield ``hfield_id`` of model ``m`` (MuJoCo or MJX) is this project's
    terrain grid (terrain.XS x terrain.YS, z range terrain.Z_RANGE)."""
    size = np.asarray(m.hfield_size[hfield_id], np.float64)
    half_x, half_y = (terrain.X_MAX - terrain.X_MIN) / 2, (terrain.Y_MAX - terrain.Y_MIN) / 2
    return (
        int(m.hfield_ncol[hfield_id]) == terrain.NX
        and int(m.hfield_nrow[hfield_id]) == terrain.NY
        and bool(np.allclose(size[:3], [half_x, half_y, terrain.Z_RANGE], rtol=0, atol=1e-6))
    )


_KEY = (GeomType.HFIELD, GeomType.SPHERE)


def _hfield_sphere(m, d, key, geom):
    """The table's entry: the columns on the project's heightfield, MJX's own elsewhere
    (both NCON contacts a pair; the choice is static, from the model)."""
    if is_project_hfield(m, key.data_ids[0]):
        return hfield_sphere_columns(m, d, key, geom)
    return _MJX_OWN(m, d, key, geom)


_hfield_sphere.ncon = NCON  # pyright: ignore[reportFunctionMemberAccess]


def install() -> None:
    """Makes MJX collide spheres with the project's heightfield through
    ``hfield_sphere_columns``. Raises RuntimeError on a mujoco-mjx other than MJX_VERSION
    or a table entry that is not the one this module was written against."""
    found = importlib.metadata.version("mujoco-mjx")
    if found != MJX_VERSION:
        raise RuntimeError(
            f"mujoco-mjx {found} is installed; the column contact (envs/a1/contact.py) "
            f"edits a private table of mujoco-mjx {MJX_VERSION}, the version pinned in "
            f"pyproject.toml. Install mujoco-mjx=={MJX_VERSION}, or check the table and "
            "the parity test (tests/test_contact.py) against the new one and move the pin."
        )
    table = collision_driver._COLLISION_FUNC  # noqa: SLF001
    entry = table.get(_KEY)
    ours = getattr(entry, "__module__", None) == __name__  # installed before (a reload)
    if (entry is not _MJX_OWN and not ours) or getattr(_MJX_OWN, "ncon", None) != NCON:
        raise RuntimeError(
            f"mujoco-mjx {found}: its (heightfield, sphere) collision entry is "
            f"{entry!r}, not MJX's own hfield_sphere with {NCON} contacts a pair that "
            "envs/a1/contact.py replaces"
        )
    table[_KEY] = _hfield_sphere
