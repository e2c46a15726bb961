"""The A1 in MJX under the PMTG controller: a pure ``reset`` / ``step`` environment.

One world = one robot on its own heightfield (``hfield_data`` is per world). The action
(16,) in [-1, 1] is the residual policy output: 12 foot-position residuals (hip frames)
and 4 per-leg frequency offsets f_i (paper Sec. III-B). Each control step (60 Hz)
advances the TG, solves IK once for the target feet, then runs ``substeps`` PD-controlled
physics steps at 240 Hz (the IK of a fixed target is the same at every substep).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco  # compiled, no type stubs: hence the pyright ignores below
from flax import struct

from eetg_jax import tg
from eetg_jax._setup import quiet_optional_backends
from eetg_jax.config import EnvConfig
from eetg_jax.envs import model_dir
from eetg_jax.envs.a1 import contact, kinematics, terrain
from eetg_jax.episode import resolve_backend

with quiet_optional_backends():
    from mujoco import mjx
contact.install()  # the feet collide with the heightfield's columns (docs/choices.md, "Contact")

MODELS_DIR = model_dir("a1")  # models/a1/ (package data: eetg_jax/models/a1/ once installed)
ACTION_SIZE = 16
CONTACT_SLOTS = 20  # MJX's contacts: 4 per foot on the heightfield's columns, 1 on the ramp
NQ_BASE = 7  # free joint: position (3) + quaternion (4)


@struct.dataclass
class EnvState:
    """Per-world state; every field is a pytree leaf (vmap-friendly)."""

    data: mjx.Data
    obs: jax.Array
    reward: jax.Array
    done: jax.Array  # float32 1.0 once the episode has ended (fall or NaN)
    nan: jax.Array  # float32 1.0 if the simulation produced NaN/diverged
    hfield: jax.Array  # (NY * NX,) this world's hfield_data
    genotype: jax.Array  # (5,) TG parameters
    task: terrain.EnvTask
    cell: jax.Array  # nominal grid cell (for the Enc. one-hot)
    phase: jax.Array  # (4,) TG phases (rad)
    freq: jax.Array  # (4,) current leg frequencies f0 + f_i (Hz)
    feet_prev: jax.Array  # (2, 4, 3) foot targets of the last two control steps
    metrics: dict
    step_count: jax.Array


def load_mj_model(config: EnvConfig) -> mujoco.MjModel:  # pyright: ignore[reportAttributeAccessIssue]
    config = config.with_engine_solver(resolve_backend(config))
    path = MODELS_DIR / config.model_xml
    if not path.exists():
        raise FileNotFoundError(f"model file {path} not found")
    n = config.max_contact_points
    if n:
        if not 0 < n <= CONTACT_SLOTS:
            raise ValueError(
                f"max_contact_points={n}: allowed 0 (all {CONTACT_SLOTS} slots: 4 feet x 4 on "
                f"the columns + 4 x 1 on the ramp) or 1..{CONTACT_SLOTS}"
            )
        spec = mujoco.MjSpec.from_file(str(path))  # pyright: ignore[reportAttributeAccessIssue]
        spec.add_numeric(name="max_contact_points", data=[float(n)])
        m = spec.compile()
    else:
        m = mujoco.MjModel.from_xml_path(str(path))  # pyright: ignore[reportAttributeAccessIssue]
    m.opt.iterations = config.solver_iterations
    m.opt.ls_iterations = config.ls_iterations
    free_ramp(m)
    return m


def free_ramp(m) -> None:
    """The ramp is posed per world after compiling; MuJoCo C compiled it as sharing the
    world's rotation (geom_sameframe, its quat was the identity) and would ignore its
    new quat. MJX does not read the flag; C and the renderer do."""
    m.geom_sameframe[m.geom("ramp").id] = 0  # mjSAMEFRAME_NONE


def quat_to_rpy(q: jax.Array) -> jax.Array:
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return jnp.stack([roll, pitch, yaw])


def quat_to_mat(q: jax.Array) -> jax.Array:
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


class A1Env:
    """Reset/step of one world; vmap it for a batch (see rollout.py).

    The object is immutable after construction: everything that fixes shapes or compiled
    code (model, config) is set in __init__.
    """

    def __init__(self, config: EnvConfig = EnvConfig()):
        # The solver of the engine this env runs in (0: its own, config.ENGINE_SOLVER).
        config = config.with_engine_solver(resolve_backend(config))
        self.config = config
        self.mj_model = load_mj_model(config)
        if abs(self.mj_model.opt.timestep * config.substeps - config.ctrl_dt) > 1e-6:
            raise ValueError(
                f"timestep {self.mj_model.opt.timestep} x substeps {config.substeps} "
                f"!= ctrl_dt {config.ctrl_dt}"
            )
        feet = [self.mj_model.geom(f"{leg}_foot") for leg in ("FR", "FL", "RR", "RL")]
        if max(float(g.size[0]) for g in feet) > contact.FOOT_RADIUS_MAX + 1e-9:
            raise ValueError(
                f"foot radius {max(float(g.size[0]) for g in feet)} m is larger than the "
                f"{contact.FOOT_RADIUS_MAX} m that envs/a1/contact.py reaches"
            )
        self.ramp_geom = self.mj_model.geom("ramp").id
        # This process's first device: MJX's default, jax.devices()[0], belongs to process
        # 0 in a multi-process run (multihost.py).
        device = jax.local_devices()[0]
        self.mjx_model = mjx.put_model(self.mj_model, device=device, impl="jax")
        self._data0 = mjx.make_data(self.mjx_model, device=device)
        self._kp = jnp.tile(jnp.asarray(config.kp, jnp.float32), 4)
        self._kd = jnp.tile(jnp.asarray(config.kd, jnp.float32), 4)
        self._hip_y = jnp.asarray(kinematics.L_HIP)
        self._res_scale = jnp.asarray(config.residual_scale, jnp.float32)

    @property
    def observation_size(self) -> int:
        return 65 + (terrain.NUM_TYPES + terrain.NUM_VARIANTS if self.config.env_encoding else 0)

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    # ----------------------------------------------------------------- reset
    def reset(
        self, genotype: jax.Array, task: terrain.EnvTask, key: jax.Array, cell: jax.Array
    ) -> EnvState:
        """Spawns the robot standing in its TG's initial pose on the start pad."""
        hfield, phase, feet, qpos = self.spawn(genotype, task, key)
        data = self._data0.replace(qpos=qpos, qvel=self.initial_qvel(key))
        data = mjx.forward(self._model(hfield, task), data)
        return self.initial_state(data, hfield, genotype, task, cell, phase, feet)

    def spawn(self, genotype: jax.Array, task: terrain.EnvTask, key: jax.Array):
        """(hfield_data, TG phases (4,), foot targets (4, 3), qpos) of a new episode: the
        TG's initial pose, its lowest foot just above the start pad (shared by backends)."""
        h = terrain.contact_heights(task, key)
        hfield = terrain.to_hfield_data(h)
        phase = tg.phase_offsets(genotype)
        feet = self._feet_targets(genotype, phase, jnp.zeros((4, 3)))
        q = kinematics.legs_ik(feet)
        feet_base = kinematics.legs_fk(q)
        ground = terrain.ground_height(h, task, terrain.START[0], terrain.START[1])
        z0 = ground - jnp.min(feet_base[:, 2]) + 0.02 + self.config.spawn_clearance
        qpos = jnp.concatenate(
            [
                jnp.array([terrain.START[0], terrain.START[1]]),
                z0[None],
                jnp.array([1.0, 0, 0, 0]),
                q,
            ]
        )
        return hfield, phase, feet, qpos

    def initial_qvel(self, key: jax.Array) -> jax.Array:
        """qvel at reset: at rest, or a random base velocity of std
        ``spawn_velocity_noise`` (m/s) drawn from the world's terrain key."""
        nv = self.mj_model.nv
        v = jax.random.normal(jax.random.fold_in(key, 7), (3,)) * self.config.spawn_velocity_noise
        return jnp.zeros(nv).at[:3].set(v)

    def initial_state(self, data, hfield, genotype, task, cell, phase, feet) -> EnvState:
        """The EnvState of a spawned world; ``data`` needs only ``qpos`` / ``qvel``."""
        zero = jnp.float32(0.0)
        metrics = {k: zero for k in self.reward_terms()}
        state = EnvState(
            data=data,
            obs=jnp.zeros(self.observation_size),
            reward=zero,
            done=zero,
            nan=zero,
            hfield=hfield,
            genotype=genotype,
            task=task,
            cell=jnp.asarray(cell, jnp.int32),
            phase=phase,
            freq=jnp.full((4,), tg.F0),
            feet_prev=jnp.stack([feet, feet]),
            metrics=metrics,
            step_count=jnp.int32(0),
        )
        return state.replace(obs=self._obs(state))  # pyright: ignore[reportAttributeAccessIssue]  # flax adds replace at runtime, untyped

    # ------------------------------------------------------------------ step
    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        """One 60 Hz control step. A finished world is frozen (its reward is 0)."""
        cfg = self.config
        phase, f_res, feet, q_target = self.control(state.genotype, state.phase, action)
        model = self._model(state.hfield, state.task)

        def substep(data, _):
            q, qd = data.qpos[NQ_BASE:], data.qvel[6:]
            tau = self._kp * (q_target - q) - self._kd * qd
            data = mjx.step(model, data.replace(ctrl=tau))
            applied = jnp.clip(tau, -33.5, 33.5)
            return data, (jnp.sum(jnp.square(applied)), jnp.sum(jnp.abs(applied)))

        data, (tau_sq, tau_abs) = jax.lax.scan(
            substep, state.data, None, length=cfg.substeps, unroll=cfg.substep_unroll
        )
        return self.finish_step(
            state, data, phase, f_res, feet, jnp.mean(tau_sq), jnp.mean(tau_abs)
        )

    def control(self, genotype: jax.Array, phase: jax.Array, action: jax.Array):
        """(phases, f_i, foot targets (4, 3), joint targets (12,)) of one control step:
        the TG advanced with the policy's frequency offsets, plus its residuals, then IK."""
        action = jnp.clip(action, -1.0, 1.0)
        f_res = action[12:] * self.config.freq_scale
        phase = tg.advance_phase(phase, f_res, self.config.ctrl_dt)
        feet = self._feet_targets(genotype, phase, action[:12].reshape(4, 3) * self._res_scale)
        return phase, f_res, feet, kinematics.legs_ik(feet)

    def finish_step(
        self, state: EnvState, data, phase, f_res, feet, tau_sq, tau_abs: jax.Array | float = 0.0
    ) -> EnvState:
        """Rewards, termination, NaN flag and observation once the physics of a control
        step has run (``data``: any pytree with ``qpos`` / ``qvel``; ``tau_sq`` /
        ``tau_abs``: means over substeps of the summed squared / absolute applied torques).
        Shared by both backends."""
        new = state.replace(  # pyright: ignore[reportAttributeAccessIssue]  # flax adds replace at runtime, untyped
            data=data,
            phase=phase,
            freq=jnp.maximum(tg.F0 + f_res, 0.0),
            feet_prev=jnp.stack([feet, state.feet_prev[0]]),
            step_count=state.step_count + 1,
        )
        terms = self._reward_terms(new, feet, state.feet_prev, tau_sq, tau_abs)
        reward = sum(terms.values())
        nan = self._diverged(data)
        fell = self._fell(new)
        alive = 1.0 - state.done
        done = jnp.maximum(state.done, jnp.maximum(fell, nan).astype(jnp.float32))
        # Keep a frozen copy of a finished world so NaNs never propagate further.
        data = jax.tree.map(lambda a, b: jnp.where(state.done > 0, a, b), state.data, data)
        reward = jnp.where(nan, 0.0, reward) * alive
        metrics = {k: state.metrics[k] + jnp.where(nan, 0.0, v) * alive for k, v in terms.items()}
        new = new.replace(
            data=data,
            reward=reward,
            done=done,
            nan=jnp.maximum(state.nan, nan * alive),
            metrics=metrics,
        )
        return new.replace(obs=jnp.where(nan, 0.0, self._obs(new)))

    # --------------------------------------------------------------- helpers
    def _model(self, hfield: jax.Array, task: terrain.EnvTask) -> mjx.Model:
        """The model of one world: its heightfield and its ramp's pose."""
        pos, quat = terrain.ramp_pose(task)
        m = self.mjx_model
        return m.replace(
            hfield_data=hfield,
            geom_pos=m.geom_pos.at[self.ramp_geom].set(pos),
            geom_quat=m.geom_quat.at[self.ramp_geom].set(quat),
        )

    def _feet_targets(self, genotype, phase, residual):
        """TG foot targets (Eq. 1) plus the policy residuals, in the hip frames (4, 3)."""
        return tg.foot_targets(genotype, phase, self._hip_y, self.config.foot_height) + residual

    @staticmethod
    def _diverged(data: mjx.Data) -> jax.Array:
        bad = ~(jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel)))
        return (bad | (jnp.max(jnp.abs(data.qvel)) > 200.0)).astype(jnp.float32)

    def _fell(self, state: EnvState) -> jax.Array:
        qpos = state.data.qpos
        up_z = quat_to_mat(qpos[3:7])[2, 2]  # world z of the trunk's z axis
        rpy = quat_to_rpy(qpos[3:7])
        tilted = (
            (jnp.abs(rpy[0]) > self.config.max_tilt)
            | (jnp.abs(rpy[1]) > self.config.max_tilt)
            | (up_z < 0)
        )
        h = terrain.from_hfield_data(state.hfield)
        ground = jnp.maximum(
            terrain.ground_height(h, state.task, qpos[0], qpos[1]),
            terrain.support_top(state.task),
        )
        low = qpos[2] - ground < self.config.min_trunk_height
        return (tilted | low).astype(jnp.float32)

    def base_velocities(self, data: mjx.Data):
        """(world linear velocity, base-frame linear velocity, base-frame angular velocity)."""
        rot = quat_to_mat(data.qpos[3:7])
        v_world = data.qvel[:3]
        return v_world, rot.T @ v_world, data.qvel[3:6]

    @staticmethod
    def reward_terms() -> tuple[str, ...]:
        return ("lin_vel", "yaw_rate", "ang_vel", "smoothness", "torque")

    def _reward_terms(
        self, state: EnvState, feet, feet_prev, tau_sq, tau_abs: jax.Array | float = 0.0
    ) -> dict:
        """The five terms of Eq. (2), each already multiplied by its scale."""
        rc = self.config.reward
        v_world, _, w_base = self.base_velocities(state.data)
        yaw = w_base[2] / rc.yaw_rate_sigma
        d2 = (feet - 2 * feet_prev[0] + feet_prev[1]) / rc.smoothness_scale
        if rc.form == "gaussian":  # the precursor's kernels (config.RewardConfig)
            feet_d2 = feet - 2 * feet_prev[0] + feet_prev[1]
            return {
                "lin_vel": rc.lin_vel
                * (
                    0.5 * jnp.exp(-15.0 * jnp.square(v_world[0] - rc.target_vx))
                    + 0.5 * jnp.exp(-15.0 * jnp.square(v_world[1]))
                ),
                "yaw_rate": rc.yaw_rate * jnp.exp(-10.0 * jnp.square(w_base[2])),
                "ang_vel": rc.ang_vel * jnp.exp(-2.0 * jnp.abs(w_base[0]))
                + rc.pitch_rate * jnp.exp(-2.0 * jnp.abs(w_base[1])),
                "smoothness": -rc.smoothness * jnp.sqrt(jnp.sum(jnp.square(feet_d2)) + 1e-12),
                "torque": -rc.torque * tau_abs,
            }
        return {
            "lin_vel": rc.lin_vel * (1.0 - jnp.abs(v_world[0] - rc.target_vx) / rc.target_vx),
            "yaw_rate": rc.yaw_rate * jnp.maximum(1.0 - jnp.square(yaw), -1.0),
            "ang_vel": -rc.ang_vel * (jnp.square(w_base[0]) + jnp.square(w_base[1])),
            "smoothness": -rc.smoothness * jnp.sum(jnp.square(d2)),
            "torque": -rc.torque * tau_sq,
        }

    def _obs(self, state: EnvState) -> jax.Array:
        """Flat observation: robot state (paper Sec. IV-A) + TG phase, frequency, params."""
        d = state.data
        _, v_base, w_base = self.base_velocities(d)
        q, qd = d.qpos[NQ_BASE:], d.qvel[6:]
        x = state.genotype
        tg_params = (x[:4] - jnp.asarray(tg.TG_LOW[:4])) / jnp.asarray(
            tg.TG_HIGH[:4] - tg.TG_LOW[:4]
        )
        parts = [
            quat_to_rpy(d.qpos[3:7]),  # 3
            v_base,  # 3
            w_base,  # 3
            q,  # 12
            qd * 0.1,  # 12, rad/s scaled to O(1)
            kinematics.legs_fk(q).reshape(-1),  # 12 foot positions, base frame
            jnp.sin(state.phase),  # 4
            jnp.cos(state.phase),  # 4
            state.freq,  # 4
            tg_params,  # 4
            jax.nn.one_hot(tg.gait_index(x), 4),  # 4
        ]
        if self.config.env_encoding:
            parts += [
                jax.nn.one_hot(state.cell // terrain.NUM_VARIANTS, terrain.NUM_TYPES),
                jax.nn.one_hot(state.cell % terrain.NUM_VARIANTS, terrain.NUM_VARIANTS),
            ]
        return jnp.concatenate(parts).astype(jnp.float32)
