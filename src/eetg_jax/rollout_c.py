"""The MuJoCo C backend: the same episodes as ``rollout.make_rollout``, physics in C.

``EnvConfig.backend = "c"`` (or "auto" on a CPU) sends every rollout here. One MjModel
per world carries that world's heightfield; the C kernel of ``c_kernel.py`` (or, without
a C compiler, ``mujoco.rollout``: the same states bit for bit) steps them on a pool of C
threads (``EnvConfig.c_threads``, 0 = the machine's cores). The feet collide with that
heightfield's columns as boxes and with the slope's ramp, the geometry MJX's column
contact sees (envs/a1/contact.py; docs/choices.md, "Contact"). Everything that is not
physics is the MJX path's own JAX code: ``A1Env.spawn`` (terrain, TG pose, spawn
height), ``A1Env.control`` (TG + residuals + IK), ``A1Env.finish_step`` (the five reward
terms, termination, NaN flag, observation) and ``episode.summarize``.

The PD law: the MJX path computes tau = kp (q* - q) - kd qd at every 240 Hz substep and
applies it through motors clipped to +-33.5 N m. Here each motor becomes a MuJoCo
position actuator with gain kp, bias (0, -kp, -kd) and force range +-33.5, whose
control is the joint target q*: the same force, computed inside mj_step, so a whole
control step (or, for the open-loop TG, a whole episode) is one open-loop control
sequence (``tests/test_backend_c.py`` checks the two give the same step). The applied
torques come back through ``actuatorfrc`` sensors for the torque term.

Jit: the physics is a ``jax.pure_callback`` inside a ``lax.scan`` (one call per
``segment_length`` control steps for the open-loop TG, per control step under a policy;
worlds that fell are not simulated further), so the returned rollout is jittable
and runs inside MAP-Elites / CMA-ES / ARS scans and under ``vmap`` (batch dimensions are
flattened into worlds). The float64 C state crosses the callback as float32 (hi, lo)
pairs, so it is carried at full precision, packed with the joint targets into one array
each way; the terrains cross once per episode (``CPhysics.register``). A MuJoCo warning
(contact-buffer overflow, bad accelerations: MuJoCo stops that world) sets the world's
state to NaN from that step on, so it is flagged exactly like an MJX NaN.
"""

from __future__ import annotations

import collections
import copy
import functools
import os
import threading
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco  # compiled, no type stubs: hence the pyright ignores below
import mujoco.rollout
import numpy as np

from eetg_jax import c_kernel, episode
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import MODELS_DIR, A1Env, free_ramp

TORQUE_LIMIT = 33.5  # N m, the motors' ctrlrange in envs/a1/a1.xml
C_CALL_STEPS = 4  # physics steps per mujoco.rollout call (one control step)
T0 = 1.0  # s, the clock every simulate call starts from (nothing in the model reads time)
# The feet collide with the heightfield's columns as boxes (terrain.column_boxes): MuJoCo
# C's own heightfield collision makes ghost contacts (docs/choices.md, "Contact";
# docs/benchmarks.md, "Contact fidelity").
# Uneven terrain needs about 175; the rest are parked.
MAX_BOXES = 256
# The most worlds one rollout of the per-cell stages hands the C physics at once: a world
# holds its own MjModel (its terrain), about 5 MB (a per-cell ARS iteration of 640 rollouts
# of 5 s peaked at 4.9 GB, 1,280 at 8.7 GB, 5,120 was killed on a 23 GB machine;
# docs/benchmarks.md). Those stages roll their cells out in groups under it
# (planning.cells_per_call, planning.map_cells).
WORLDS_PER_CALL = 640
# Terrains kept by CPhysics.register (at least 4 batches): a rollout's worlds stay while
# other rollouts interleave their calls with its (each world's vector is about 32 kB).
REGISTRY_WORLDS = 1024


class QData(NamedTuple):
    """The part of mjx.Data the env's reward / termination / observation read."""

    qpos: jax.Array
    qvel: jax.Array


