"""The A1 in MJX on the grid: stands, walks, falls off beams, reproducible, NaN-safe."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import genotype

from eetg_jax.envs.a1 import terrain

STAND = genotype("swing=0,turn=0,lift=0,y=0,gait=trot")
TROT = genotype("swing=0.08,turn=0,lift=0.05,y=0,gait=trot")
N = terrain.NUM_CELLS
NON_BEAM = slice(0, (terrain.NUM_TYPES - 1) * terrain.NUM_VARIANTS)  # the beam is the last type


@pytest.fixture(scope="module")
def standing(open_loop, all_cells):
    return open_loop(STAND, all_cells)


@pytest.mark.slow
def test_every_cell_runs_in_one_batched_call(standing):
    assert standing.ret.shape == (N,) and np.all(np.isfinite(standing.ret))
    assert not standing.nan.any()


@pytest.mark.slow
def test_stands_still_and_upright_on_every_non_beam_cell(standing, env):
    assert not standing.fell[NON_BEAM].any()
    assert np.all(standing.steps[NON_BEAM] == env.config.episode_steps)  # the full 5 s
    assert np.all(np.abs(standing.distance_x[NON_BEAM]) < 0.05)


@pytest.mark.slow
def test_plain_trot_walks_forward_on_near_flat_slopes(open_loop):
    cells = np.array([9, 10] * 40, np.int32)  # slope cells -0.6 and +0.6 deg
    r = open_loop(TROT, cells)
    assert not r.fell.any()
    assert np.all(r.distance_x >= 0.2), r.distance_x
    assert r.mean_vx.min() > 0.04


@pytest.mark.slow
def test_trot_scores_more_than_standing_on_flat_ground(open_loop, standing):
    r = open_loop(TROT, np.full(80, 10, np.int32))
    assert r.ret[0] > standing.ret[10]


@pytest.mark.slow
def test_feet_outside_the_narrowest_beam_fall_and_the_episode_ends(open_loop, standing):
    wide = genotype("swing=0,turn=0,lift=0.08,y=0.12,gait=trot")
    r = open_loop(wide, np.full(80, 60, np.int32))  # beam 0.25 m wide
    assert r.fell.all()
    assert r.steps.max() < 300
    assert r.ret[0] < standing.ret[10]  # rewards stop when the episode ends
    # a wide beam with feet on it does not fall
    assert not standing.fell[75:].any()


@pytest.mark.slow
def test_same_tg_cell_and_seed_give_the_same_numbers(open_loop):
    cells = np.arange(40, 80, dtype=np.int32).repeat(2)
    a = open_loop(TROT, cells, seed=7, noise=True)
    b = open_loop(TROT, cells, seed=7, noise=True)
    np.testing.assert_array_equal(a.ret, b.ret)
    np.testing.assert_array_equal(a.distance_x, b.distance_x)
    c = open_loop(TROT, cells, seed=8, noise=True)
    assert not np.array_equal(a.ret, c.ret)


@pytest.mark.slow
def test_nan_simulation_is_flagged_and_returns_nan(open_loop):
    x = np.tile(TROT, (N, 1))
    x[3, 0] = np.nan
    r = open_loop(x, np.full(N, 10, np.int32))
    assert r.nan[3] and not r.nan[np.arange(N) != 3].any()
    assert np.isnan(r.ret[3]) and np.isfinite(np.delete(r.ret, 3)).all()
    assert np.isfinite(r.distance_x).all() and r.distance_x[3] == 0.0


@functools.cache
def _standing_state(env):
    """One jitted reset per env (eager MJX ops cost seconds each on CPU)."""
    cell = jnp.int32(10)
    return jax.jit(env.reset)(jnp.asarray(STAND), terrain.cell_task(cell), jax.random.key(0), cell)


@functools.cache
def _jitted_terms(env):
    return jax.jit(env._reward_terms)


def _terms(env, qvel, feet=None, feet_prev=None, tau_sq=0.0):
    st = _standing_state(env)
    st = st.replace(data=st.data.replace(qvel=jnp.asarray(qvel, jnp.float32)))
    feet = jnp.zeros((4, 3)) if feet is None else feet
    feet_prev = jnp.zeros((2, 4, 3)) if feet_prev is None else feet_prev
    return {
        k: float(v) for k, v in _jitted_terms(env)(st, feet, feet_prev, jnp.float32(tau_sq)).items()
    }


@pytest.mark.slow
def test_reward_terms_sign_and_scale(env):
    rc = env.config.reward
    v = np.zeros(18)
    at_target = _terms(env, np.r_[rc.target_vx, v[1:]])
    still = _terms(env, v)
    assert at_target["lin_vel"] == pytest.approx(rc.lin_vel, rel=1e-4)
    assert abs(still["lin_vel"]) < 1e-4  # nothing for standing still
    too_fast = _terms(env, np.r_[2 * rc.target_vx, v[1:]])["lin_vel"]
    assert (
        abs(too_fast) < 1e-4
        and at_target["lin_vel"] > _terms(env, np.r_[0.5 * rc.target_vx, v[1:]])["lin_vel"] > 0
    )
    assert still["yaw_rate"] == pytest.approx(rc.yaw_rate)
    yawing = np.zeros(18)
    yawing[5] = rc.yaw_rate_sigma
    assert abs(_terms(env, yawing)["yaw_rate"]) < 1e-4
    yawing[5] = 10.0
    assert _terms(env, yawing)["yaw_rate"] == pytest.approx(-rc.yaw_rate)  # clipped
    rolling = np.zeros(18)
    rolling[3] = 2.0
    assert _terms(env, rolling)["ang_vel"] == pytest.approx(-4 * rc.ang_vel, rel=1e-4)
    assert still["ang_vel"] == 0.0 and still["smoothness"] == 0.0 and still["torque"] == 0.0
    jerk = jnp.zeros((4, 3)).at[0, 0].set(rc.smoothness_scale)  # one 1-unit second difference
    assert _terms(env, v, feet=jerk)["smoothness"] == pytest.approx(-rc.smoothness, rel=1e-4)
    assert _terms(env, v, tau_sq=100.0)["torque"] == pytest.approx(-100 * rc.torque, rel=1e-5)


@pytest.mark.slow
def test_precursor_reward_preset_and_what_standing_still_earns(env):
    """--set reward=qd_pmtg selects QD_PMTG's Gaussian kernels and weights; standing still
    earns ~84 % of the best step there, against 1/6 under the default tent reward."""
    from eetg_jax.config import EnvConfig, apply_overrides
    from eetg_jax.envs.a1.env import A1Env

    g_env = A1Env(apply_overrides(EnvConfig(episode_seconds=5.0), ["reward=qd_pmtg"]))
    rc = g_env.config.reward
    assert (
        rc.form,
        rc.lin_vel,
        rc.yaw_rate,
        rc.ang_vel,
        rc.pitch_rate,
        rc.smoothness,
        rc.torque,
    ) == ("gaussian", 0.05, 0.05, 0.005, 0.01, 0.025, 0.0002)
    v = np.zeros(18)
    best = sum(_terms(g_env, np.r_[rc.target_vx, v[1:]]).values())
    assert best == pytest.approx(rc.max_step_reward(), rel=1e-4)
    assert g_env.config.max_episode_reward() == pytest.approx(0.115 * 300)
    still = sum(_terms(g_env, v).values()) / rc.max_step_reward()
    assert still == pytest.approx(
        (0.05 * (0.5 * np.exp(-15 * 0.09) + 0.5) + 0.065) / 0.115, rel=1e-4
    )
    assert sum(_terms(env, v).values()) / env.config.reward.max_step_reward() == pytest.approx(
        1 / 6, rel=1e-4
    )
    assert (
        _terms(g_env, v, tau_sq=100.0)["torque"] == 0.0
    )  # the L1 torque term reads tau_abs, not tau_sq
    with pytest.raises(ValueError, match="unknown preset 'nope'; allowed: default, qd_pmtg"):
        apply_overrides(EnvConfig(), ["reward=nope"])
    with pytest.raises(ValueError, match="reward.form 'box' is not allowed"):
        apply_overrides(EnvConfig(), ["reward.form=box"])


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["mjx", "c"])
def test_observation_hook_records_every_step_and_changes_nothing(backend):
    """make_rollout(observe=...) stacks the hook's pytree at reset and after each step
    (render's qpos, bench's clearances) and leaves the episode's numbers as they were, in
    either engine (the clips of a run show the physics it trained in)."""
    from eetg_jax import rollout as R
    from eetg_jax.config import EnvConfig
    from eetg_jax.envs.a1.env import A1Env

    env = A1Env(EnvConfig(episode_seconds=0.25, backend=backend))
    cells = jnp.array([10, 75, 30], jnp.int32)
    tasks, keys = R.cell_batch(cells, jax.random.key(0), noise=True)
    genotypes = jnp.asarray(np.stack([TROT, TROT, STAND]))
    plain = R.make_rollout(env)(genotypes, tasks, keys, cells)
    seen = R.make_rollout(env, observe=lambda s: {"qpos": s.data.qpos, "done": s.done})(
        genotypes, tasks, keys, cells
    )
    # The rollout with the hook is another jitted program (more outputs), which XLA may fuse
    # and round otherwise: floats to a few ulps (contact grows them: 1.6e-6 relative after
    # 15 steps, test_sharding.py), counts and flags exactly.
    for a, b in zip(
        jax.tree.leaves(plain), jax.tree.leaves(seen._replace(observed=None)), strict=True
    ):
        a, b = np.asarray(a), np.asarray(b)
        if np.issubdtype(a.dtype, np.floating):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
        else:
            np.testing.assert_array_equal(a, b)
    qpos, done = np.asarray(seen.observed["qpos"]), np.asarray(seen.observed["done"])
    assert qpos.shape == (16, 3, 19) and done.shape == (16, 3)  # reset + 15 steps, 3 worlds
    reset = jax.jit(jax.vmap(env.reset))(genotypes, tasks, keys, cells)
    np.testing.assert_allclose(qpos[0], np.asarray(reset.data.qpos), atol=1e-6)  # ditto
    np.testing.assert_allclose(qpos[-1, :, 0] - qpos[0, :, 0], plain.distance_x, atol=1e-6)
    np.testing.assert_array_equal(done[-1] > 0, np.asarray(plain.fell | plain.nan))
    if backend == "c":  # the C state is qpos and qvel: a hook reading more is told so
        with pytest.raises(ValueError, match="read 'xpos': on env.backend=c .* qpos and qvel"):
            R.make_rollout(env, observe=lambda s: s.data.xpos)(genotypes, tasks, keys, cells)
