"""Where the time of a batched rollout goes, and what the speed levers buy.

Times, at one batch size, each piece of the per-world pipeline on its own:
  full      make_rollout open loop: TG + IK + 4 x (PD + mjx.step) + reward + obs + termination
  policy    the same with the residual MLP (one parameter vector per world)
  physics   only PD + mjx.step (same model, per-world terrain), no controller or reward
  nocontact physics with contacts disabled: the share of collision + constraint solve
  reset     terrain generation (heights -> hfield data) + IK spawn + mjx.forward
and the levers: substep scan unroll 4, solver iterations 1 (vs 2).

    python experiments/profile_pieces.py --batch 16384 --seconds 1 --json out.json
Run it once more with XLA_FLAGS=--xla_gpu_triton_gemm_any=true to time that flag.
"""

import argparse
import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from eetg_jax import rollout as R
from eetg_jax import tg
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1 import kinematics, terrain
from eetg_jax.envs.a1.env import A1Env, load_mj_model
from eetg_jax.es import ars
from eetg_jax.networks import make_policy_network
from eetg_jax.scoring import policy_fn
from eetg_jax.utils import machine


def timed(fn, *args, repeats=3):
    t0 = time.time()
    jax.block_until_ready(fn(*args))
    compile_s = time.time() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.time()
        jax.block_until_ready(fn(*args))
        best = min(best, time.time() - t0)
    return compile_s, best


def batch_inputs(batch, seed=0):
    key = jax.random.key(seed)
    cells = jax.random.randint(key, (batch,), 0, terrain.NUM_CELLS, dtype=jnp.int32)
    tasks, keys = R.cell_batch(cells, jax.random.fold_in(key, 1), noise=True)
    x = jnp.tile(jnp.asarray(tg.parse_tg("swing=0.04,lift=0.04,gait=trot")), (batch, 1))
    return x, tasks, keys, cells


def physics_only(env: A1Env, steps: int, mjx_model=None):
    """PD toward the standing pose + mjx.step, per-world hfield; nothing else."""
    kp, kd = jnp.tile(jnp.asarray(env.config.kp), 4), jnp.tile(jnp.asarray(env.config.kd), 4)
    q_target = jnp.asarray(kinematics.STAND_ANGLES)

    def one(state0):
        model = env._model(state0.hfield, state0.task)
        if mjx_model is not None:  # e.g. contacts off: that model, with this world's terrain
            model = mjx_model.replace(
                hfield_data=model.hfield_data, geom_pos=model.geom_pos, geom_quat=model.geom_quat
            )

        def body(d, _):
            tau = kp * (q_target - d.qpos[7:]) - kd * d.qvel[6:]
            return mjx.step(model, d.replace(ctrl=tau)), None

        d, _ = jax.lax.scan(body, state0.data, None, length=steps)
        return d.qpos[2]

    return jax.jit(jax.vmap(one))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=1.0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--pieces", default="full,policy,reset,physics,nocontact,unroll4,solver_it1")
    a = ap.parse_args()
    want = set(a.pieces.split(","))
    B, cfg = a.batch, EnvConfig(episode_seconds=a.seconds)
    ctrl_steps = cfg.episode_steps
    phys = B * ctrl_steps * cfg.substeps
    x, tasks, keys, cells = batch_inputs(B)
    rows = {}

    def record(name, fn, *args, steps=phys):
        if name not in want:
            return
        c, t = timed(fn, *args)
        rows[name] = {
            "compile_s": round(c, 1),
            "wall_s": round(t, 4),
            "physics_steps_per_s": round(steps / t),
        }
        print(
            f"{name:>12}: {steps / t:>12,.0f} physics steps/s  ({t:.3f} s, compile {c:.1f} s)",
            flush=True,
        )

    env = A1Env(cfg)
    record("full", R.make_rollout(env), x, tasks, keys, cells)
    net = make_policy_network(env.observation_size, env.action_size)
    params = jax.vmap(net.init)(jax.random.split(jax.random.key(2), B)) * 1.0
    norm = ars.ars_init(
        jax.random.key(0), env.observation_size, net.num_params, ars.ARSConfig()
    ).normalizer
    record(
        "policy",
        R.make_rollout(env, policy_fn=policy_fn(net), params_axis=(0, None)),
        x,
        tasks,
        keys,
        cells,
        (params, norm),
    )
    reset = jax.jit(jax.vmap(env.reset))
    states = reset(x, tasks, keys, cells)
    if "reset" in want:
        c, t = timed(reset, x, tasks, keys, cells)
        rows["reset"] = {
            "compile_s": round(c, 1),
            "wall_s": round(t, 4),
            "share_of_full": round(t / rows["full"]["wall_s"], 4),
        }
        print(
            f"{'reset':>12}: {t:.4f} s per batch "
            f"({100 * t / rows['full']['wall_s']:.2f} % of a full episode)",
            flush=True,
        )
    record("physics", physics_only(env, ctrl_steps * cfg.substeps), states)
    # Contacts off needs its own data: data made for the contact model keeps its contact
    # rows in the constraint arrays, and the solver would still iterate over them.
    m_nc = load_mj_model(cfg)
    m_nc.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    mx_nc = mjx.put_model(m_nc, impl="jax")
    d_nc = mjx.make_data(mx_nc)
    states_nc = states.replace(
        data=jax.vmap(lambda d: d_nc.replace(qpos=d.qpos, qvel=d.qvel))(states.data)
    )
    if "nocontact" in want:
        print(
            f"   nocontact: {d_nc._impl.efc_J.shape[0]} constraint rows "
            f"(contact model: {states.data._impl.efc_J.shape[-2]})",
            flush=True,
        )
    record("nocontact", physics_only(env, ctrl_steps * cfg.substeps, mx_nc), states_nc)
    env_u = A1Env(dataclasses.replace(cfg, substep_unroll=4))
    record("unroll4", R.make_rollout(env_u), x, tasks, keys, cells)
    env_i1 = A1Env(dataclasses.replace(cfg, solver_iterations=1))
    record("solver_it1", R.make_rollout(env_i1), x, tasks, keys, cells)
    out = {
        "device": jax.devices()[0].device_kind,
        "machine": machine(),
        "jax": jax.__version__,
        "batch": B,
        "seconds": a.seconds,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "rows": rows,
    }
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
