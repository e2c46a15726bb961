"""Where MuJoCo C and MJX part: one world of the parity run, one TG, both engines at one
solver, physics step by physics step.

    python experiments/engine_divergence.py --tg 41 --world 72 --ensemble 64 \\
        --json results/engine_divergence/tg41_beam12.json \\
        --md results/engine_divergence/tg41_beam12.md

The world is one of ``results/contact_parity/c_30x30.json`` (``--parity``): its cell, noisy
parameter and terrain key are drawn again (``rollout.cell_batch`` over the 80 cells x
replications from ``jax.random.key(seed)``, as the parity run drew them) and checked
against the file's fingerprint; the TG is the file's TG of that index. Each engine runs in
its own process (float64 MJX needs ``jax_enable_x64`` before anything is traced):

- ``c``: MuJoCo C (float64) through the C backend's model (column boxes, position
  actuators), stepped here with ``mj_step`` the way the C kernel steps it (the warm start
  rebuilt every control step, the state packed into float32 (hi, lo) pairs every segment)
  from the spawn state and joint targets the C rollout handed to C, so its control steps
  are the C rollout's bit for bit (checked against ``rollout.make_rollout(env,
  observe=...)``); every physics step's qpos, qvel, warm start, foot centres and contacts
  (geoms, ``dist``, normal ``frame[:3]`` from the terrain to the foot, contact force from
  ``mj_contactForce``).
- ``mjx``: MJX (float32) at the same solver: its own episode (its own reset and TG), the
  same per physics step (``data._impl.contact``, forces from
  ``mjx.support.contact_force_dim``); and every physics step again started from C's state
  of that step ("synced": the same pose and velocity in both engines, so a difference there
  is the engines', not the trajectories'). The MJX rollout of the same world is run too
  (its XLA code is compiled apart from this loop's, so it is one more float32 episode).
- ``mjx64``: MJX in float64, from C's spawn state with C's joint targets and on the heights
  of C's boxes, free-running and synced: whether MJX is MuJoCo C's physics once float32
  rounding is gone.

Contacts are those the step's collision found at the state before the step (both engines
collide, then solve, then integrate). The report: the first control step where the
free-running states part by more than each threshold (1e-6 ... 1e-2 in qpos: m, rad,
quaternion units); the contact sets per foot of both engines at the physics step where the
gap first passes ``--part`` (1e-4) and the one before; the synced comparison (contact set
differences, depth / normal errors, the one-step state error against C); and the knife-edge
test: ``--ensemble`` starts of each engine alone with an initial base velocity of std
``--eps`` (m/s; ``spawn_velocity_noise``, drawn from a key per start; the same starts in
every engine: C's and float32 MJX's own rollouts, float64 MJX's batched loop), their fall
fractions and distances, and C's over other perturbation sizes and solver settings
(``SWEEP``).
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path

import numpy as np

FEET = ("FR", "FL", "RR", "RL")
NC = 16  # contact rows kept per physics step
THRESHOLDS = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2)
LIVE_TOL = 1e-4  # m: a contact this shallow may be live in one engine only (tests/test_contact.py)


# ------------------------------------------------------------------ the world
def load_world(a):
    """(genotype (5,) f32, env_type, param f32, key data (2,) uint32, cell) of world
    ``a.world`` of the parity file, drawn again and checked against its fingerprint."""
    import jax
    import jax.numpy as jnp

    from eetg_jax import rollout as R
    from eetg_jax.envs.a1 import terrain

    par = json.loads(Path(a.parity).read_text())
    tg = next(t for t in par["tgs"] if t["index"] == a.tg)
    reps, seed = par["replications"], par["seed"]
    cells = jnp.tile(jnp.arange(terrain.NUM_CELLS, dtype=jnp.int32), reps)
    tasks, keys = R.cell_batch(cells, jax.random.key(seed), noise=True)
    w = a.world
    fp = par["worlds"]
    kd = np.asarray(jax.random.key_data(keys[w]))
    param = np.float32(tasks.param[w])
    assert int(fp["cells"][w]) == int(cells[w]), (fp["cells"][w], int(cells[w]))
    assert kd.tolist() == fp["keys"][w], (kd, fp["keys"][w])
    assert abs(float(param) - fp["param"][w]) < 1e-6, (float(param), fp["param"][w])
    return {
        "tg": tg,
        "genotype": np.asarray(tg["genotype"], np.float32),
        "env_type": int(tasks.env_type[w]),
        "param": param,
        "key": kd.astype(np.uint32),
        "cell": int(cells[w]),
    }


def parity_record(a) -> dict:
    """The parity runs' fall flag and distance of this (TG, world): C and MJX at the
    solver, where a committed file has them."""
    out = {}
    for path in a.parity_files:
        if not Path(path).exists():
            continue
        par = json.loads(Path(path).read_text())
        for run in par["runs"]:
            if run["solver"].split("@")[0] != a.solver:
                continue
            for pt in run["per_tg"]:
                if pt["tg"] == a.tg:
                    out[f"{run['backend']} {run['solver']} ({Path(path).name})"] = {
                        "fell": pt["fell"][a.world],
                        "distance": pt["distance"][a.world],
                    }
    return out


def model_xml(a) -> str:
    """scene.xml, or a copy with the solver's tolerance set (``--tolerance``)."""
    if a.tolerance is None:
        return "scene.xml"
    import mujoco

    from eetg_jax.envs.a1.env import MODELS_DIR

    spec = mujoco.MjSpec.from_file(str(MODELS_DIR / "scene.xml"))  # pyright: ignore[reportAttributeAccessIssue]
    spec.option.tolerance = a.tolerance
    path = Path(tempfile.gettempdir()) / f"eetg-divergence-scene-{a.tolerance:g}.xml"
    path.write_text(spec.to_xml())
    return str(path)


def env_for(a, backend, **kw):
    from eetg_jax.config import EnvConfig
    from eetg_jax.envs.a1.env import A1Env

    it, ls = (int(v) for v in a.solver.split("/"))
    cfg = EnvConfig(
        model_xml=model_xml(a),
        backend=backend,
        c_threads=1,
        solver_iterations=it,
        ls_iterations=ls,
        episode_seconds=a.seconds,
        **kw,
    )
    return A1Env(cfg)