def load_c_model(config: EnvConfig) -> mujoco.MjModel:  # pyright: ignore[reportAttributeAccessIssue]
    """The env's model with the PD law as position actuators (see the module docstring),
    one actuatorfrc sensor per joint and the terrain's columns as MAX_BOXES boxes (posed
    per world by ``CPhysics``; the heightfield itself out of contact); solver settings
    from the config."""
    spec = mujoco.MjSpec.from_file(str(MODELS_DIR / config.model_xml))  # pyright: ignore[reportAttributeAccessIssue]
    kp, kd = np.tile(config.kp, 4), np.tile(config.kd, 4)
    for i, act in enumerate(spec.actuators):
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED  # pyright: ignore[reportAttributeAccessIssue]
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE  # pyright: ignore[reportAttributeAccessIssue]
        act.gainprm = [kp[i]] + [0.0] * 9
        act.biasprm = [0.0, -kp[i], -kd[i]] + [0.0] * 7
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE  # pyright: ignore[reportAttributeAccessIssue]
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE  # pyright: ignore[reportAttributeAccessIssue]
        act.forcerange = [-TORQUE_LIMIT, TORQUE_LIMIT]
        spec.add_sensor(
            type=mujoco.mjtSensor.mjSENS_ACTUATORFRC,  # pyright: ignore[reportAttributeAccessIssue]
            objtype=mujoco.mjtObj.mjOBJ_ACTUATOR,  # pyright: ignore[reportAttributeAccessIssue]
            objname=act.name,
        )
    # The terrain's columns as boxes, in place of the heightfield (which stays for show).
    floor = spec.geom("floor")
    for i in range(MAX_BOXES):
        spec.worldbody.add_geom(
            name=f"column{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,  # pyright: ignore[reportAttributeAccessIssue]
            size=[0.01, 0.01, 0.01],
            pos=[0.0, 0.0, terrain.RAMP_PARK_Z],
            contype=floor.contype,
            conaffinity=floor.conaffinity,
            condim=floor.condim,
            solref=floor.solref,
            solimp=floor.solimp,
            friction=floor.friction,
            group=3,  # not drawn
        )
    floor.conaffinity = 0
    m = spec.compile()
    # The boxes move per world after compiling, so the world body's bounding-volume tree
    # (built at compile time) is stale: no midphase, each foot meets each box's bounds.
    m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE  # pyright: ignore[reportAttributeAccessIssue]
    config = config.with_engine_solver("c")
    m.opt.iterations = config.solver_iterations
    m.opt.ls_iterations = config.ls_iterations
    free_ramp(m)
    return m


def default_threads(config: EnvConfig) -> int:
    return config.c_threads or len(os.sched_getaffinity(0))


