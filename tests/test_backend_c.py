"""The MuJoCo C backend (rollout_c.py) against the MJX path: same PD law, same states over
the first control steps, same returns over many worlds (tolerances: docs/benchmarks.md)."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import genotype, open_loop_runner

from eetg_jax import rollout as R
from eetg_jax import rollout_c as RC
from eetg_jax.config import EnvConfig, apply_overrides
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env, load_mj_model

STAND = "swing=0,turn=0,lift=0,y=0,gait=trot"
STEP = "swing=0.04,turn=0,lift=0.04,y=0,gait=trot"
# Per-step parity over the first PARITY_STEPS control steps (1/6 s): MJX (float32, the
# column collider) and MuJoCo C (float64, the column boxes) agree to 1e-7 m (trunk) and
# 5e-7 rad (joints) there, every beam variant included (measured 2026-12-17; before the
# column contact, 0.9 mm and 0.005 rad).
PARITY_STEPS = 10
TRUNK_POS_TOL = 0.005  # m
TRUNK_QUAT_TOL = 0.01
JOINT_TOL = 0.03  # rad
# Median return over the worlds that fell in neither backend (5 s episodes, 80 cells).
MEDIAN_RETURN_TOL = 0.25  # relative to |MJX median| (measured gaps: docs/benchmarks.md)


@pytest.fixture(scope="session")
def c_env(env):
    return A1Env(dataclasses.replace(env.config, backend="c"))


def _worlds(specs, variants=(19,)):
    """(genotypes, tasks, keys, cells): each spec on each type's variants, no noise."""
    cells = np.array(
        [t * terrain.NUM_VARIANTS + v for t in range(terrain.NUM_TYPES) for v in variants],
        np.int32,
    )
    g = np.concatenate([np.tile(genotype(s), (cells.size, 1)) for s in specs])
    cells = jnp.asarray(np.tile(cells, len(specs)))
    tasks, keys = R.cell_batch(cells, jax.random.key(3), noise=False)
    return jnp.asarray(g, jnp.float32), tasks, keys, cells


def test_position_actuators_apply_the_mjx_pd_law():
    """One control step: C position actuators (gain kp, bias -kp q - kd qd, force range
    +-33.5) give the motor + tau = clip(kp (q* - q) - kd qd) step of the MJX path."""
    cfg = EnvConfig()
    motor, pos = load_mj_model(cfg), RC.load_c_model(cfg)
    kp, kd = np.tile(cfg.kp, 4), np.tile(cfg.kd, 4)
    dm, dp = mujoco.MjData(motor), mujoco.MjData(pos)
    rng = np.random.default_rng(0)
    for d in (dm, dp):
        d.qpos[:] = motor.qpos0
        d.qpos[2] = 0.4
    target = motor.qpos0[7:] + rng.uniform(-0.5, 0.5, 12)  # large errors: torques saturate
    for _ in range(4):
        tau = kp * (target - dm.qpos[7:]) - kd * dm.qvel[6:]
        dm.ctrl[:] = tau
        dp.ctrl[:] = target
        mujoco.mj_step(motor, dm)
        mujoco.mj_step(pos, dp)
        np.testing.assert_allclose(dp.sensordata, np.clip(tau, -33.5, 33.5), atol=1e-9)
    assert np.abs(np.clip(tau, -33.5, 33.5)).max() == 33.5
    np.testing.assert_allclose(dp.qpos, dm.qpos, atol=1e-12)
    np.testing.assert_allclose(dp.qvel, dm.qvel, atol=1e-9)