def task_of(w):
    import jax.numpy as jnp

    from eetg_jax.envs.a1 import terrain

    return terrain.EnvTask(jnp.int32(w["env_type"]), jnp.float32(w["param"]))


def key_of(w):
    import jax
    import jax.numpy as jnp

    return jax.random.wrap_key_data(jnp.asarray(w["key"], jnp.uint32))


def fell_fn(env):
    """jitted (qpos, hfield, task) -> fell (the env's own test)."""
    import jax

    def f(qpos, hfield, task):
        s = types.SimpleNamespace(data=types.SimpleNamespace(qpos=qpos), hfield=hfield, task=task)
        return env._fell(s)  # noqa: SLF001

    return jax.jit(f)


def ensemble(env_kw_backend, a, w) -> dict:
    """``a.ensemble`` starts of one engine alone, initial base velocity std ``a.eps`` m/s
    (each start its own key: on a beam the key draws nothing else), through the engine's
    own rollout."""
    import jax
    import jax.numpy as jnp

    from eetg_jax import rollout as R

    if a.ensemble <= 0:
        return {}
    env = env_for(a, env_kw_backend, spawn_velocity_noise=a.eps)
    k = a.ensemble
    g = jnp.tile(jnp.asarray(w["genotype"])[None], (k, 1))
    task = task_of(w)
    tasks = jax.tree.map(lambda t: jnp.tile(t[None], (k,)), task)
    keys = jax.random.split(jax.random.key(1000 + a.world), k)
    cells = jnp.full((k,), w["cell"], jnp.int32)
    t0 = time.time()
    r = R.make_rollout(env)(g, tasks, keys, cells)
    return {
        "eps": a.eps,
        "starts": k,
        "fell": np.asarray(r.fell).astype(int).tolist(),
        "distance": np.round(np.asarray(r.distance_x, np.float64), 4).tolist(),
        "steps": np.asarray(r.steps).tolist(),
        "wall_s": round(time.time() - t0, 1),
    }


# ------------------------------------------------------------------ MuJoCo C
def _pack(x):
    """The C backend's float32 (hi, lo) round trip of a float64 state."""
    hi = x.astype(np.float32)
    lo = (x - hi.astype(np.float64)).astype(np.float32)
    return hi.astype(np.float64) + lo.astype(np.float64)


def c_contacts(m, d, foot_of):
    """(NC, 14) rows: foot, geom (terrain side), dist, normal (3, terrain -> foot), pos (3),
    force (3: normal, tangents, contact frame), box half-size z ... as -1 where unused."""
    import mujoco

    out = np.full((NC, 14), np.nan)
    out[:, 0] = -1
    f6 = np.zeros(6)
    for i in range(min(d.ncon, NC)):
        c = d.contact[i]
        g1, g2 = int(c.geom[0]), int(c.geom[1])
        if g1 in foot_of:
            foot, other, sign = foot_of[g1], g2, -1.0  # MuJoCo's normal: geom1 -> geom2
        elif g2 in foot_of:
            foot, other, sign = foot_of[g2], g1, 1.0
        else:
            continue
        mujoco.mj_contactForce(m, d, i, f6)
        out[i, 0], out[i, 1], out[i, 2] = foot, other, c.dist
        out[i, 3:6] = sign * np.asarray(c.frame[:3])
        out[i, 6:9] = c.pos
        out[i, 9:12] = f6[:3]
        out[i, 12] = m.geom_size[other][2]  # which box: its half height (beam top, drop)
        out[i, 13] = m.geom_pos[other][2] + m.geom_size[other][2]  # its top
    return out


