"""Videos of a rollout with MuJoCo's renderer (not jitted; the physics is MJX)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax._setup import require_gl
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.rollout import make_rollout, resolve_backend


def trajectory(
    env: A1Env, genotype, task, key, cell, policy_fn=None, policy_params=None, num_steps=None
):
    """qpos (T+1, nq) at 60 Hz, done flags (T,) and the world's hfield data: one world
    through ``rollout.make_rollout`` with an observation hook on qpos and done."""
    if resolve_backend(env.config) != "mjx":
        raise ValueError(
            "render draws the MJX physics only; env.backend=c is not supported here "
            "(use --set env.backend=mjx, or rollout --set env.backend=c for C numbers)"
        )
    ro = make_rollout(env, num_steps, policy_fn, observe=lambda s: (s.data.qpos, s.done))
    world = jax.tree.map(lambda a: jnp.asarray(a)[None], (genotype, task, key, cell))  # B = 1
    res = ro(*world, policy_params)
    qpos, done = (np.asarray(a[:, 0]) for a in res.observed)
    hfield = jax.jit(env.spawn)(jnp.asarray(genotype), task, key)[0]  # the world's terrain
    return qpos, done[1:], np.asarray(hfield)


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
    import mujoco

    task = jax.tree.map(lambda a: a[0], tasks)
    qpos, done, hfield = trajectory(
        env, genotype, task, key, cell, policy_fn, policy_params, num_steps
    )
    m = env.mj_model
    m.hfield_data[:] = hfield
    m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
    m.vis.global_.offheight = max(m.vis.global_.offheight, height)
    d = mujoco.MjData(m)
    stride = max(1, round(1.0 / (fps * env.config.ctrl_dt)))
    cam = mujoco.MjvCamera()
    cam.distance, cam.elevation, cam.azimuth = 1.6, -20.0, 135.0
    frames = []
    with mujoco.Renderer(m, height=height, width=width) as r:
        for t in range(0, len(qpos), stride):
            d.qpos[:] = qpos[t]
            mujoco.mj_forward(m, d)
            cam.lookat[:] = d.qpos[:3]
            r.update_scene(d, camera=cam)
            frames.append(r.render())
    if out.lower().endswith(".gif"):
        imageio.mimsave(out, frames, duration=1000.0 / fps, loop=0)  # ms per frame (pillow)
    else:
        imageio.mimsave(out, frames, fps=fps)
    end = int(np.argmax(done)) if done.any() else len(done)
    return {
        "out": out,
        "frames": len(frames),
        "distance_x": float(qpos[end, 0] - qpos[0, 0]),
        "fell": bool(done.any()),
    }
