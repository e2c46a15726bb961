"""Videos of a rollout with MuJoCo's renderer (not jitted), the physics the env's own
(``env.backend``: MJX or MuJoCo C)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax._setup import require_gl
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env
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


def draw_frames(env: A1Env, qpos, hfield, width: int, height: int) -> list[np.ndarray]:
    """RGB frames [H, W, 3] of one world's qpos sequence [F, nq], the camera following
    the trunk (MuJoCo's renderer; the GL backend must be available)."""
    return list(draw_worlds(env, qpos[None], hfield[None], width, height))[0]


def draw_worlds(env: A1Env, qpos, hfields, width: int, height: int, fast: bool = False):
    """Yields the frames of each world (qpos [B, F, nq], terrain vectors [B, ...]) from
    one renderer, each world's heightfield uploaded (and ramp posed) in turn. ``fast`` drops
    shadows, reflections and multisampling: about 7x cheaper under software GL (OSMesa)."""
    import mujoco

    m = env.mj_model
    m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
    m.vis.global_.offheight = max(m.vis.global_.offheight, height)
    samples = m.vis.quality.offsamples
    if fast:
        m.vis.quality.offsamples = 0
    d = mujoco.MjData(m)  # pyright: ignore[reportAttributeAccessIssue]
    cam = mujoco.MjvCamera()  # pyright: ignore[reportAttributeAccessIssue]
    cam.distance, cam.elevation, cam.azimuth = 1.6, -20.0, 135.0
    flags = mujoco.mjtRndFlag  # pyright: ignore[reportAttributeAccessIssue]
    off = (flags.mjRND_SHADOW, flags.mjRND_REFLECTION) if fast else ()
    ramp = m.geom("ramp").id
    terrain.load_terrain_vector(m, hfields[0], ramp)
    try:
        with mujoco.Renderer(m, height=height, width=width) as r:
            for i, (qs, hfield) in enumerate(zip(qpos, hfields, strict=True)):
                if i:  # the first one went up with the renderer's context
                    terrain.load_terrain_vector(m, hfield, ramp)
                    r._gl_context.make_current()  # pyright: ignore[reportOptionalMemberAccess]
                    for h in range(m.nhfield):
                        mujoco.mjr_uploadHField(m, r._mjr_context, h)  # pyright: ignore[reportAttributeAccessIssue]
                frames = []
                for q in qs:
                    d.qpos[:] = q
                    mujoco.mj_forward(m, d)  # pyright: ignore[reportAttributeAccessIssue]
                    cam.lookat[:] = d.qpos[:3]
                    r.update_scene(d, camera=cam)
                    for flag in off:
                        r.scene.flags[flag] = 0
                    frames.append(r.render())
                yield frames
    finally:
        m.vis.quality.offsamples = samples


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