def c_child(a, w) -> dict:
    import jax
    import jax.numpy as jnp

    from eetg_jax import rollout as R
    from eetg_jax import rollout_c as RC
    from eetg_jax.envs.a1 import terrain

    env = env_for(a, "c")
    task, key = task_of(w), key_of(w)
    g = jnp.asarray(w["genotype"])
    tasks1 = jax.tree.map(lambda t: t[None], task)
    cell1 = jnp.asarray([w["cell"]], jnp.int32)
    # the C rollout itself: the reference this loop must reproduce; its joint targets as
    # they crossed into C (the packed rows of rollout_c._physics_call)
    phys = RC.physics_for(env.config)
    seen = []
    step_packed = phys.step_packed

    def spy(x, s):
        seen.append((np.array(x), s))
        return step_packed(x, s)

    phys.step_packed = spy
    ro = R.make_rollout(env, observe=lambda s: {"qpos": s.data.qpos, "qvel": s.data.qvel})
    res = ro(g[None], tasks1, key[None], cell1)
    phys.step_packed = step_packed
    ref_q = np.asarray(res.observed["qpos"][:, 0])
    nq, nv, nu = phys.base.nq, phys.base.nv, phys.base.nu
    off = 2 * nq + 4 * nv
    T = env.config.episode_steps
    targets = np.concatenate([x[0, off : off + s * nu].reshape(s, nu) for x, s in seen])
    # a fallen world is no longer simulated: the rest of the plan (rollout_c._open_loop)
    s0, world, _, _ = RC._initial(env, g[None], tasks1, key[None], cell1)  # noqa: SLF001

    @jax.jit
    def plan(phase):
        z = jnp.zeros((1, env.action_size))

        def body(p, _):
            p, _, _, q_t = jax.vmap(env.control)(g[None], p, z)
            return p, q_t

        return jax.lax.scan(body, phase, None, length=T)[1][:, 0]

    planned = np.asarray(plan(s0.phase))
    rec_plan_gap = float(np.abs(planned[: len(targets)] - targets).max())
    targets = np.concatenate([targets, planned[len(targets) :]]).astype(np.float32)
    # the spawn state as it crossed into C (the rollout's spawn, not one compiled apart)
    x0 = seen[0][0][0].astype(np.float64)
    qpos0 = x0[:nq] + x0[nq : 2 * nq]
    qvel0 = x0[2 * nq : 2 * nq + nv] + x0[2 * nq + nv : 2 * nq + 2 * nv]
    rec_spawn_gap = float(np.abs(qpos0 - np.asarray(s0.data.qpos[0], np.float64)).max())
    world = np.asarray(world[0], np.float64)
    m = copy.deepcopy(phys.base)
    phys._set_terrain(m, world)  # noqa: SLF001
    foot_of = {m.geom(f"{f}_foot").id: i for i, f in enumerate(FEET)}
    rec = c_episode(
        m,
        phys.state_template,
        qpos0,
        qvel0,
        targets,
        env.config.substeps,
        RC.segment_length(T),
        foot_of,
    )
    hfield = jnp.asarray(world[: -terrain.RAMP_SIZE], jnp.float32)
    fell = fell_fn(env)
    k = env.config.substeps
    rec["fell"] = np.array(
        [float(fell(jnp.asarray(q, jnp.float32), hfield, task)) for q in rec["qpos"][::k]]
    )
    alive = int(res.steps[0]) + 1  # the rollout freezes a fallen world; this loop goes on
    rec["same_as_rollout"] = bool(
        np.array_equal(rec["qpos"][::k][:alive].astype(np.float32), ref_q[:alive])
    )
    apart = np.flatnonzero((rec["qpos"][::k][:alive].astype(np.float32) != ref_q[:alive]).any(1))
    rec["rollout_first_apart"] = int(apart[0]) if apart.size else -1
    rec["rollout_fell"] = bool(res.fell[0])
    rec["rollout_distance"] = float(res.distance_x[0])
    rec["rollout_steps"] = int(res.steps[0])
    rec["targets"] = targets
    rec["plan_gap"] = rec_plan_gap  # the same plan and spawn compiled apart: XLA's bits
    rec["spawn_gap"] = rec_spawn_gap
    rec["world"] = world
    rec["box_count"] = int(np.sum(m.geom_pos[phys.boxes][:, 2] > terrain.RAMP_PARK_Z + 1))
    rec["opt"] = json.dumps(model_options(m))
    rec["ensemble"] = json.dumps(ensemble("c", a, w))
    # C against itself: the same starts under other perturbations and solver settings
    sweep = {}
    if a.ensemble > 0:
        for label, kw in SWEEP:
            b = argparse.Namespace(**{**vars(a), **kw})
            e = ensemble("c", b, w)
            sweep[label] = {"fell": int(sum(e["fell"])), "starts": e["starts"]}
    rec["sweep"] = json.dumps(sweep)
    return rec


# C alone on the same world: how much its fall fraction moves with the perturbation's size
# and the solver's stopping (--ensemble starts each)
SWEEP = (
    ("eps 1e-9 m/s", {"eps": 1e-9}),
    ("eps 1e-4 m/s", {"eps": 1e-4}),
    ("eps 1e-2 m/s", {"eps": 1e-2}),
    ("eps 1e-6 m/s, solver tolerance 1e-15", {"tolerance": 1e-15}),
    ("eps 1e-6 m/s, solver 5/10", {"solver": "5/10"}),
)


def c_episode(m, template, qpos0, qvel0, targets, substeps, seg, foot_of) -> dict:
    """The C kernel's loop (c_rollout.c, run_world / step_world) with a record of every
    physics step: qpos, qvel [N + 1], the warm start each step started from [N], its
    contacts [N, NC, 14], the solver's iterations [N] and MuJoCo's warnings."""
    import mujoco

    from eetg_jax import rollout_c as RC

    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d = mujoco.MjData(m)
    nq, nv, dt = m.nq, m.nv, m.opt.timestep
    T = len(targets)
    n = T * substeps
    qpos = np.zeros((n + 1, nq))
    qvel = np.zeros((n + 1, nv))
    warm = np.zeros((n, nv))
    cons = np.zeros((n, NC, 14))
    feet = np.zeros((n, 4, 3))  # foot sphere centres at the state each step started from
    foot_ids = sorted(foot_of, key=foot_of.get)
    iters = np.zeros(n, int)
    warn = np.zeros(n, int)
    q, v, wst = qpos0.copy(), qvel0.copy(), np.zeros(nv)
    qpos[0], qvel[0] = q, v
    step = 0
    for s0 in range(0, T, seg):
        q, v, wst = (_pack(x) if s0 else x for x in (q, v, wst))  # the callback's pairs
        state = np.array(template)
        state[0] = RC.T0
        state[1 : 1 + nq], state[1 + nq : 1 + nq + nv] = q, v
        d.qfrc_applied[:] = 0
        d.xfrc_applied[:] = 0
        prev = v.copy()  # qvel two physics steps back (the warm start's difference)
        for t in range(s0, min(s0 + seg, T)):
            if t == s0:
                mujoco.mj_setState(m, d, state, full)
                d.qacc_warmstart[:] = wst
            else:  # a new call of C_CALL_STEPS: the warm start from the last two steps
                d.qacc_warmstart[:] = (d.qvel - prev) / dt
            for i in range(mujoco.mjtWarning.mjNWARNING):
                d.warning[i].number = 0
            for _ in range(substeps):
                warm[step] = d.qacc_warmstart
                d.ctrl[:] = targets[t].astype(np.float64)
                prev = d.qvel.copy()
                mujoco.mj_step(m, d)
                cons[step] = c_contacts(m, d, foot_of)
                feet[step] = d.geom_xpos[foot_ids]  # mj_step's kinematics: the old state
                iters[step] = d.solver_niter[0]
                warn[step] = sum(d.warning[i].number for i in range(mujoco.mjtWarning.mjNWARNING))
                step += 1
                qpos[step], qvel[step] = d.qpos, d.qvel
        q, v = d.qpos.copy(), d.qvel.copy()
        wst = (d.qvel - prev) / dt
    return {
        "qpos": qpos,
        "qvel": qvel,
        "warm": warm,
        "contacts": cons,
        "iters": iters,
        "warnings": warn,
        "feet": feet,
    }