def _step_world(edge: str) -> np.ndarray:
    """Column heights (NX, NY) of a world where the columns under the standing robot
    (feet at x = +-0.183 m, y = +-0.132 m) are no plane: "riser" a 5 cm up-step at
    x = 0.02 m, between the front and the rear feet; "nosing" a 5 cm step down at
    x = 0.18 m, the front feet's centres 3 mm past its edge; "beam" the right feet's
    centres 2 mm past a y-facing edge (y = -0.13 m) with the beam's 1 m drop beyond;
    "wall" a 5 cm up-step at x = 0.22 m just before the front feet, into which the
    stepping TG's first swing (its right front foot at x = 0.223 m) drives a foot: a
    centre inside the higher column, 2.7 cm below its top."""
    h = np.zeros((terrain.NX, terrain.NY), np.float32)
    if edge == "riser":
        h[terrain.XS > 0.02] = 0.05
    elif edge == "wall":
        h[terrain.XS > 0.22] = 0.05
    elif edge == "nosing":
        h[terrain.XS > 0.18] = -0.05
    else:
        h[:, terrain.YS < -0.13] = -terrain.BEAM_DROP
    return h


# The per-step test's worlds: every beam variant (at 0-1 the feet stand on the beam's
# edges), the other types' extremes; then the non-plane worlds of _step_world.
STEP_CELLS = [t * terrain.NUM_VARIANTS + v for t in range(3) for v in (0, 19)] + list(
    range(3 * terrain.NUM_VARIANTS, terrain.NUM_CELLS)
)
EDGES = ("riser", "nosing", "beam", "wall")
EDGE_STEPS = 30  # control steps (0.5 s) in the non-plane worlds
# MJX (float32) against C (float64) in the non-plane worlds over EDGE_STEPS: measured
# 2026-12-17 3e-7 m (trunk), 2e-6 rad (joints); the MJX collider before the box-by-box one
# (docs/choices.md, "Contact") gave 0.053 m and 0.16 rad in "wall" (it pushed the foot up by
# the step height, C out of the riser).
EDGE_TRUNK_TOL = 0.001  # m
EDGE_JOINT_TOL = 0.01  # rad


@pytest.fixture(scope="module")
def both_engines(env, c_env):
    """(labels, MJX qpos [B, T, nq], C qpos [B, T, nq]) of the standing and the stepping
    TG over STEP_CELLS and the non-plane worlds, EDGE_STEPS control steps from the same
    spawn (over the riser world the robot spawns 5 cm higher, above its upper tread)."""
    from mujoco import mjx

    n_real = len(STEP_CELLS)
    # the non-plane worlds' task: flat stairs (no ramp; the fall check reads the columns)
    cells = jnp.asarray(STEP_CELLS + [terrain.NUM_VARIANTS] * len(EDGES), jnp.int32)
    tasks, keys = R.cell_batch(cells, jax.random.key(3), noise=False)
    tasks = tasks._replace(param=tasks.param.at[n_real:].set(0.0))
    custom = jnp.stack(
        [jnp.zeros(terrain.NX * terrain.NY)] * n_real
        + [terrain.to_hfield_data(jnp.asarray(_step_world(e))) for e in EDGES]
    )
    lift = jnp.asarray([0.0] * n_real + [0.05 if e == "riser" else 0.0 for e in EDGES])
    is_custom = jnp.arange(cells.size) >= n_real
    g = jnp.asarray(np.concatenate([np.tile(genotype(s), (cells.size, 1)) for s in (STAND, STEP)]))
    tasks, keys, cells, custom, lift, is_custom = jax.tree.map(
        lambda a: jnp.concatenate([a, a]), (tasks, keys, cells, custom, lift, is_custom)
    )
    labels = [
        f"{spec}@{w}"
        for spec in ("stand", "step")
        for w in [terrain.cell_name(c) for c in STEP_CELLS] + list(EDGES)
    ]

    @jax.jit
    def mjx_run(g, tasks, keys, cells, custom, is_custom, lift):
        def one(g, task, key, cell, hf_custom, use, dz):
            hf, phase, feet, qpos = env.spawn(g, task, key)
            hf = jnp.where(use, hf_custom, hf)
            qpos = qpos.at[2].add(dz)
            data = mjx.forward(env._model(hf, task), env._data0.replace(qpos=qpos))
            s = env.initial_state(data, hf, g, task, cell, phase, feet)

            def step(s, _):
                s = env.step(s, jnp.zeros(env.action_size))
                return s, s.data.qpos

            return jax.lax.scan(step, s, None, length=EDGE_STEPS)[1], hf, qpos, phase

        return jax.vmap(one)(g, tasks, keys, cells, custom, is_custom, lift)

    mjx_q, hfield, qpos0, phase0 = mjx_run(g, tasks, keys, cells, custom, is_custom, lift)
    zero = jnp.zeros((g.shape[0], c_env.action_size))

    def plan(phase, _):
        phase, _, _, q_t = jax.vmap(c_env.control)(g, phase, zero)
        return phase, q_t

    _, q_t = jax.lax.scan(plan, phase0, None, length=EDGE_STEPS)
    world = jax.vmap(terrain.terrain_vector)(hfield, tasks)
    b, nv = g.shape[0], c_env.mj_model.nv
    c_q, _, _, _ = RC.physics_for(c_env.config).simulate(
        np.asarray(qpos0, np.float64),
        np.zeros((b, nv)),
        np.zeros((b, nv)),
        np.swapaxes(np.asarray(q_t, np.float64), 0, 1),
        np.asarray(world),
        np.asarray(jax.vmap(RC._fingerprint)(world), np.float64),
        np.ones(b, bool),
    )
    return labels, np.asarray(mjx_q), c_q