class CPhysics:
    """A pool of per-world MjModels and C threads; ``simulate`` runs control steps.

    Not jittable itself (numpy in, numpy out); ``make_rollout`` calls it through
    ``jax.pure_callback``. Thread-safe (one simulate at a time). The physics runs in the
    C kernel of ``c_kernel.py`` where it can be built, else through ``mujoco.rollout``
    (``EETG_C_KERNEL=0`` forces that): the same states, bit for bit.

    Terrains: ``register`` keeps each world's terrain vector under its fingerprint (once
    per episode, from the episode's first callback), so the per-step callbacks carry
    fingerprints, not terrains; a slot whose loaded fingerprint differs from its world's
    is reloaded from there.
    """

    def __init__(self, config: EnvConfig):
        self.config = config
        self.base = load_c_model(config)
        self.nthread = default_threads(config)
        self.models: list[mujoco.MjModel] = []  # pyright: ignore[reportAttributeAccessIssue]
        self.model_ptrs = np.zeros((0,), np.uintp)  # MjModel._address of each slot
        self.fingerprints = np.zeros((0,), np.float64)
        self.registry: collections.OrderedDict[float, np.ndarray] = collections.OrderedDict()
        self.boxes = np.array([self.base.geom(f"column{i}").id for i in range(MAX_BOXES)])
        self.ramp = self.base.geom("ramp").id
        self.datas = [mujoco.MjData(self.base) for _ in range(max(1, self.nthread))]  # pyright: ignore[reportAttributeAccessIssue]
        self.data_ptrs = np.array([d._address for d in self.datas], np.uintp)
        self.kernel = c_kernel.load()
        self.pool = (
            None
            if self.kernel is not None
            else mujoco.rollout.Rollout(nthread=self.nthread if self.nthread > 1 else 0)
        )
        self.lock = threading.Lock()
        # Wall seconds spent in step_packed, for bench's split of a rollout's time.
        self.physics_seconds = 0.0
        self._scratch: dict[tuple[int, int], tuple[np.ndarray, ...]] = {}
        template = mujoco.MjData(self.base)  # pyright: ignore[reportAttributeAccessIssue]
        self.nstate = mujoco.mj_stateSize(self.base, mujoco.mjtState.mjSTATE_FULLPHYSICS)  # pyright: ignore[reportAttributeAccessIssue]
        self.state_template = np.empty(self.nstate)
        mujoco.mj_getState(  # pyright: ignore[reportAttributeAccessIssue]
            self.base,
            template,
            self.state_template,
            mujoco.mjtState.mjSTATE_FULLPHYSICS,  # pyright: ignore[reportAttributeAccessIssue]
        )

    def _set_terrain(self, m, world: np.ndarray):
        """One model's terrain from a world's terrain vector (hfield_data, ramp pose):
        the column boxes (with their bounding volumes, which the broadphase reads) and
        the ramp."""
        terrain.load_terrain_vector(m, world, self.ramp)
        # numpy in, numpy out (the same arithmetic as the jax.Array it is typed for)
        heights = terrain.from_hfield_data(world[: -terrain.RAMP_SIZE])  # pyright: ignore
        boxes = terrain.column_boxes(np.asarray(heights), MAX_BOXES)
        m.geom_pos[self.boxes] = boxes[:, :3]
        m.geom_size[self.boxes] = boxes[:, 3:]
        m.geom_rbound[self.boxes] = np.linalg.norm(boxes[:, 3:], axis=1)
        m.geom_aabb[self.boxes] = np.concatenate([np.zeros((MAX_BOXES, 3)), boxes[:, 3:]], 1)

    def register(self, worlds: np.ndarray, fingerprints: np.ndarray) -> None:
        """Keeps each world's terrain vector under its fingerprint (the most recent
        ``REGISTRY_WORLDS`` or 4 batches, whichever is more) and loads the slots."""
        with self.lock:
            for w, f in zip(worlds, fingerprints.tolist(), strict=True):
                self.registry[f] = np.array(w)
                self.registry.move_to_end(f)
            keep = max(REGISTRY_WORLDS, 4 * worlds.shape[0])
            while len(self.registry) > keep:
                self.registry.popitem(last=False)
            self._load_terrain(fingerprints)

    def _load_terrain(self, fingerprints: np.ndarray):
        """Grows the model pool to the batch and loads each changed terrain."""
        n = fingerprints.shape[0]
        while len(self.models) < n:
            self.models.append(copy.deepcopy(self.base))
        if self.model_ptrs.shape[0] < n:
            self.model_ptrs = np.array([m._address for m in self.models], np.uintp)
        if self.fingerprints.shape[0] < n:
            self.fingerprints = np.concatenate(
                [self.fingerprints, np.full(n - self.fingerprints.shape[0], np.nan)]
            )
        for i in np.nonzero(self.fingerprints[:n] != fingerprints)[0]:
            world = self.registry.get(float(fingerprints[i]))
            if world is None:
                raise RuntimeError(
                    f"C backend: no terrain registered for world {i} (fingerprint "
                    f"{fingerprints[i]!r}); more rollouts ran interleaved than the registry "
                    f"keeps ({len(self.registry)} worlds)"
                )
            self._set_terrain(self.models[i], np.asarray(world, np.float64))
            self.fingerprints[i] = fingerprints[i]

    def _rollout(self, models, state0, ctrl, warm0):
        """mujoco.rollout in calls of ``C_CALL_STEPS`` physics steps, the state and warm
        start carried between them (measured: long calls did not use the second thread
        here, calls of one control step did; docs/benchmarks.md). The kernel path
        (``_kernel_rollout``) reproduces it bit for bit."""
        assert self.pool is not None
        n, total = ctrl.shape[:2]
        nq, nv = self.base.nq, self.base.nv
        states, sens = [], []
        state, warm, dt = state0, warm0, self.base.opt.timestep
        for a in range(0, total, C_CALL_STEPS):
            st, se = self.pool.rollout(
                models,
                self.datas,
                state,
                np.ascontiguousarray(ctrl[:, a : a + C_CALL_STEPS]),
                initial_warmstart=warm,
            )
            st, se = np.asarray(st), np.asarray(se)  # arrays; mujoco types them ArrayLike | None
            states.append(st)
            sens.append(se)
            state = np.ascontiguousarray(st[:, -1])
            prev = (
                st[:, -2, 1 + nq : 1 + nq + nv]
                if st.shape[1] > 1
                else state0[:, 1 + nq : 1 + nq + nv]
            )
            # Euler (eulerdamp off): qvel' = qvel + dt qacc, and qacc is the next warm start.
            warm = np.ascontiguousarray((state[:, 1 + nq : 1 + nq + nv] - prev) / dt)
        return np.concatenate(states, 1), np.concatenate(sens, 1)

    def _kernel_rollout(self, idx, state0, ctrl, warm0):
        """``_rollout``'s states and sensors from the C kernel, in one call."""
        assert self.kernel is not None
        n, total = ctrl.shape[:2]
        states = np.empty((n, total, self.nstate))
        sens = np.empty((n, total, self.base.nsensordata))
        ptrs = np.ascontiguousarray(self.model_ptrs[idx])
        dt = self.base.opt.timestep
        self.kernel.rollout(
            ptrs, self.data_ptrs, state0, warm0, ctrl, C_CALL_STEPS, dt, states, sens
        )
        return states, sens

    def simulate(self, qpos, qvel, warm, targets, hfields, fingerprints, live):
        """Runs ``targets.shape[1]`` control steps of ``substeps`` physics steps each.

        Args: qpos [B, nq], qvel [B, nv], warm [B, nv] (qacc_warmstart) float64;
        targets [B, S, 12] joint targets; hfields [B, nhfield + 7] terrain vectors
        (``terrain.terrain_vector``), or None for the terrains ``register`` keeps under
        these fingerprints; fingerprints [B] (a world whose fingerprint is unchanged
        keeps its loaded terrain); live [B] bool
        (others are returned unchanged). Returns float64 qpos [B, S, nq], qvel [B, S, nv]
        (NaN from a step with a MuJoCo warning on), tau_sq [B, S] (mean over substeps of
        the summed squared applied torques) and the final warmstart [B, nv].
        """
        if hfields is not None:
            self.register(np.asarray(hfields), np.asarray(fingerprints, np.float64))
        b, s = targets.shape[:2]
        k = self.config.substeps
        nq, nv = self.base.nq, self.base.nv
        out_q = np.repeat(qpos[:, None], s, 1)
        out_v = np.repeat(qvel[:, None], s, 1)
        tau_sq = np.zeros((b, s))
        warm_out = np.array(warm, np.float64)
        idx = np.nonzero(live)[0]
        if idx.size == 0:
            return out_q, out_v, tau_sq, warm_out
        state0 = np.tile(self.state_template, (idx.size, 1))
        state0[:, 0] = T0  # time: a warning stops it, or resets it to 0 (MuJoCo's autoreset)
        state0[:, 1 : 1 + nq] = qpos[idx]
        state0[:, 1 + nq : 1 + nq + nv] = qvel[idx]
        ctrl = np.ascontiguousarray(np.repeat(targets[idx], k, axis=1), np.float64)
        warm0 = np.ascontiguousarray(warm[idx], np.float64)
        with self.lock:
            self._load_terrain(np.asarray(fingerprints, np.float64))
            if self.kernel is not None:
                states, sens = self._kernel_rollout(idx, state0, ctrl, warm0)
            else:
                models = [self.models[i] for i in idx]
                states, sens = self._rollout(models, state0, ctrl, warm0)
        dt = self.base.opt.timestep
        ok = np.abs(states[:, :, 0] - T0 - dt * np.arange(1, s * k + 1)) < 0.25 * dt
        ok = np.logical_and.accumulate(ok, axis=1)[:, k - 1 :: k]  # [n, S]
        q = states[:, k - 1 :: k, 1 : 1 + nq]
        v = states[:, k - 1 :: k, 1 + nq : 1 + nq + nv]
        out_q[idx] = np.where(ok[..., None], q, np.nan)
        out_v[idx] = np.where(ok[..., None], v, np.nan)
        tau_sq[idx] = np.mean(np.sum(np.square(sens), -1).reshape(idx.size, s, k), -1)
        # Euler (eulerdamp off): qvel' = qvel + dt qacc, and mj_step keeps qacc as warmstart.
        prev = states[:, -2, 1 + nq : 1 + nq + nv] if s * k > 1 else qvel[idx]
        warm_out[idx] = (states[:, -1, 1 + nq : 1 + nq + nv] - prev) / dt
        return out_q, out_v, tau_sq, warm_out

    def packed_sizes(self, s: int) -> tuple[tuple[int, ...], int, int]:
        """(sizes of the state's (hi, lo) pieces, row width in, row width out) of a packed
        step of ``s`` control steps (``_physics_call``'s layout)."""
        nq, nv, nu = self.base.nq, self.base.nv, self.base.nu
        sizes = (nq, nq, nv, nv, nv, nv)  # the (hi, lo) pairs of qpos, qvel, warm
        return sizes, sum(sizes) + s * nu + 2, sum(sizes) + s * (nq + nv + 1)

    def step_packed(self, x: np.ndarray, s: int) -> np.ndarray:
        """``simulate`` on packed float32 rows (``_physics_call``'s layout, one per world:
        qpos, qvel and warm start as (hi, lo) pairs, the joint targets [s, nu], the
        fingerprint, live) into packed rows (the new pairs, qpos [s, nq], qvel [s, nv],
        tau_sq [s]). In the C kernel when built (decoding, stepping and encoding each world
        on its thread), else in numpy around ``simulate``: the same bits either way."""
        start = time.perf_counter()
        try:
            return self._step_packed(x, s)
        finally:
            self.physics_seconds += time.perf_counter() - start

    def _step_packed(self, x: np.ndarray, s: int) -> np.ndarray:
        sizes, n_in, n_out = self.packed_sizes(s)
        assert x.shape[1] == n_in, (x.shape, n_in)
        if self.kernel is None:
            return self._step_packed_numpy(x, s)
        nq, nv, nu, k = self.base.nq, self.base.nv, self.base.nu, self.config.substeps
        assert max(nq, nv) <= 512  # c_rollout.c's per-world buffers
        b, t = x.shape[0], s * k
        x = np.ascontiguousarray(x, np.float32)
        out = np.empty((b, n_out), np.float32)
        live = x[:, -1] > 0.5
        idx = np.nonzero(live)[0]
        with self.lock:
            # Scratch: every row a live world reads is written first in the same call, so
            # it is kept from call to call rather than allocated (and paged in) each time.
            scratch = self._scratch.get((b, t))
            if scratch is None:
                if len(self._scratch) >= 4:  # a few batch shapes per process
                    self._scratch.pop(next(iter(self._scratch)))
                scratch = self._scratch[(b, t)] = (
                    np.empty((b, self.nstate)),
                    np.empty((b, nv)),
                    np.empty((b, t, nu)),
                    np.empty((b, t, self.nstate)),
                    np.empty((b, t, self.base.nsensordata)),
                )
            self._load_terrain(x[:, -2].astype(np.float64))
            self.kernel.step_packed(
                np.ascontiguousarray(self.model_ptrs[:b]),
                self.data_ptrs,
                x,
                out,
                s,
                k,
                C_CALL_STEPS,
                self.state_template,
                T0,
                self.base.opt.timestep,
                scratch,
            )
            sens = scratch[4][idx]  # a copy, taken before another call reuses the scratch
        tau_sq = np.zeros((b, s))
        tau_sq[idx] = np.mean(np.sum(np.square(sens), -1).reshape(idx.size, s, k), -1)
        out[:, n_out - s :] = tau_sq
        return out

    def _step_packed_numpy(self, x: np.ndarray, s: int) -> np.ndarray:
        sizes, n_in, n_out = self.packed_sizes(s)
        nu, n_state = self.base.nu, sum(sizes)
        cuts = np.cumsum(sizes)
        hi_lo = np.split(x[:, :n_state], cuts[:-1], axis=1)
        q, v, w = (_join(hi_lo[i], hi_lo[i + 1]) for i in (0, 2, 4))
        targets = x[:, n_state : n_state + s * nu].reshape(-1, s, nu).astype(np.float64)
        q_s, v_s, tau, w_end = self.simulate(
            q, v, w, targets, None, x[:, -2].astype(np.float64), x[:, -1] > 0.5
        )
        out = np.empty((x.shape[0], n_out), np.float32)
        parts = [*_split(q_s[:, -1]), *_split(v_s[:, -1]), *_split(w_end)]
        parts += [q_s.reshape(x.shape[0], -1), v_s.reshape(x.shape[0], -1), tau]
        i = 0
        for a in parts:
            out[:, i : i + a.shape[1]] = a  # float64 -> float32: astype's rounding
            i += a.shape[1]
        return out