def model_options(m) -> dict:
    o = m.opt
    return {
        "timestep": float(o.timestep),
        "integrator": int(o.integrator),
        "cone": int(o.cone),
        "impratio": float(o.impratio),
        "noslip_iterations": int(o.noslip_iterations),
        "iterations": int(o.iterations),
        "ls_iterations": int(o.ls_iterations),
        "tolerance": float(o.tolerance),
        "ls_tolerance": float(o.ls_tolerance),
        "solver": int(o.solver),
        "disableflags": int(o.disableflags),
        "enableflags": int(o.enableflags),
        "o_margin": float(o.o_margin),
    }


# ------------------------------------------------------------------ MJX
def mjx_substep(env):
    """jitted (hfield, task, qpos, qvel, warm, q_target) -> (qpos', qvel', warm', contacts
    (rows as c_contacts'), foot centres (4, 3) at the state it started from): one physics
    step of ``env.step``'s substep."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx
    from mujoco.mjx._src import support

    from eetg_jax.envs.a1.env import NQ_BASE

    foot_ids = np.array([env.mj_model.geom(f"{f}_foot").id for f in FEET])

    def f(hfield, task, qpos, qvel, warm, q_target):
        model = env._model(hfield, task)  # noqa: SLF001
        dt = qpos.dtype
        data = env._data0.replace(  # noqa: SLF001
            qpos=qpos, qvel=qvel, qacc_warmstart=warm.astype(dt)
        )
        q, qd = data.qpos[NQ_BASE:], data.qvel[6:]
        tau = env._kp * (q_target - q) - env._kd * qd  # noqa: SLF001
        data = mjx.step(model, data.replace(ctrl=tau.astype(dt)))
        c = data._impl.contact  # noqa: SLF001
        force, idx = support.contact_force_dim(model, data, 3)
        nrow = c.dist.shape[0]
        fz = jnp.zeros((nrow, 3), dt).at[idx].set(force[:, :3])
        g1, g2 = c.geom[:, 0], c.geom[:, 1]
        is1 = jnp.isin(g1, foot_ids)
        foot_g = jnp.where(is1, g1, g2)
        foot = jnp.argmax(foot_g[:, None] == jnp.asarray(foot_ids)[None], axis=1)
        other = jnp.where(is1, g2, g1)
        n = jnp.where(is1[:, None], -c.frame[:, 0], c.frame[:, 0])
        rows = jnp.concatenate(
            [
                foot[:, None].astype(dt),
                other[:, None].astype(dt),
                c.dist[:, None],
                n,
                c.pos,
                fz,
                jnp.full((nrow, 2), jnp.nan, dt),
            ],
            axis=1,
        )
        live = c.dist < 0
        rows = (
            jnp.where(live[:, None], rows, jnp.nan)
            .at[:, 0]
            .set(jnp.where(live, foot, -1).astype(dt))
        )
        order = jnp.argsort(~live)  # live rows first
        rows = rows[order]
        return data.qpos, data.qvel, data.qacc_warmstart, rows, data.geom_xpos[foot_ids]

    return jax.jit(f)


def c_box_tops_data(data: np.ndarray) -> np.ndarray:
    """hfield_data (float64) whose heights are the tops of C's column boxes: the C backend
    builds its boxes from the float32 heights in float32 (``terrain.column_boxes``: centre
    (v + Z_BASE) / 2 plus half height (v - Z_BASE) / 2), so a beam top stored as the float32
    sample 0.6 (5.96e-8 m in float64) is a box top at 0 m; float64 MJX reads the sample as it
    is. With these the float64 run sees C's geometry to float64 rounding."""
    from eetg_jax.envs.a1 import terrain

    v = np.asarray(terrain.from_hfield_data(data), np.float32)  # as column_boxes reads it
    top = ((v + terrain.Z_BASE) / 2).astype(np.float64) + ((v - terrain.Z_BASE) / 2).astype(
        np.float64
    )
    return ((top - terrain.Z_BASE) / terrain.Z_RANGE).T.reshape(-1)