def _gaps(mjx_q, c_q):
    """Per world: the largest trunk position, trunk quaternion and joint gaps."""
    d = np.abs(c_q - mjx_q)
    return d[..., :3].max((1, 2)), d[..., 3:7].max((1, 2)), d[..., 7:].max((1, 2))


@pytest.mark.slow
def test_per_step_states_match_mjx_over_the_first_control_steps(both_engines):
    """Every beam variant (at 0-1 the feet stand on its edges) and the other types'
    extremes, standing and stepping, over the first PARITY_STEPS control steps."""
    labels, mjx_q, c_q = both_engines
    real = [i for i, lab in enumerate(labels) if lab.split("@")[1] not in EDGES]
    np.testing.assert_array_equal(np.isfinite(c_q), True)
    pos, quat, joint = _gaps(mjx_q[real, :PARITY_STEPS], c_q[real, :PARITY_STEPS])
    assert pos.max() < TRUNK_POS_TOL, (labels[real[pos.argmax()]], pos.max())
    assert quat.max() < TRUNK_QUAT_TOL, (labels[real[quat.argmax()]], quat.max())
    assert joint.max() < JOINT_TOL, (labels[real[joint.argmax()]], joint.max())


@pytest.mark.slow
def test_robot_astride_a_riser_and_on_edges_agrees_in_both_engines(both_engines):
    """Where the columns under the robot are no plane (_step_world; EDGES), MJX's box-by-box
    collider and C agree over EDGE_STEPS control steps within EDGE_TRUNK_TOL (trunk) and
    EDGE_JOINT_TOL (joints) (docs/choices.md, "Contact")."""
    labels, mjx_q, c_q = both_engines
    idx = [i for i, lab in enumerate(labels) if lab.split("@")[1] in EDGES]
    pos, quat, joint = _gaps(mjx_q[idx], c_q[idx])
    assert pos.max() < EDGE_TRUNK_TOL, (labels[idx[pos.argmax()]], pos.max())
    assert quat.max() < TRUNK_QUAT_TOL, (labels[idx[quat.argmax()]], quat.max())
    assert joint.max() < EDGE_JOINT_TOL, (labels[idx[joint.argmax()]], joint.max())


@pytest.fixture(scope="session")
def c_open_loop(c_env):
    return open_loop_runner(c_env)


@pytest.mark.slow
@pytest.mark.parametrize("spec", [STAND, STEP])
def test_median_return_matches_mjx_over_all_cells(spec, open_loop, c_open_loop, all_cells):
    mjx_res = open_loop(genotype(spec), all_cells, seed=1, noise=True)
    c_res = c_open_loop(genotype(spec), all_cells, seed=1, noise=True)
    assert not c_res.nan.any() and not mjx_res.nan.any()
    ok = ~mjx_res.fell & ~c_res.fell
    assert ok.mean() > 0.7  # TGs that do not fall
    m_mjx, m_c = np.median(mjx_res.ret[ok]), np.median(c_res.ret[ok])
    assert abs(m_c - m_mjx) <= MEDIAN_RETURN_TOL * abs(m_mjx), (m_c, m_mjx)


