"""Videos of a rollout with MuJoCo's renderer (not jitted), the physics the env's own
(``env.backend``: MJX or MuJoCo C)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import mujoco  # compiled, no type stubs: hence the pyright ignores below
import numpy as np

from eetg_jax._setup import require_gl
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import MODELS_DIR, A1Env, free_ramp
from eetg_jax.rollout import make_rollout


def trajectory(
    env: A1Env, genotype, task, key, cell, policy_fn=None, policy_params=None, num_steps=None
):
    """qpos (T+1, nq) at 60 Hz, done flags (T,) and the world's terrain vector
    (``terrain.terrain_vector``: hfield data and ramp pose): one world
    through ``rollout.make_rollout`` with an observation hook on qpos and done."""
    ro = make_rollout(env, num_steps, policy_fn, observe=lambda s: (s.data.qpos, s.done))
    world = jax.tree.map(lambda a: jnp.asarray(a)[None], (genotype, task, key, cell))  # B = 1
    res = ro(*world, policy_params)
    qpos, done = (np.asarray(a[:, 0]) for a in res.observed)
    hfield = jax.jit(env.spawn)(jnp.asarray(genotype), task, key)[0]  # the world's terrain
    return qpos, done[1:], np.asarray(terrain.terrain_vector(hfield, task))


def trajectories(
    env: A1Env,
    genotypes,
    tasks,
    keys,
    cells,
    policy_fn=None,
    policy_params=None,
    num_steps: int | None = None,
    stride: int = 1,
):
    """A batch of worlds in one jitted rollout, in the env's own physics (MJX or MuJoCo C:
    a run's clips show the engine it was trained in): qpos [B, F, nq] of every
    ``stride``-th control step (F = num_steps // stride + 1), done [B, T] and terrain
    vectors [B, ...] (``terrain.terrain_vector``).
    ``policy_params`` has one set per world (leading axis B) or is None (TGs alone)."""
    ro = make_rollout(
        env,
        num_steps,
        policy_fn,
        params_axis=None if policy_params is None else 0,
        observe=lambda s: (s.data.qpos, s.done),
    )
    res = ro(genotypes, tasks, keys, cells, policy_params)
    qpos, done = (np.swapaxes(np.asarray(a), 0, 1) for a in res.observed)  # (B, T + 1, ...)
    hfield = jax.jit(jax.vmap(env.spawn))(genotypes, tasks, keys)[0]  # the worlds' terrain
    worlds = jax.vmap(terrain.terrain_vector)(hfield, tasks)
    return qpos[:, ::stride], done[:, 1:], np.asarray(worlds)


# ------------------------------------------------------------ the drawn terrain
# The renderer does not draw the heightfield (MuJoCo draws it as triangles between samples:
# risers and beam edges as 4 cm and 2 cm slopes) nor the 0.5 m ramp slab over the empty
# heightfield floor. It draws one mesh, reloaded per world, whose surface is the solid the
# feet collide with (terrain.py "Contact geometry"): each column a flat top at its height
# with vertical walls to its neighbours (the boxes MuJoCo C collides with,
# terrain.column_boxes), a slope's incline the ramp's top face as posed (terrain.ramp_pose),
# filled down to the field's floor (no pit under the slab, no notch at the pad's end). The
# topology is fixed (a quad per column top, per pair of neighbours, per border side); where
# two neighbours are level their wall has no area. tests/test_render.py casts rays at
# MuJoCo C's box model and compares them with the drawn depth.
TEX_PERIOD = 0.2  # m, two checker squares: the floor's 10 cm grid, aligned to x = 0
_XE = np.concatenate([[terrain.X_MIN], (terrain.XS[1:] + terrain.XS[:-1]) / 2, [terrain.X_MAX]])
_YE = np.concatenate([[terrain.Y_MIN], (terrain.YS[1:] + terrain.YS[:-1]) / 2, [terrain.Y_MAX]])
NX, NY = terrain.NX, terrain.NY
# tops, x walls, y walls, the 4 border sides, the ramp's part past the field's end (4)
NUM_QUADS = NX * NY + (NX - 1) * NY + NX * (NY - 1) + 2 * NY + 2 * NX + 4


def _ramp_plane(world: np.ndarray):
    """The ramp's top face from a terrain vector: (x0, x1, z(x)) for a slope world (the
    face spans x0..x1 across the whole field), None where the ramp is parked."""
    pos, quat = world[-terrain.RAMP_SIZE : -4], world[-4:]
    if pos[2] < terrain.RAMP_PARK_Z / 2:
        return None
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, np.asarray(quat, np.float64))
    rot = rot.reshape(3, 3)
    hx, _, hz = terrain.RAMP_HALF
    c, along, n = pos + hz * rot[:, 2], rot[:, 0], rot[:, 2]  # top face centre, axes
    x0, x1 = c[0] - hx * along[0], c[0] + hx * along[0]
    return x0, x1, lambda x: c[2] - n[0] * (np.asarray(x) - c[0]) / n[2]


def _quad(p0, p1, p2, p3, normal, uv):
    """Quads [Q, 4, 3] wound counter-clockwise seen from ``normal`` [Q, 3]; uv picks the two
    coordinates (of x, y, z) that map the texture."""
    p = np.stack(np.broadcast_arrays(p0, p1, p2, p3), -2).reshape(-1, 4, 3)
    n = np.broadcast_to(normal, p.shape[:1] + (3,))
    flip = np.sum(np.cross(p[:, 1] - p[:, 0], p[:, 3] - p[:, 0]) * n, -1) < 0
    p[flip] = p[flip][:, ::-1]
    return p, np.repeat(n[:, None], 4, 1), p[..., list(uv)] / TEX_PERIOD


def terrain_surface(world: np.ndarray):
    """A world's contact surface (terrain vector: ``terrain.terrain_vector``) as NUM_QUADS
    quads: vertices [4Q, 3], normals [4Q, 3], texture coordinates [4Q, 2]."""
    world = np.asarray(world, np.float64)
    h = np.asarray(terrain.from_hfield_data(world[: -terrain.RAMP_SIZE]), np.float64)  # pyright: ignore
    zl, zr = h.copy(), h.copy()  # each column's height at its -x and +x edge
    ramp = _ramp_plane(world)
    x0, x1, z_of = ramp if ramp else (terrain.X_MAX, terrain.X_MAX, None)
    if z_of is not None:  # the incline's columns are empty (NO_COLUMN): the ramp's face
        on = _XE[:-1] >= x0 - 1e-6
        zl[on] = np.maximum(h[on], z_of(_XE[:-1][on])[:, None])
        zr[on] = np.maximum(h[on], z_of(_XE[1:][on])[:, None])
    base, up = terrain.Z_BASE, np.array([0.0, 0.0, 1.0])
    ex, ey = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    X0, X1 = _XE[:-1, None], _XE[1:, None]  # [NX, 1]
    Y0, Y1 = _YE[None, :-1], _YE[None, 1:]  # [1, NY]

    def pt(x, y, z):
        return np.stack(np.broadcast_arrays(x, y, z), -1)

    tops = _quad(
        pt(X0, Y0, zl), pt(X1, Y0, zr), pt(X1, Y1, zr), pt(X0, Y1, zl),
        np.cross(pt(X1 - X0, 0.0 * Y0, zr - zl), ey).reshape(-1, 3), (0, 1),
    )
    xa, xb = zr[:-1], zl[1:]  # the wall at the +x edge of column i: heights either side
    xw = _XE[1:-1, None]
    walls_x = _quad(
        pt(xw, Y0, xa), pt(xw, Y1, xa), pt(xw, Y1, xb), pt(xw, Y0, xb),
        np.where((xa >= xb).reshape(-1, 1), ex, -ex), (1, 2),
    )
    la, ra, lb, rb = zl[:, :-1], zr[:, :-1], zl[:, 1:], zr[:, 1:]
    yw = _YE[None, 1:-1]
    walls_y = _quad(
        pt(X0, yw, la), pt(X1, yw, ra), pt(X1, yw, rb), pt(X0, yw, lb),
        np.where((la + ra >= lb + rb).reshape(-1, 1), ey, -ey), (0, 2),
    )
    sides = []
    for x, z, n in ((_XE[0], zl[0], -ex), (_XE[-1], zr[-1], ex)):  # the field's x ends
        y0, y1 = _YE[:-1], _YE[1:]
        sides.append(_quad(pt(x, y0, z), pt(x, y1, z), pt(x, y1, base), pt(x, y0, base), n, (1, 2)))
    for j, n in ((0, -ey), (-1, ey)):  # its y sides
        y, x0c, x1c = _YE[j], _XE[:-1], _XE[1:]
        sides.append(
            _quad(pt(x0c, y, zl[:, j]), pt(x1c, y, zr[:, j]), pt(x1c, y, base), pt(x0c, y, base), n, (0, 2))
        )
    # the ramp past the field's end (x1 > X_MAX): its top, y sides and end; flat elsewhere
    xa_, xb_ = terrain.X_MAX, max(x1, terrain.X_MAX)
    za, zb = (z_of(xa_), z_of(xb_)) if z_of is not None else (base, base)
    ya, yb = terrain.Y_MIN, terrain.Y_MAX
    ext_n = np.cross([xb_ - xa_, 0.0, zb - za], ey) if xb_ > xa_ else up
    ext = [
        _quad(pt(xa_, ya, za), pt(xb_, ya, zb), pt(xb_, yb, zb), pt(xa_, yb, za), ext_n, (0, 1)),
        _quad(pt(xa_, ya, za), pt(xb_, ya, zb), pt(xb_, ya, base), pt(xa_, ya, base), -ey, (0, 2)),
        _quad(pt(xa_, yb, za), pt(xb_, yb, zb), pt(xb_, yb, base), pt(xa_, yb, base), ey, (0, 2)),
        _quad(pt(xb_, ya, zb), pt(xb_, yb, zb), pt(xb_, yb, base), pt(xb_, ya, base), ex, (1, 2)),
    ]
    parts = [tops, walls_x, walls_y, *sides, *ext]
    verts, normals, uv = (np.concatenate([q[k] for q in parts]) for k in range(3))
    assert verts.shape[0] == NUM_QUADS, verts.shape
    norm = np.linalg.norm(normals, axis=-1, keepdims=True)
    return verts.reshape(-1, 3), (normals / np.maximum(norm, 1e-12)).reshape(-1, 3), uv.reshape(-1, 2)


_FACES = (4 * np.arange(NUM_QUADS)[:, None, None] + np.array([[0, 1, 2], [0, 2, 3]])).reshape(-1, 3)


def render_model(env: A1Env):
    """(MjModel, mesh id) to draw the env's worlds: its scene with the heightfield and the
    ramp hidden (group 3) and the ``terrain_view`` mesh (``load_surface`` gives it a
    world's surface; the same bodies and qpos as ``env.mj_model``)."""
    spec = mujoco.MjSpec.from_file(str(MODELS_DIR / env.config.model_xml))  # pyright: ignore[reportAttributeAccessIssue]
    for name in ("floor", "ramp"):
        spec.geom(name).group = 3  # kept (the env's geom ids), not drawn
    grid = spec.material("grid")
    spec.add_material(
        name="terrain_view", textures=list(grid.textures), texrepeat=[1.0, 1.0],
        reflectance=grid.reflectance,
    )
    # A placeholder of the right size: distinct vertices, so the compiler merges none.
    nv, rng = 4 * NUM_QUADS, np.random.default_rng(0)
    spec.add_mesh(
        name="terrain_view",
        uservert=rng.uniform(-1.0, 1.0, 3 * nv).tolist(),
        userface=_FACES.ravel().tolist(),
        usertexcoord=rng.uniform(0.0, 1.0, 2 * nv).tolist(),
    )
    spec.worldbody.add_geom(
        name="terrain_view", type=mujoco.mjtGeom.mjGEOM_MESH, meshname="terrain_view",  # pyright: ignore[reportAttributeAccessIssue]
        contype=0, conaffinity=0, group=0, material="terrain_view",
    )
    m = spec.compile()
    free_ramp(m)
    g, mesh = m.geom("terrain_view").id, m.mesh("terrain_view").id
    m.geom_pos[g], m.geom_quat[g] = 0.0, [1.0, 0.0, 0.0, 0.0]  # the surface in world frame
    sizes = (m.mesh_vertnum[mesh], m.mesh_normalnum[mesh], m.mesh_texcoordnum[mesh])
    if sizes != (nv, nv, nv) or m.mesh_facenum[mesh] != len(_FACES):
        raise RuntimeError(f"terrain_view mesh compiled to {sizes}; expected {nv} each")
    f = slice(m.mesh_faceadr[mesh], m.mesh_faceadr[mesh] + len(_FACES))
    m.mesh_face[f] = m.mesh_facenormal[f] = m.mesh_facetexcoord[f] = _FACES
    return m, mesh


def load_surface(m, mesh: int, world: np.ndarray) -> None:
    """Writes a world's surface (``terrain_surface``) into ``render_model``'s mesh (upload
    it to a renderer's context with ``mujoco.mjr_uploadMesh``)."""
    verts, normals, uv = terrain_surface(world)
    n = len(verts)
    m.mesh_vert[m.mesh_vertadr[mesh] : m.mesh_vertadr[mesh] + n] = verts
    m.mesh_normal[m.mesh_normaladr[mesh] : m.mesh_normaladr[mesh] + n] = normals
    m.mesh_texcoord[m.mesh_texcoordadr[mesh] : m.mesh_texcoordadr[mesh] + n] = uv


def draw_frames(env: A1Env, qpos, hfield, width: int, height: int) -> list[np.ndarray]:
    """RGB frames [H, W, 3] of one world's qpos sequence [F, nq], the camera following
    the trunk (MuJoCo's renderer; the GL backend must be available)."""
    return list(draw_worlds(env, qpos[None], hfield[None], width, height))[0]


def draw_worlds(env: A1Env, qpos, hfields, width: int, height: int, fast: bool = False):
    """Yields the frames of each world (qpos [B, F, nq], terrain vectors [B, ...]) from
    one renderer of ``render_model``, each world's contact surface uploaded in turn (the
    columns and the posed ramp, ``terrain_surface``). ``fast`` drops shadows, reflections
    and multisampling: about 7x cheaper under software GL (OSMesa)."""
    m, mesh = render_model(env)
    m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
    m.vis.global_.offheight = max(m.vis.global_.offheight, height)
    if fast:
        m.vis.quality.offsamples = 0
    d = mujoco.MjData(m)  # pyright: ignore[reportAttributeAccessIssue]
    cam = mujoco.MjvCamera()  # pyright: ignore[reportAttributeAccessIssue]
    cam.distance, cam.elevation, cam.azimuth = 1.6, -20.0, 135.0
    flags = mujoco.mjtRndFlag  # pyright: ignore[reportAttributeAccessIssue]
    off = (flags.mjRND_SHADOW, flags.mjRND_REFLECTION) if fast else ()
    load_surface(m, mesh, hfields[0])
    with mujoco.Renderer(m, height=height, width=width) as r:
        for i, (qs, world) in enumerate(zip(qpos, hfields, strict=True)):
            if i:  # the first one went up with the renderer's context
                load_surface(m, mesh, world)
                r._gl_context.make_current()  # pyright: ignore[reportOptionalMemberAccess]
                mujoco.mjr_uploadMesh(m, r._mjr_context, mesh)  # pyright: ignore[reportAttributeAccessIssue]
            frames = []
            for q in qs:
                d.qpos[:] = q
                mujoco.mj_kinematics(m, d)  # pyright: ignore[reportAttributeAccessIssue]
                mujoco.mj_camlight(m, d)  # pyright: ignore[reportAttributeAccessIssue]
                cam.lookat[:] = d.qpos[:3]
                r.update_scene(d, camera=cam)
                for flag in off:
                    r.scene.flags[flag] = 0
                frames.append(r.render())
            yield frames


VIDEO_FORMATS = (".mp4", ".gif")
MAX_SIDE = 4096  # pixels; mujoco's offscreen buffer is grown to the frame size


def check_output(out: str, fps: int, width: int, height: int) -> None:
    """ValueError for an output render_rollout cannot write (before any compile)."""
    if Path(out).suffix.lower() not in VIDEO_FORMATS:
        raise ValueError(
            f"--out {out!r}: unknown video format; allowed: {', '.join(VIDEO_FORMATS)}"
        )
    if Path(out).is_dir():
        raise ValueError(f"--out {out!r} is a directory; give a file name ending in .mp4 or .gif")
    if not Path(out).resolve().parent.is_dir():
        raise ValueError(
            f"--out {out!r}: directory {str(Path(out).resolve().parent)!r} does not exist"
        )
    for name, v, lo, hi in (
        ("--fps", fps, 1, 240),
        ("--width", width, 16, MAX_SIDE),
        ("--height", height, 16, MAX_SIDE),
    ):
        if not (isinstance(v, int) and lo <= v <= hi):
            raise ValueError(f"{name} {v!r} out of range; allowed: integers {lo}..{hi}")


def render_rollout(
    env: A1Env,
    genotype,
    tasks,
    key,
    cell,
    out: str,
    fps: int = 30,
    width: int = 480,
    height: int = 360,
    policy_fn=None,
    policy_params: Any = None,
    num_steps: int | None = None,
) -> dict:
    """Writes an MP4 or GIF following the robot (``num_steps`` control steps, default the
    whole episode); returns a small summary."""
    check_output(out, fps, width, height)
    require_gl()  # MUJOCO_GL itself was chosen when eetg_jax was imported (_setup.py)
    import imageio.v2 as imageio

    task = jax.tree.map(lambda a: a[0], tasks)
    qpos, done, hfield = trajectory(
        env, genotype, task, key, cell, policy_fn, policy_params, num_steps
    )
    stride = max(1, round(1.0 / (fps * env.config.ctrl_dt)))
    frames = draw_frames(env, qpos[::stride], hfield, width, height)
    if out.lower().endswith(".gif"):
        # duration: ms per frame (pillow). imageio types ``ims`` as an invariant
        # List[ArrayLike]: a list of arrays is fine
        imageio.mimsave(out, frames, duration=1000.0 / fps, loop=0)  # pyright: ignore
    else:
        imageio.mimsave(out, frames, fps=fps)  # pyright: ignore
    end = int(np.argmax(done)) if done.any() else len(done)
    return {
        "out": out,
        "frames": len(frames),
        "distance_x": float(qpos[end, 0] - qpos[0, 0]),
        "fell": bool(done.any()),
    }