def mjx_child(a, w, cref: dict, x64: bool) -> dict:
    import jax
    import jax.numpy as jnp

    from eetg_jax.envs.a1 import terrain

    env = env_for(a, "mjx")
    ft = jnp.float64 if x64 else jnp.float32
    task = task_of(w)
    g = jnp.asarray(w["genotype"])
    sub = mjx_substep(env)
    k, T = env.config.substeps, env.config.episode_steps
    world = cref["world"]
    hfield = jnp.asarray(world[: -terrain.RAMP_SIZE], jnp.float32)
    if x64:  # the heights C's boxes have (float32 box arithmetic), not the float32 samples'
        hfield = jnp.asarray(c_box_tops_data(world[: -terrain.RAMP_SIZE]), jnp.float64)
    nv = env.mj_model.nv
    if x64:  # C's spawn and C's joint targets
        q, v = (jnp.asarray(cref[x][0], ft) for x in ("qpos", "qvel"))
        wst = jnp.zeros(nv, ft)
        targets = np.asarray(cref["targets"])
    else:  # its own reset and TG, as the MJX rollout computes them
        s = jax.jit(env.reset)(g, task, key_of(w), jnp.int32(w["cell"]))
        assert np.array_equal(np.asarray(s.hfield), np.asarray(hfield)), "terrain differs"
        q, v, wst = s.data.qpos, s.data.qvel, s.data.qacc_warmstart
        control = jax.jit(env.control)
        phase = s.phase
        targets = []
        zero = jnp.zeros(env.action_size)
        for _ in range(T):
            phase, _, _, q_t = control(g, phase, zero)
            targets.append(np.asarray(q_t))
        targets = np.stack(targets)
    n = T * k
    out = {
        "qpos": [np.asarray(q, np.float64)],
        "qvel": [np.asarray(v, np.float64)],
        "contacts": [],
        "feet": [],
    }
    t0 = time.time()
    for i in range(n):
        q, v, wst, rows, feet = sub(hfield, task, q, v, wst, jnp.asarray(targets[i // k], ft))
        out["feet"].append(np.asarray(feet, np.float64))
        out["qpos"].append(np.asarray(q, np.float64))
        out["qvel"].append(np.asarray(v, np.float64))
        out["contacts"].append(np.asarray(rows, np.float64)[:NC])
    out["free_wall_s"] = time.time() - t0
    # synced: each physics step from C's state (C's warm start and joint target)
    sq, sv, sc = [], [], []
    t0 = time.time()
    for i in range(n):
        q, v, _, rows, _ = sub(
            hfield,
            task,
            jnp.asarray(cref["qpos"][i], ft),
            jnp.asarray(cref["qvel"][i], ft),
            jnp.asarray(cref["warm"][i], ft),
            jnp.asarray(cref["targets"][i // k], ft),
        )
        sq.append(np.asarray(q, np.float64))
        sv.append(np.asarray(v, np.float64))
        sc.append(np.asarray(rows, np.float64)[:NC])
    out["sync_wall_s"] = time.time() - t0
    rec = {key: np.asarray(val) for key, val in out.items()}
    rec.update(
        sync_qpos=np.stack(sq), sync_qvel=np.stack(sv), sync_contacts=np.stack(sc), targets=targets
    )
    fell = fell_fn(env)
    rec["fell"] = np.array(
        [float(fell(jnp.asarray(x, jnp.float32), hfield, task)) for x in rec["qpos"][::k]]
    )
    rec["opt"] = json.dumps(
        {
            "cone": int(env.mjx_model.opt.cone),
            "impratio": float(env.mjx_model.opt.impratio),
            "iterations": int(env.mjx_model.opt.iterations),
            "ls_iterations": int(env.mjx_model.opt.ls_iterations),
            "tolerance": float(env.mjx_model.opt.tolerance),
            "solver": int(env.mjx_model.opt.solver),
            "integrator": int(env.mjx_model.opt.integrator),
            "disableflags": int(env.mjx_model.opt.disableflags),
            "dtype": str(np.asarray(q).dtype),
        }
    )
    if not x64:  # the MJX rollout itself: how far this loop's episode is from it
        from eetg_jax import rollout as R

        tasks1 = jax.tree.map(lambda t: t[None], task)
        ro = R.make_rollout(env, observe=lambda s: {"qpos": s.data.qpos})
        res = ro(g[None], tasks1, key_of(w)[None], jnp.asarray([w["cell"]], jnp.int32))
        ref = np.asarray(res.observed["qpos"][:, 0], np.float64)
        gap = np.abs(rec["qpos"][::k][: len(ref)] - ref).max(1)
        rec["rollout"] = json.dumps(
            {
                "fell": bool(res.fell[0]),
                "distance": float(res.distance_x[0]),
                "steps": int(res.steps[0]),
                "first_control_step_apart": first_over(gap, 0.0),
                "first_control_step_over_1e-4": first_over(gap, 1e-4),
            }
        )
    if x64:  # the float32 rollout's code is not float64-clean: this loop, batched
        ens = loop_ensemble(a, w, sub, hfield, task, cref, fell, k) if a.ensemble > 0 else {}
    else:
        ens = ensemble("mjx", a, w)
    rec["ensemble"] = json.dumps(ens)
    return rec


def loop_ensemble(a, w, sub, hfield, task, cref, fell, k) -> dict:
    """``ensemble``'s starts (the same keys, the base velocity drawn in float32 as
    ``A1Env.initial_qvel`` draws it) through ``mjx_substep`` batched, from C's spawn pose
    with C's joint targets; a world's fall ends its episode (its distance: x there)."""
    import jax
    import jax.numpy as jnp

    n = a.ensemble
    keys = jax.random.split(jax.random.key(1000 + a.world), n)
    v0 = jax.vmap(lambda kk: jax.random.normal(jax.random.fold_in(kk, 7), (3,), jnp.float32))(keys)
    v0 = np.asarray(v0 * jnp.float32(a.eps), np.float64)
    q = jnp.tile(jnp.asarray(cref["qpos"][0])[None], (n, 1))
    v = jnp.zeros((n, cref["qvel"].shape[1])).at[:, :3].set(jnp.asarray(v0))
    wst = jnp.zeros_like(v)
    step = jax.jit(jax.vmap(sub, in_axes=(None, None, 0, 0, 0, None)))
    fell_b = jax.jit(jax.vmap(fell, in_axes=(0, None, None)))
    x0 = np.asarray(q[:, 0])
    fell_at = np.full(n, -1)
    x_end = np.zeros(n)
    t0 = time.time()
    for t in range(len(cref["targets"])):
        for _ in range(k):
            q, v, wst, _, _ = step(hfield, task, q, v, wst, jnp.asarray(cref["targets"][t]))
        f = np.asarray(fell_b(jnp.asarray(q, jnp.float32), hfield.astype(jnp.float32), task))
        new = (f > 0.5) & (fell_at < 0)
        x_end[new] = np.asarray(q[:, 0])[new]
        fell_at[new] = t + 1
    live = fell_at < 0
    x_end[live] = np.asarray(q[:, 0])[live]
    return {
        "eps": a.eps,
        "starts": n,
        "fell": (fell_at > 0).astype(int).tolist(),
        "distance": np.round(x_end - x0, 4).tolist(),
        "steps": np.where(live, len(cref["targets"]), fell_at).tolist(),
        "wall_s": round(time.time() - t0, 1),
        "note": "float64 MJX loop from C's spawn pose and joint targets",
    }


# ------------------------------------------------------------------ comparison
def describe(rows) -> list[dict]:
    """Live contacts (dist < 0) of one physics step, per foot, readable."""
    out = []
    for r in rows:
        if r[0] < 0 or not np.isfinite(r[2]) or r[2] >= 0:
            continue
        n = r[3:6]
        kind = (
            "top"
            if n[2] > 0.99
            else f"side {'+' if n[1] > 0 else '-'}y"
            if abs(n[1]) > 0.99
            else f"side {'+' if n[0] > 0 else '-'}x"
            if abs(n[0]) > 0.99
            else "edge"
        )
        out.append(
            {
                "foot": FEET[int(r[0])],
                "kind": kind,
                "dist": float(r[2]),
                "normal": np.round(n, 5).tolist(),
                "pos": np.round(r[6:9], 5).tolist(),
                "force": np.round(r[9:12], 3).tolist(),
            }
        )
    return sorted(out, key=lambda c: (c["foot"], c["dist"]))


def match(c_rows, m_rows) -> dict:
    """C's and MJX's live contacts of one step, foot by foot, paired by normal and depth
    (as tests/test_contact.py's match_contacts): worst depth error, normal angle, normal
    force error, and contacts deeper than LIVE_TOL that the other lacks."""
    depth = angle = force = 0.0
    unmatched = []
    for foot in range(4):
        mine = [r for r in m_rows if r[0] == foot and r[2] < 0]
        for cr in [r for r in c_rows if r[0] == foot and r[2] < 0]:
            best = None
            for j, mr in enumerate(mine):
                cos = np.clip(np.dot(cr[3:6], mr[3:6]), -1, 1)
                ang = float(np.degrees(np.arccos(cos)))
                score = ang + 1e3 * abs(mr[2] - cr[2])
                if best is None or score < best[0]:
                    best = (score, j, ang, abs(mr[2] - cr[2]), abs(mr[9] - cr[9]))
            if best is None:
                if cr[2] < -LIVE_TOL:
                    unmatched.append(("C only", FEET[foot], float(cr[2])))
                continue
            mine.pop(best[1])
            angle, depth, force = max(angle, best[2]), max(depth, best[3]), max(force, best[4])
        unmatched += [("MJX only", FEET[foot], float(r[2])) for r in mine if r[2] < -LIVE_TOL]
    return {"depth": depth, "angle": angle, "force": force, "unmatched": unmatched}


def first_over(gap: np.ndarray, thr: float):
    i = np.flatnonzero(gap > thr)
    return int(i[0]) if i.size else None


def compare(c: dict, m: dict, m64: dict | None, k: int, part_gap: float = 1e-4) -> dict:
    """Free-running and synced comparisons of the engines' records."""
    n = len(c["warm"])
    res = {}
    runs = {"mjx": m} if m64 is None else {"mjx": m, "mjx64": m64}
    for name, r in runs.items():
        gq = np.abs(r["qpos"] - c["qpos"]).max(1)  # [n + 1], index = physics steps done
        gv = np.abs(r["qvel"] - c["qvel"]).max(1)
        firsts = {f"{t:g}": first_over(gq, t) for t in THRESHOLDS}
        part = first_over(gq, part_gap)
        # the synced one-step errors: from C's state, one step, against C's next state
        eq = np.abs(r["sync_qpos"] - c["qpos"][1:]).max(1)
        ev = np.abs(r["sync_qvel"] - c["qvel"][1:]).max(1)
        ms = [match(c["contacts"][i], r["sync_contacts"][i]) for i in range(n)]
        unmatched = [i for i in range(n) if ms[i]["unmatched"]]
        out = {
            "free": {
                "first_physics_step_over": firsts,
                "first_control_step_over": {
                    t: (None if s is None else (s - 1) // k + 1) for t, s in firsts.items()
                },
                "qpos_gap_per_control_step": [float(x) for x in gq[::k]],
                "qvel_gap_per_control_step": [float(x) for x in gv[::k]],
                "fell_step": first_over(r["fell"], 0.5),
            },
            "synced": {
                "qpos_step_error_max": float(eq.max()),
                "qvel_step_error_max": float(ev.max()),
                "qvel_step_error_median": float(np.median(ev)),
                "qvel_step_error_p99": float(np.quantile(ev, 0.99)),
                "worst_qvel_steps": [int(i) for i in np.argsort(-ev)[:5]],
                "contact_steps_unmatched": len(unmatched),
                "first_unmatched": (
                    None
                    if not unmatched
                    else {"physics_step": unmatched[0], "what": ms[unmatched[0]]["unmatched"]}
                ),
                "depth_error_max": float(max(x["depth"] for x in ms)),
                "normal_angle_max_deg": float(max(x["angle"] for x in ms)),
                "normal_force_error_max": float(max(x["force"] for x in ms)),
                "qvel_step_error_per_control_step": [
                    float(ev[i : i + k].max()) for i in range(0, n, k)
                ],
            },
        }
        if part is not None:
            # contacts of the step that parted them (index part - 1: the step from state
            # part - 1 to part) and of the one before, both engines, free-running and synced
            steps = {}
            for s in sorted({max(part - 2, 0), part - 1}):
                steps[str(s)] = {
                    "control_step": s // k,
                    "substep": s % k,
                    # foot centres (m) in C's state and in the engine's own
                    "feet_c": np.round(c["feet"][s], 9).tolist(),
                    f"feet_{name}": np.round(r["feet"][s], 9).tolist(),
                    "qpos_gap_before": float(gq[s]),
                    "qpos_gap_after": float(gq[s + 1]),
                    "c": describe(c["contacts"][s]),
                    name: describe(r["contacts"][s]),
                    f"{name} synced": describe(r["sync_contacts"][s]),
                    "synced match": ms[s],
                    "free match": match(c["contacts"][s], r["contacts"][s]),
                }
            out["at_part"] = steps
        res[name] = out
    return res


def contact_events(c: dict, k: int) -> list[dict]:
    """Per control step, which contacts each foot has in C (kinds), for the timeline."""
    out = []
    for t in range(0, len(c["warm"]), k):
        feet = {}
        for cc in describe(c["contacts"][t]):
            feet.setdefault(cc["foot"], []).append(cc["kind"])
        out.append(feet)
    return out


# ------------------------------------------------------------------ driver
def child_main(a) -> None:
    if a.child == "mjx64":
        import jax

        jax.config.update("jax_enable_x64", True)
    w = load_world_cached(a)
    if a.child == "c":
        rec = c_child(a, w)
    else:
        with np.load(a.c_npz) as z:
            cref = {k: z[k] for k in z.files}
        rec = mjx_child(a, w, cref, a.child == "mjx64")
    from eetg_jax import utils

    rec["machine"] = json.dumps(utils.machine())
    np.savez(a.child_out, **{k: np.asarray(v) for k, v in rec.items()})


def load_world_cached(a):
    """The world, drawn in float32 (a float64 child reads what the C child drew)."""
    if a.world_npz and Path(a.world_npz).exists():
        with np.load(a.world_npz, allow_pickle=True) as z:
            w = {k: z[k] for k in z.files}
        w["tg"] = json.loads(str(w["tg"]))
        w["env_type"], w["cell"] = int(w["env_type"]), int(w["cell"])
        w["param"] = np.float32(w["param"])
        return w
    w = load_world(a)
    if a.world_npz:
        np.savez(a.world_npz, **{k: (json.dumps(v) if k == "tg" else v) for k, v in w.items()})
    return w


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tg", type=int, default=41, help="TG index in the parity file")
    p.add_argument("--world", type=int, default=72, help="world index in the parity file")
    p.add_argument("--parity", default="results/contact_parity/c_30x30.json")
    p.add_argument(
        "--parity-files",
        nargs="*",
        default=["results/contact_parity/c_30x30.json", "results/contact_parity/mjx_cpu_16.json"],
    )
    p.add_argument("--solver", default="30/30")
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument(
        "--tolerance",
        type=float,
        help="both engines' solver tolerance (default: the model's, 1e-8)",
    )
    p.add_argument("--part", type=float, default=1e-4, help="qpos gap that counts as parted")
    p.add_argument("--ensemble", type=int, default=16, help="perturbed starts per engine")
    p.add_argument("--eps", type=float, default=1e-6, help="initial base velocity std (m/s)")
    p.add_argument("--no-x64", action="store_true", help="skip the float64 MJX run")
    p.add_argument("--json")
    p.add_argument("--md")
    p.add_argument("--npz", help="keep the per-step records here (a directory)")
    p.add_argument("--child", choices=("c", "mjx", "mjx64"), help=argparse.SUPPRESS)
    p.add_argument("--child-out", help=argparse.SUPPRESS)
    p.add_argument("--c-npz", help=argparse.SUPPRESS)
    p.add_argument("--world-npz", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        child_main(a)
        return 0
    t_start = time.time()
    recs = {}
    with tempfile.TemporaryDirectory() as tmp:
        keep = Path(a.npz) if a.npz else Path(tmp)
        keep.mkdir(parents=True, exist_ok=True)
        world_npz = str(Path(tmp) / "world.npz")
        base = [
            sys.executable,
            __file__,
            "--tg",
            str(a.tg),
            "--world",
            str(a.world),
            "--parity",
            a.parity,
            "--solver",
            a.solver,
            "--seconds",
            str(a.seconds),
            "--ensemble",
            str(a.ensemble),
            "--eps",
            str(a.eps),
            "--world-npz",
            world_npz,
        ]
        base += [] if a.tolerance is None else ["--tolerance", repr(a.tolerance)]
        kids = ["c", "mjx"] + ([] if a.no_x64 else ["mjx64"])
        for kid in kids:
            out = keep / f"{kid}.npz"
            t0 = time.time()
            cmd = base + ["--child", kid, "--child-out", str(out), "--c-npz", str(keep / "c.npz")]
            subprocess.run(cmd, check=True, env=dict(os.environ))
            print(f"{kid}: {time.time() - t0:.0f} s", flush=True)
            with np.load(out) as z:
                recs[kid] = {k: z[k] for k in z.files}
        with np.load(world_npz, allow_pickle=True) as z:
            tg = json.loads(str(z["tg"]))
            cell, param = int(z["cell"]), float(z["param"])
    c, m = recs["c"], recs["mjx"]
    k = 4
    cmp = compare(c, m, recs.get("mjx64"), k, a.part)
    from eetg_jax.envs.a1 import terrain  # noqa: PLC0415

    result = {
        "command": " ".join(["python", "experiments/" + Path(sys.argv[0]).name] + sys.argv[1:]),
        "date": time.strftime("%Y-%m-%d"),
        "machine": json.loads(str(c["machine"])),
        "world": {
            "parity": a.parity,
            "index": a.world,
            "cell": cell,
            "cell_name": terrain.cell_name(cell),
            "param": param,
            "tg": tg["index"],
            "tg_name": tg["name"],
            "solver": a.solver,
            "seconds": a.seconds,
            "physics_steps": int(len(c["warm"])),
            "c_boxes": int(c["box_count"]),
            "tolerance": a.tolerance,
        },
        "parity_files": parity_record(a),
        "options": {name: json.loads(str(r["opt"])) for name, r in recs.items()},
        "c": {
            "same_as_rollout": bool(c["same_as_rollout"]),
            "rollout_first_apart": int(c["rollout_first_apart"]),
            "rollout_fell": bool(c["rollout_fell"]),
            "rollout_distance": float(c["rollout_distance"]),
            "rollout_steps": int(c["rollout_steps"]),
            "fell_step": first_over(c["fell"], 0.5),
            "solver_iterations_max": int(c["iters"].max()),
            "warnings": int(c["warnings"].sum()),
        },
        "mjx_fell_step": first_over(m["fell"], 0.5),
        "mjx_rollout": json.loads(str(m["rollout"])),
        "targets_max_gap": float(np.abs(m["targets"] - c["targets"]).max()),
        "compare": cmp,
        "c_contacts_per_control_step": contact_events(c, k),
        "ensemble": {name: json.loads(str(r["ensemble"])) for name, r in recs.items()},
        "c_sweep": json.loads(str(c["sweep"])),
        "wall_seconds": round(time.time() - t_start, 1),
    }
    result["loops"] = {}
    for name, r in recs.items():  # each loop's episode: fall step and distance (x at the fall)
        fs = first_over(r["fell"], 0.5)
        x = r["qpos"][::k][-1 if fs is None else fs, 0] - r["qpos"][0, 0]
        result["loops"][name] = {"fell_step": fs, "distance": round(float(x), 4)}
    if "mjx64" in recs:
        result["mjx64_fell_step"] = first_over(recs["mjx64"]["fell"], 0.5)
    text = json.dumps(result, indent=1, default=float)
    print(
        json.dumps(
            {
                k: v
                for k, v in result.items()
                if k not in ("compare", "c_contacts_per_control_step")
            },
            indent=1,
            default=float,
        )
    )
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(text + "\n")
    if a.md:
        Path(a.md).parent.mkdir(parents=True, exist_ok=True)
        Path(a.md).write_text(markdown(result))
        print(markdown(result))
    return 0


def _contacts_md(cs: list[dict]) -> str:
    if not cs:
        return "none"
    return "; ".join(
        f"{c['foot']} {c['kind']} d={c['dist'] * 1e3:.3f} mm n=({c['normal'][0]:.3f}, "
        f"{c['normal'][1]:.3f}, {c['normal'][2]:.3f}) f={c['force'][0]:.1f} N"
        for c in cs
    )


def markdown(r: dict) -> str:
    w = r["world"]
    tol = "" if w.get("tolerance") is None else f", solver tolerance {w['tolerance']:g}"
    lines = [
        f"TG {w['tg']} (`{w['tg_name']}`) on {w['cell_name']} (parity world {w['index']}, "
        f"parameter {w['param']:.4f}), {w['solver']} in both engines{tol}, {w['seconds']} s = "
        f"{w['physics_steps']} physics steps; {r['machine'].get('cpu', '')}. "
        f"The C loop is the C rollout bit for bit: {r['c']['same_as_rollout']}.",
        "",
        "| episode | fell at control step | x at the fall / end (m) |",
        "|---|---|---|",
    ]
    for k, v in r["parity_files"].items():
        lines.append(
            f"| parity file: {k} | {'yes' if v['fell'] == '1' else 'no'} | {v['distance']:+.4f} |"
        )
    c_fell = r["c"]["rollout_steps"] if r["c"]["rollout_fell"] else "no"
    lines.append(f"| C rollout, this machine | {c_fell} | {r['c']['rollout_distance']:+.4f} |")
    mr = r["mjx_rollout"]
    lines.append(
        f"| MJX rollout (one world), this machine | {mr['steps'] if mr['fell'] else 'no'} "
        f"| {mr['distance']:+.4f} |"
    )
    names = {
        "c": "C loop (this script)",
        "mjx": "MJX float32 loop (this script; apart from the "
        f"MJX rollout from control step {mr['first_control_step_apart']}, by 1e-4 from "
        f"{mr['first_control_step_over_1e-4']})",
        "mjx64": "MJX float64 loop from C's spawn, targets and box tops",
    }
    for k, v in r["loops"].items():
        lines.append(
            f"| {names[k]} | {'no' if v['fell_step'] is None else v['fell_step']} "
            f"| {v['distance']:+.4f} |"
        )
    lines += [
        "",
        "Free-running against C: the first state (control steps done) whose qpos is more than "
        "each threshold from C's (m, rad, quaternion units); synced: every physics step "
        "started from C's state, against C's next state.",
        "",
        "| run | qpos gap > 1e-6 | > 1e-5 | > 1e-4 | > 1e-3 | > 1e-2 "
        "| synced: worst one-step qvel error | contact steps unmatched (synced) "
        "| worst depth / normal error (synced) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, c in r["compare"].items():
        f = c["free"]["first_control_step_over"]
        s = c["synced"]
        lines.append(
            f"| {name} vs C | "
            + " | ".join(str(f[f"{t:g}"]) for t in THRESHOLDS)
            + f" | {s['qvel_step_error_max']:.1e} (median {s['qvel_step_error_median']:.1e}) "
            f"| {s['contact_steps_unmatched']} | {s['depth_error_max']:.1e} m / "
            f"{s['normal_angle_max_deg']:.1e} deg |"
        )
    ap = r["compare"]["mjx"].get("at_part")
    if ap:
        lines += [
            "",
            "Live contacts at the physics step where MJX (float32) and C part (the "
            "gap over 1e-4 after it) and the step before, free-running and with MJX from "
            "C's state (physics step i = control step i // 4, substep i % 4, both from 0; "
            "d: penetration, n: normal from the terrain to the foot, f: normal force):",
            "",
            "| physics step (control, substep) | qpos gap before / after | C | MJX | "
            "MJX from C's state |",
            "|---|---|---|---|---|",
        ]
        for s, e in ap.items():
            lines.append(
                f"| {s} ({e['control_step']}, {e['substep']}) | {e['qpos_gap_before']:.1e} / "
                f"{e['qpos_gap_after']:.1e} | {_contacts_md(e['c'])} | {_contacts_md(e['mjx'])} "
                f"| {_contacts_md(e['mjx synced'])} |"
            )
    ens = r["ensemble"]
    if ens.get("c"):
        same = ""
        if ens.get("mjx64"):
            n_same = sum(
                x == y for x, y in zip(ens["c"]["fell"], ens["mjx64"]["fell"], strict=True)
            )
            dd = np.abs(np.asarray(ens["c"]["distance"]) - np.asarray(ens["mjx64"]["distance"]))
            same = (
                f" Float64 MJX and C: the same fall flag in {n_same} of "
                f"{ens['c']['starts']} starts, distances within {dd.max():.4f} m."
            )
        lines += [
            "",
            f"Knife edge: {ens['c']['starts']} starts per engine alone, initial base "
            f"velocity std {ens['c']['eps']:g} m/s (the same starts in each engine; "
            f"float64 MJX from C's spawn pose and joint targets).{same}",
            "",
            "| engine | fell | distance min / median / max (m) |",
            "|---|---|---|",
        ]
        for k, e in ens.items():
            if e:
                d = np.asarray(e["distance"])
                lines.append(
                    f"| {k} | {sum(e['fell'])} / {e['starts']} | {d.min():+.4f} / "
                    f"{np.median(d):+.4f} / {d.max():+.4f} |"
                )
        for label, e in r.get("c_sweep", {}).items():
            lines.append(f"| c, {label} | {e['fell']} / {e['starts']} | |")
    return "\n".join(lines) + f"\n\nCommand: `{r['command']}`\n"


if __name__ == "__main__":
    sys.exit(main())