@pytest.mark.slow
def test_policy_path_equals_open_loop_under_a_zero_policy_and_keeps_obs(c_env):
    genotypes, tasks, keys, cells = _worlds((STEP,))
    short = A1Env(dataclasses.replace(c_env.config, episode_seconds=0.2))
    a = R.make_rollout(short)(genotypes, tasks, keys, cells)
    zero = R.make_rollout(
        short, policy_fn=lambda p, o: p * jnp.zeros(16), params_axis=None, keep_obs=True
    )
    b = zero(genotypes, tasks, keys, cells, jnp.float32(1.0))
    np.testing.assert_allclose(np.asarray(b.ret), np.asarray(a.ret), atol=1e-6)
    assert b.obs.shape == (short.config.episode_steps, 4, short.observation_size)
    assert b.obs_mask.shape == (short.config.episode_steps, 4)


@pytest.mark.slow
def test_a_mujoco_warning_is_flagged_like_a_nan(c_env):
    """A world whose physics raises a MuJoCo warning (here: a velocity over mjMAXVAL,
    which MuJoCo answers by resetting the world) is NaN from then on; others run on."""
    genotypes, tasks, keys, cells = _worlds((STAND,))
    s0, hfield, fp, _ = RC._initial(c_env, genotypes, tasks, keys, cells)
    b, nv = genotypes.shape[0], c_env.mj_model.nv
    qpos = np.asarray(s0.data.qpos, np.float64)
    qvel = np.zeros((b, nv))
    qvel[0, 0] = 1e11
    targets = np.tile(qpos[:, None, 7:], (1, 3, 1))
    q, v, _, _ = RC.physics_for(c_env.config).simulate(
        qpos,
        qvel,
        np.zeros((b, nv)),
        targets,
        np.asarray(hfield),
        np.asarray(fp, np.float64),
        np.ones(b, bool),
    )
    assert np.isnan(q[0]).all() and np.isnan(v[0]).all()
    assert np.isfinite(q[1:]).all()
    state = jax.tree.map(lambda a: a[0], s0)
    s1 = c_env.finish_step(
        state,
        RC.QData(jnp.asarray(q[0, 0], jnp.float32), jnp.asarray(v[0, 0], jnp.float32)),
        state.phase,
        jnp.zeros(4),
        state.feet_prev[0],
        jnp.float32(0.0),
    )
    assert float(s1.nan) == 1.0 and float(s1.reward) == 0.0


def test_unknown_backend_is_an_error_naming_the_allowed_ones():
    with pytest.raises(ValueError, match="auto, mjx, c"):
        apply_overrides(EnvConfig(), ["backend=warp"])


def test_table1_carries_the_reevaluation_and_its_gap_side_by_side(tmp_path):
    from eetg_jax import report, sim_to_sim

    assert sim_to_sim.tag_of("c", ["env.solver_iterations=50"]) == "c-solver_iterations50"
    returns = np.ones((terrain.NUM_CELLS, 2))
    results = {
        "eetg": {
            "returns": returns,
            "episodes": {"tg_optimisation": 1, "policy_optimisation": 2, "total": 3},
        }
    }
    med = {t: 1.0 for t in terrain.ENV_TYPES}
    reeval = {
        "eetg": {
            "median_return_reevaluated": {t: 0.5 for t in terrain.ENV_TYPES},
            "gap": sim_to_sim.gaps(med, {t: 0.5 for t in terrain.ENV_TYPES}),
        }
    }
    report.write_table(results, tmp_path, reeval)
    header, row = (tmp_path / "table1.csv").read_text().splitlines()
    assert header.endswith("gap_uneven,gap_beam") and "reevaluated_slope" in header
    assert row.split(",")[-1] == "-0.50" and row.split(",")[-5] == "0.50"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["eetg_itr_policy", "cmaes_pmtg_ind"])