@functools.lru_cache(maxsize=8)
def physics_for(config: EnvConfig) -> CPhysics:
    """One CPhysics (models + threads) per env config, shared by its rollouts."""
    return CPhysics(config)


# --------------------------------------------------------------- the callback
def _split(x: np.ndarray):
    hi = x.astype(np.float32)
    return hi, (x - hi).astype(np.float32)


def _join(hi, lo) -> np.ndarray:
    return np.asarray(hi, np.float64) + np.asarray(lo, np.float64)


def _register_call(phys: CPhysics, world, fingerprints):
    """Hands the episode's terrain vectors [..., n] to ``CPhysics.register`` once; returns
    the fingerprints [...] as the token every physics call of the episode takes (so it
    runs after this one)."""

    def host(world, fingerprints):
        fp = np.asarray(fingerprints)
        phys.register(
            np.asarray(world).reshape((-1, np.shape(world)[-1])),
            fp.reshape(-1).astype(np.float64),
        )
        return fp.astype(np.float32)

    out = jax.ShapeDtypeStruct(fingerprints.shape, jnp.float32)
    return jax.pure_callback(host, out, world, fingerprints, vmap_method="broadcast_all")


def _physics_call(phys: CPhysics, state, targets, token, live):
    """jax side of CPhysics.step_packed: state = (qpos, qvel, warm) as (hi, lo) pairs of
    float32 [..., n]; targets [..., S, 12]; token: the fingerprints ``_register_call``
    returned [...]; any leading dims (vmap) are worlds. Returns (new state, qpos
    [..., S, nq], qvel [..., S, nv], tau_sq [..., S]) in float32.

    Everything crosses the callback packed into one float32 array each way (each operand
    of a callback costs its own conversion), and the terrains stay on the host."""
    nq, nv = phys.base.nq, phys.base.nv
    lead, s = targets.shape[:-2], targets.shape[-2]
    nu = targets.shape[-1]
    assert nu == phys.base.nu, (nu, phys.base.nu)
    f32 = jnp.float32
    sizes, _, n_out = phys.packed_sizes(s)
    packed = jnp.concatenate(
        [a.astype(f32) for pair in state for a in pair]
        + [
            targets.astype(f32).reshape(lead + (s * nu,)),
            token.astype(f32)[..., None],
            live.astype(f32)[..., None],
        ],
        axis=-1,
    )

    def host(x):
        x = np.asarray(x)
        worlds = x.shape[:-1]  # under vmap more than the traced ``lead``
        out = phys.step_packed(x.reshape((-1, x.shape[-1])), s)
        return out.reshape(worlds + (n_out,))

    y = jax.pure_callback(
        host, jax.ShapeDtypeStruct(lead + (n_out,), f32), packed, vmap_method="broadcast_all"
    )
    cuts = list(np.cumsum(sizes + (s * nq, s * nv)))
    pieces = jnp.split(y, cuts, axis=-1)
    new = ((pieces[0], pieces[1]), (pieces[2], pieces[3]), (pieces[4], pieces[5]))
    q_s = pieces[6].reshape(lead + (s, nq))
    v_s = pieces[7].reshape(lead + (s, nv))
    return new, q_s, v_s, pieces[8]


