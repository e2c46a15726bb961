"""Videos of a rollout with MuJoCo's renderer (not jitted), the physics the env's own
(``env.backend``: MJX or MuJoCo C), the terrain drawn as the solid the feet collide with
(the column boxes and the posed ramp: ``terrain_surface``), not as MuJoCo's heightfield."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import mujoco  # compiled, no type stubs: hence the pyright ignores below
import numpy as np

from eetg_jax._setup import require_gl
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import MODELS_DIR, A1Env
from eetg_jax.rollout import make_rollout
from eetg_jax.rollout_c import MAX_BOXES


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
# MuJoCo draws a heightfield as triangles between its samples: risers and beam edges would
# be 4 cm and 2 cm slopes, and a slope world the 0.5 m ramp slab over the empty
# heightfield floor (a pit, a notch at the pad's end). So the renderer hides the heightfield
# and the ramp and draws one mesh, loaded per world, of the solid the feet collide with
# (terrain.py, "Contact geometry"): the column boxes MuJoCo C collides with
# (``terrain.column_boxes``, the C backend's MAX_BOXES), each a top and four sides, and a
# slope's ramp as posed (``terrain.ramp_pose``: its top face exact), filled down to the
# field's floor. One mesh, not box geoms, so the floor's 10 cm checker is in world coordinates on
# every face (a box's texture starts at its own corner). tests/test_render.py compares the
# drawn depth with rays cast at MuJoCo C's boxes and ramp.
TEX_PERIOD = 0.2  # m, two checker squares: the floor's 10 cm grid, lines at x = 0, 0.1, ...
NUM_QUADS = 5 * MAX_BOXES + 4  # the boxes' tops and sides; the ramp's top, y sides and end
_EX, _EY, _EZ = np.eye(3)


def _ramp_corners(world: np.ndarray) -> np.ndarray | None:
    """The ramp's top face [4, 3] (-x-y, +x-y, +x+y, -x+y corners) from a terrain vector,
    None where the ramp is parked (no slope)."""
    pos, quat = world[-terrain.RAMP_SIZE : -4], world[-4:]
    if pos[2] < terrain.RAMP_PARK_Z / 2:
        return None
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, np.asarray(quat, np.float64))  # pyright: ignore
    rot = rot.reshape(3, 3)
    hx, hy, hz = terrain.RAMP_HALF
    top = pos + hz * rot[:, 2]
    corners = ((-1, -1), (1, -1), (1, 1), (-1, 1))
    return np.array([top + sx * hx * rot[:, 0] + sy * hy * rot[:, 1] for sx, sy in corners])


def _quads(p, normal, uv):
    """Quads p [Q, 4, 3] wound counter-clockwise seen from ``normal`` [Q, 3]: vertices,
    normals [Q, 4, 3] and texture coordinates [Q, 4, 2] (``uv``: the two of x, y, z that
    map the texture)."""
    p = np.array(p, np.float64)
    n = np.broadcast_to(normal, p.shape[:1] + (3,))
    flip = np.sum(np.cross(p[:, 1] - p[:, 0], p[:, 3] - p[:, 0]) * n, -1) < 0
    p[flip] = p[flip][:, ::-1]
    return p, np.repeat(n[:, None], 4, 1), p[..., list(uv)] / TEX_PERIOD


def _box_quads(boxes: np.ndarray):
    """The top and four sides of boxes [N, 6] (centre, half sizes) as quads [5N, 4, 3]."""
    lo, hi = boxes[:, :3] - boxes[:, 3:], boxes[:, :3] + boxes[:, 3:]
    x0, y0, z0 = lo.T
    x1, y1, z1 = hi.T

    def face(*corners):
        return np.stack([np.stack(c, -1) for c in corners], 1)

    faces = [
        (face((x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)), _EZ, (0, 1)),
        (face((x0, y0, z0), (x0, y1, z0), (x0, y1, z1), (x0, y0, z1)), -_EX, (1, 2)),
        (face((x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1)), _EX, (1, 2)),
        (face((x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1)), -_EY, (0, 2)),
        (face((x0, y1, z0), (x1, y1, z0), (x1, y1, z1), (x0, y1, z1)), _EY, (0, 2)),
    ]
    return [_quads(*f) for f in faces]


def _ramp_quads(top: np.ndarray | None):
    """A slope's ramp: its top face, and its y sides and far end down to the field's floor
    (no pit under it; its near end stands against the pad). Degenerate without a ramp."""
    if top is None:
        top = np.zeros((4, 3))
    a, b, c, d = top  # -x-y, +x-y, +x+y, -x+y
    base = terrain.Z_BASE if top.any() else 0.0

    def down(p):
        return np.array([p[0], p[1], base])

    normal = np.cross(b - a, d - a)
    normal = normal if top.any() else _EZ
    return [
        _quads([[a, b, c, d]], normal, (0, 1)),
        _quads([[a, b, down(b), down(a)]], -_EY, (0, 2)),
        _quads([[d, c, down(c), down(d)]], _EY, (0, 2)),
        _quads([[b, c, down(c), down(b)]], _EX, (1, 2)),
    ]


def terrain_surface(world: np.ndarray):
    """A world's contact solid (terrain vector: ``terrain.terrain_vector``) as NUM_QUADS
    quads: vertices [4Q, 3], normals [4Q, 3], texture coordinates [4Q, 2]. Unused boxes
    (parked 1 mm cubes far below) draw nothing anyone sees."""
    world = np.asarray(world, np.float64)
    # numpy in, numpy out (the same arithmetic as the jax.Array it is typed for)
    h = terrain.from_hfield_data(world[: -terrain.RAMP_SIZE])  # pyright: ignore
    boxes = terrain.column_boxes(np.asarray(h), MAX_BOXES)
    parts = _box_quads(boxes) + _ramp_quads(_ramp_corners(world))
    verts, normals, uv = (np.concatenate([q[k] for q in parts]) for k in range(3))
    return verts.reshape(-1, 3), normals.reshape(-1, 3), uv.reshape(-1, 2)


_FACES = (4 * np.arange(NUM_QUADS)[:, None, None] + [[0, 1, 2], [0, 2, 3]]).reshape(-1, 3)


def render_model(env: A1Env):
    """(MjModel, mesh id) to draw the env's worlds: its scene with the heightfield and the
    ramp hidden (group 3) and the ``terrain_view`` mesh (``load_surface`` gives it a
    world's surface; the same bodies and qpos as ``env.mj_model``)."""
    spec = mujoco.MjSpec.from_file(str(MODELS_DIR / env.config.model_xml))  # pyright: ignore
    for name in ("floor", "ramp"):
        spec.geom(name).group = 3  # kept (the env's geom ids), not drawn
    grid = spec.material("grid")
    spec.add_material(
        name="terrain_view",
        textures=list(grid.textures),
        texrepeat=[1.0, 1.0],  # texture coordinates in TEX_PERIOD units (terrain_surface)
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
        name="terrain_view",
        type=mujoco.mjtGeom.mjGEOM_MESH,  # pyright: ignore[reportAttributeAccessIssue]
        meshname="terrain_view",
        contype=0,
        conaffinity=0,
        group=0,
        material="terrain_view",
    )
    m = spec.compile()
    g, mesh = m.geom("terrain_view").id, m.mesh("terrain_view").id
    m.geom_pos[g], m.geom_quat[g] = 0.0, [1.0, 0.0, 0.0, 0.0]  # the surface in world frame
    # bounds that hold every world's surface (the placeholder's were computed at compile)
    m.geom_rbound[g] = 10.0
    m.geom_aabb[g] = [1.0, 0.0, -1.0, 3.0, 1.0, 2.0]  # centre, half sizes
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
                mujoco.mjr_uploadMesh(m, r._mjr_context, mesh)  # pyright: ignore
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