def test_algorithms_run_end_to_end_on_the_c_backend(name, tmp_path):
    """--set env.backend=c reaches MAP-Elites / CMA-ES (vmapped over cells) / ARS scans
    and the evaluation; a C rollout inside them is a pure_callback."""
    from test_baselines import TINY_BUDGETS, tiny_config

    from eetg_jax import driver

    cfg = tiny_config(name)
    cfg = dataclasses.replace(
        cfg,
        env=dataclasses.replace(cfg.env, backend="c", episode_seconds=0.25),
        eval_replications=1,
    )
    summary = driver.run_algorithm(name, cfg, str(tmp_path / name), progress=False)
    assert (
        summary["episodes"]["tg_optimisation"],
        summary["episodes"]["policy_optimisation"],
    ) == TINY_BUDGETS[name]
    assert np.isfinite(summary["final"]["ars/mean_return"])
    assert all(np.isfinite(v) for v in summary["evaluation"]["median_return"].values())


@pytest.mark.slow
def test_per_cell_stages_in_groups_of_cells_give_the_same_numbers(monkeypatch):
    """The Ind. stages hand MuJoCo C their 80 cells in groups when 80 cells x 2N worlds
    would not fit one call's memory (planning.cells_per_call): one per-cell ARS iteration
    and one Ind. CMA-ES generation in groups of cells end in the all-at-once states bit for
    bit (the same keys, the same worlds, only the batch differs)."""
    from eetg_jax import scoring, tg
    from eetg_jax.algorithms import planning, policy_stages, tg_stages
    from eetg_jax.algorithms.base import PolicySpec
    from eetg_jax.es import ars, cma_es

    env = A1Env(EnvConfig(backend="c", episode_seconds=0.1))
    config = ars.ARSConfig(num_directions=2, top_directions=1, noise_std=0.01)
    monkeypatch.setattr(RC, "WORLDS_PER_CALL", 40)  # 4 worlds a cell: groups of 10 cells
    assert planning.cells_per_call(env, 2 * config.num_directions) == 10
    assert planning.cells_per_call(env, 3) == 10  # 13 would not divide the 80
    assert planning.cells_per_call(A1Env(EnvConfig(backend="mjx")), 4) is None
    assert planning.cells_per_call(env, 1000) == 1  # over the limit: one cell a call
    net = PolicySpec(hidden=(8,)).network(env)
    evaluate_fn = scoring.make_ars_evaluate_fn(env, net, noise=True)
    states = policy_stages.ars_start(jax.random.key(1), env, net, config, independent=True)
    genotypes = planning.stack_cells(jnp.asarray(genotype(STEP)))
    key = jax.random.key(2)

    def ars_iteration(group):
        f = jax.jit(
            lambda k, s: policy_stages.per_cell_ars_iteration(
                k, s, genotypes, evaluate_fn, config, group
            )
        )
        return jax.device_get(f(key, states))

    whole, grouped = ars_iteration(None), ars_iteration(10)
    assert jax.tree.all(jax.tree.map(np.array_equal, whole, grouped))
    assert not np.array_equal(whole[0].policy_params, states.policy_params)  # it moved

    cma = cma_es.CMAConfig(population_size=3)
    es, params = cma_es.make_cma(cma, tg.GENOTYPE_SIZE)
    score = scoring.make_tg_scoring_fn(env, noise=False)
    start = jax.vmap(lambda k: cma_es.cma_init(k, es, params, tg.GENOTYPE_SIZE))(
        jax.random.split(key, planning.NUM_CELLS)
    )

    def generation(group):
        f = jax.jit(
            lambda k, s: tg_stages.cma_scan(
                k, s, es, params, score, cma, True, num_steps=1, cells_per_call=group
            )
        )
        return jax.device_get(f(key, start))

    (whole, m_whole), (grouped, m_grouped) = generation(None), generation(10)
    assert jax.tree.all(jax.tree.map(np.array_equal, whole, grouped))
    # the logged means over cells are summed in another order: equal to float32's last bits
    assert jax.tree.all(jax.tree.map(lambda a, b: np.allclose(a, b, rtol=1e-6), m_whole, m_grouped))