def _fingerprint(hfield: jax.Array) -> jax.Array:
    """A scalar that changes with the heightfield (a fixed random projection)."""
    w = jax.random.uniform(jax.random.key(12), hfield.shape, jnp.float32, 0.5, 1.5)
    return jnp.sum(hfield * w) + 1e3 * jnp.sum(hfield)


def _initial(env: A1Env, genotypes, tasks, keys, cells):
    """Spawned EnvStates (C data), their terrain vectors, fingerprints and the C state."""
    hfield, phase, feet, qpos = jax.vmap(env.spawn)(genotypes, tasks, keys)
    qvel = jax.vmap(env.initial_qvel)(keys).astype(jnp.float32)
    s = jax.vmap(env.initial_state)(QData(qpos, qvel), hfield, genotypes, tasks, cells, phase, feet)
    zeros = jnp.zeros_like(qvel)
    phys = ((qpos, jnp.zeros_like(qpos)), (qvel, zeros), (zeros, zeros))
    world = jax.vmap(terrain.terrain_vector)(hfield, tasks)
    return s, world, jax.vmap(_fingerprint)(world), phys


# --------------------------------------------------------------- episodes
def segment_length(num_steps: int, longest: int = 15) -> int:
    """Control steps per C call of an open-loop episode: the largest divisor of
    num_steps up to ``longest`` (0.25 s), so worlds that fell stop being simulated."""
    return max(d for d in range(1, min(longest, num_steps) + 1) if num_steps % d == 0)


def _open_loop(
    env: A1Env, phys: CPhysics, num_steps: int, keep_obs: bool, look, genotypes, tasks, keys, cells
):
    """Open-loop TG episodes: joint targets for the whole episode in one vectorised call,
    then C calls of ``segment_length`` control steps (live worlds only), each followed by
    the env's reward / termination for those steps."""
    s0, world, fp, state = _initial(env, genotypes, tasks, keys, cells)
    token = _register_call(phys, world, fp)
    zero_action = jnp.zeros((genotypes.shape[0], env.action_size))

    def plan(phase, _):
        phase, f_res, feet, q_t = jax.vmap(env.control)(genotypes, phase, zero_action)
        return phase, (phase, f_res, feet, q_t)

    _, planned = jax.lax.scan(plan, s0.phase, None, length=num_steps)
    seg = segment_length(num_steps)
    planned = jax.tree.map(lambda a: a.reshape((num_steps // seg, seg) + a.shape[1:]), planned)

    def step(carry, xs):
        s, ret = carry
        q, v, tau, phase, fr, ft = xs
        obs, alive = s.obs, 1.0 - s.done
        s = jax.vmap(env.finish_step)(s, QData(q, v), phase, fr, ft, tau)
        out = ((obs, alive) if keep_obs else None, s.data.qpos[:, 0], alive, look(s))
        return (s, ret + s.reward), out

    def segment(carry, xs):
        s, c_state, ret = carry
        phases, f_res, feet, q_t = xs
        c_state, qpos, qvel, tau_sq = _physics_call(
            phys, c_state, jnp.swapaxes(q_t, 0, 1), token, s.done == 0
        )
        per_step = (*(jnp.swapaxes(a, 0, 1) for a in (qpos, qvel, tau_sq)), phases, f_res, feet)
        (s, ret), out = jax.lax.scan(step, (s, ret), per_step)
        return (s, c_state, ret), out

    init = (s0, state, jnp.zeros(genotypes.shape[0]))
    (s, _, ret), out = jax.lax.scan(segment, init, planned)
    out = jax.tree.map(lambda a: a.reshape((num_steps,) + a.shape[2:]), out)
    return (s0, s, ret, *out)


def _closed_loop(
    env: A1Env,
    phys: CPhysics,
    num_steps: int,
    keep_obs: bool,
    look,
    policy_fn,
    params_axis,
    genotypes,
    tasks,
    keys,
    cells,
    policy_params,
):
    """Policy episodes: every control step, the batched policy (jitted) then one C call
    that steps all live worlds by one control step."""
    s0, world, fp, state = _initial(env, genotypes, tasks, keys, cells)
    token = _register_call(phys, world, fp)
    policy = jax.vmap(policy_fn, in_axes=(params_axis, 0))

    def body(carry, _):
        s, c_state, ret = carry
        obs, alive = s.obs, 1.0 - s.done
        phase, f_res, feet, q_t = jax.vmap(env.control)(
            s.genotype, s.phase, policy(policy_params, obs)
        )
        c_state, q, v, tau = _physics_call(phys, c_state, q_t[:, None], token, s.done == 0)
        s = jax.vmap(env.finish_step)(s, QData(q[:, 0], v[:, 0]), phase, f_res, feet, tau[:, 0])
        return (s, c_state, ret + s.reward), (
            (obs, alive) if keep_obs else None,
            s.data.qpos[:, 0],
            alive,
            look(s),
        )

    init = (s0, state, jnp.zeros(genotypes.shape[0]))
    (s, _, ret), (out, xs, alive, seen) = jax.lax.scan(body, init, None, length=num_steps)
    return s0, s, ret, out, xs, alive, seen


def make_rollout(
    env: A1Env,
    num_steps: int | None = None,
    policy_fn: Callable[[Any, jax.Array], jax.Array] | None = None,
    params_axis: Any = None,
    keep_obs: bool = False,
    observe: episode.ObserveFn | None = None,
) -> Callable[..., episode.RolloutResult]:
    """``rollout.make_rollout``'s contract on the MuJoCo C backend (same arguments, same
    jitted ``rollout(genotypes, tasks, keys, cells, policy_params=None)``, same
    RolloutResult with time-major observations). ``observe`` sees the env state of each
    world, whose ``data`` holds ``qpos`` and ``qvel`` only (QData: the C state is not
    mjx.Data); a hook reading more is a ValueError naming the field."""
    if env.config.reward.form != "tent":
        # the C physics returns sum tau^2 only; the precursor's reward needs sum |tau|
        raise ValueError(
            f"env.backend=c supports reward.form 'tent' only, got {env.config.reward.form!r}; "
            "use env.backend=mjx for reward=qd_pmtg"
        )
    num_steps = num_steps or env.config.episode_steps
    phys = physics_for(env.config)

    def look(s):
        if observe is None:
            return None
        try:
            return jax.vmap(observe)(s)
        except AttributeError as e:
            raise ValueError(
                f"make_rollout(observe=...) read {e.name!r}: on env.backend=c the env state's "
                "data holds qpos and qvel only; use env.backend=mjx for other fields"
            ) from None

    def rollout(genotypes, tasks, keys, cells, policy_params=None):
        if policy_fn is None:
            s0, s, ret, out, xs, alive, seen = _open_loop(
                env, phys, num_steps, keep_obs, look, genotypes, tasks, keys, cells
            )
        else:
            s0, s, ret, out, xs, alive, seen = _closed_loop(
                env,
                phys,
                num_steps,
                keep_obs,
                look,
                policy_fn,
                params_axis,
                genotypes,
                tasks,
                keys,
                cells,
                policy_params,
            )
        x0 = s0.data.qpos[:, 0]
        # Per world: time-major (T, B) scan outputs to (B, T) for summarize's vmap.
        out_b = jax.tree.map(lambda a: jnp.swapaxes(a, 0, 1), out) if keep_obs else None
        res = jax.vmap(functools.partial(episode.summarize, env, keep_obs=keep_obs))(
            s, ret, jnp.swapaxes(xs, 0, 1), jnp.swapaxes(alive, 0, 1), x0, out_b
        )
        if keep_obs:
            assert out is not None  # the scans returned (obs, alive) per step
            res = res._replace(obs=out[0], obs_mask=out[1])
        if observe is not None:  # time-major (T + 1, B, ...): the reset state, then each step
            res = res._replace(
                observed=jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), look(s0), seen)
            )
        return res

    return jax.jit(rollout)
