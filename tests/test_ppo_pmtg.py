"""PPO-PMTG (algorithms/ppo_pmtg.py) on tiny budgets (0.5 s episodes, 4 worlds, 16-unit
networks): brax's own ``ppo.train`` runs on the grid env and a chunk's training epoch is
its epoch bit for bit; a killed run resumes to the end of an uninterrupted one; the
budget is spent as stated; the deployment is the paper's protocol."""

import dataclasses
import functools
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax import driver
from eetg_jax.algorithms import base, ppo_pmtg, registry
from eetg_jax.config import EnvConfig
from eetg_jax.run_io import read_history

TINY_PPO = ppo_pmtg.SMOKE_PPO
# 40 steps a training step, 3 a chunk: 120 steps = 4 episodes of 30; 12 episodes = 3 chunks.
TINY = ppo_pmtg.PPOPMTGConfig(
    env=EnvConfig(episode_seconds=0.5, env_encoding=True, backend="mjx"),
    ppo=TINY_PPO,
    policy_episodes=12,
    ppo_chunk=3,
    eval_replications=1,
    eval_batch=80,
)


@pytest.fixture(scope="module")
def pieces():
    return ppo_pmtg.build(TINY)


@pytest.mark.slow
def test_ppo_train_runs_on_the_grid_and_a_chunk_is_its_epoch(pieces, monkeypatch, capsys):
    """The CPU smoke test: brax's ppo.train, unchanged, for 8 training steps (320 env
    steps) on GridEnv; then the same epoch through ppo_pmtg.training_epoch from the same
    keys and initial state gives the same parameters, every bit."""
    from brax.envs.wrappers import training as brax_training
    from brax.training.agents.ppo import train as ppo_train

    monkeypatch.setattr(jax, "device_put_replicated", ppo_pmtg.device_put_replicated, raising=False)
    p, grid, steps, seed = TINY_PPO, pieces.grid, 8, 3
    t0 = time.time()
    logged = {}
    _, params, _ = ppo_train.train(
        grid,
        num_timesteps=steps * p.env_steps_per_training_step,
        episode_length=grid.episode_steps,
        **p.train_kwargs(),
        seed=seed,
        num_evals=1,  # one training epoch, no evaluator (its own compile)
        run_evals=False,
        progress_fn=lambda step, metrics: logged.update(step=step, **metrics),
    )
    with capsys.disabled():
        print(f"\nppo.train, {logged['step']} env steps: {time.time() - t0:.1f} s wall")
    assert logged["step"] == steps * p.env_steps_per_training_step == 320
    assert np.isfinite(float(logged["training/total_loss"]))

    # ppo.train's keys (one process, one device), its initial state and its reset worlds.
    global_key, local_key = jax.random.split(jax.random.PRNGKey(seed))
    local_key, key_env, _ = jax.random.split(jax.random.fold_in(local_key, 0), 3)
    ts = ppo_pmtg.init_training_state(pieces, global_key)
    env = brax_training.wrap(grid, episode_length=grid.episode_steps)
    env_state = jax.jit(env.reset)(jax.random.split(key_env, p.num_envs))
    epoch_key = jax.random.split(jax.random.split(local_key)[0], 1)[0]
    epoch = functools.partial(
        ppo_pmtg.training_epoch, env, pieces.networks, pieces.optimizer, p, steps
    )
    ts, _, metrics = jax.jit(epoch)(ts, env_state, epoch_key)
    ours = (ts.normalizer_params, ts.params.policy, ts.params.value)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(ours), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert float(metrics["ppo/env_steps"]) == 320 and int(metrics["ppo/episodes_ended"]) >= 1


def _state_leaves(summary):
    return [np.asarray(a) for a in jax.tree.leaves(summary["state"])]


@pytest.mark.slow
def test_a_killed_run_resumes_to_the_end_of_an_uninterrupted_one(pieces, tmp_path):
    whole = driver.run_algorithm(
        "ppo_pmtg", TINY, str(tmp_path / "whole"), progress=False, pieces=pieces
    )
    stopped = driver.run_algorithm(
        "ppo_pmtg",
        TINY,
        str(tmp_path / "killed"),
        progress=False,
        stop_after=1,
        evaluate=False,
        pieces=pieces,
    )
    assert stopped["stopped_after"] == 1
    resumed = driver.run_algorithm(
        "ppo_pmtg",
        TINY,
        str(tmp_path / "killed"),
        resume=True,
        progress=False,
        evaluate=False,
        pieces=pieces,
    )
    for a, b in zip(_state_leaves(whole), _state_leaves(resumed), strict=True):
        np.testing.assert_array_equal(a, b)
    rows = read_history(tmp_path / "whole")
    again = read_history(tmp_path / "killed")
    drop = ("wall_seconds",)
    assert [{k: v for k, v in r.items() if k not in drop} for r in rows] == [
        {k: v for k, v in r.items() if k not in drop} for r in again
    ]
    # The budget, as stated: 3 chunks x 120 steps = 12 episodes of 30 steps.
    ep = whole["episodes"]
    assert (ep["tg_optimisation"], ep["policy_optimisation"], ep["total"]) == (0, 12, 12)
    assert [r["evaluations"] for r in rows] == [4, 8, 12]
    assert [r["ppo/env_steps"] for r in rows] == [120, 120, 120]
    # Every chunk's policy on the fixed set, the TG alone beside it; the paper's protocol.
    assert all(np.isfinite(r["fixed_eval/mean_return"]) for r in rows)
    assert all(np.isfinite(r["fixed_eval/tg_mean_return"]) for r in rows)
    assert (tmp_path / "whole" / "ppo_return.png").is_file()
    ev = json.loads((tmp_path / "whole" / "evaluation.json").read_text())
    returns = np.load(tmp_path / "whole" / "evaluation.npz")["returns"]
    assert ev["replications"] == 1 and returns.shape == (80, 1)
    assert np.isfinite(returns).all()


@pytest.mark.slow
def test_the_deployed_policy_is_ppos_mean_action(pieces):
    """deploy_network on the deployable view (through ARS's clipped normaliser) acts as
    brax's deterministic PPO policy on the raw observation."""
    from brax.training.agents.ppo import networks as ppo_networks

    from eetg_jax import scoring

    state = ppo_pmtg.initial_state(TINY, pieces)
    ts = state.ppo
    # statistics away from the identity, and observations past ARS's clip of 5
    norm = ts.normalizer_params.replace(
        mean=jnp.linspace(-1, 1, 89), std=jnp.linspace(0.5, 2.0, 89)
    )
    ts = ts.replace(normalizer_params=norm)
    obs = 30.0 * jax.random.normal(jax.random.key(1), (5, 89))
    view = ppo_pmtg.deployable(pieces, ts)
    ours = scoring.policy_fn(pieces.deploy_net)((view.policy_params, view.normalizer), obs)
    make_policy = ppo_networks.make_inference_fn(pieces.networks)
    theirs, _ = make_policy((norm, ts.params.policy, ts.params.value), deterministic=True)(
        obs, jax.random.PRNGKey(0)
    )
    np.testing.assert_array_equal(np.asarray(ours), np.asarray(theirs))


@pytest.mark.parametrize("distribution", ["tanh_normal", "normal"])
def test_a_small_policy_init_scales_the_output_layer_only(distribution):
    """ppo.policy_init_scale scales the policy's output layer at initialisation, so its
    mean (and tanh_normal's std logits) start that much nearer zero, the plain TG; every
    other layer and the value network are brax's own init, bit for bit."""
    from brax.training.acme import running_statistics, specs

    base_ppo = dataclasses.replace(TINY_PPO, distribution_type=distribution)
    pieces = {
        s: ppo_pmtg.build(
            dataclasses.replace(TINY, ppo=dataclasses.replace(base_ppo, policy_init_scale=s))
        )
        for s in (1.0, 0.01)
    }
    key = jax.random.PRNGKey(7)
    full, small = (ppo_pmtg.init_training_state(pieces[s], key) for s in (1.0, 0.01))
    for a, b in zip(
        jax.tree.leaves(full.params.value), jax.tree.leaves(small.params.value), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    out = "Dense_0" if distribution == "normal" else f"hidden_{len(TINY_PPO.policy_hidden)}"
    for name, layer in full.params.policy["params"].items():
        for a, b in zip(
            jax.tree.leaves(layer),
            jax.tree.leaves(small.params.policy["params"][name]),
            strict=True,
        ):
            want = 0.01 * np.asarray(a) if name == out else np.asarray(a)
            np.testing.assert_array_equal(np.asarray(b), np.asarray(want, np.float32))
    # the network's outputs (the Gaussian's mean, and tanh_normal's std logits) are 0.01x
    norm = running_statistics.init_state(specs.Array((89,), jnp.float32))
    obs = jax.random.normal(jax.random.key(1), (5, 89))
    apply = pieces[1.0].networks.policy_network.apply
    logits = [np.asarray(apply(norm, ts.params.policy, obs)) for ts in (full, small)]
    if distribution == "normal":  # (mean, std): the learnt std starts at init_noise_std
        np.testing.assert_array_equal(logits[1][1], logits[0][1])
        logits = [x[0] for x in logits]
    np.testing.assert_allclose(logits[1], 0.01 * logits[0], rtol=1e-4, atol=1e-7)
    assert np.abs(logits[0]).max() > 0.1  # brax's own init is not already near zero


def test_configs_refuse_what_ppo_cannot_run():
    with pytest.raises(ValueError, match=r"ppo\.policy_init_scale.*1\.5"):
        dataclasses.replace(TINY_PPO, policy_init_scale=1.5)
    with pytest.raises(ValueError, match="only MJX"):
        dataclasses.replace(TINY, env=dataclasses.replace(TINY.env, backend="c")).validate()
    with pytest.raises(ValueError, match="whole number"):
        dataclasses.replace(TINY, ppo_chunk=2).validate()  # 80 steps: not whole 30-step episodes
    with pytest.raises(ValueError, match="holds no PPO training step"):
        dataclasses.replace(TINY, policy_episodes=1).validate()
    with pytest.raises(ValueError, match="multiple of ppo.num_envs"):
        dataclasses.replace(TINY_PPO, num_envs=3)
    with pytest.raises(ValueError, match="one device"):
        dataclasses.replace(TINY, num_devices=2).validate()
    with pytest.raises(ValueError, match="expected one of tanh_normal, normal"):
        dataclasses.replace(TINY_PPO, distribution_type="beta")
    with pytest.raises(ValueError, match="acts only with ppo.distribution_type=normal"):
        dataclasses.replace(TINY_PPO, init_noise_std=0.1)  # brax would ignore it silently
    normal = dataclasses.replace(TINY_PPO, distribution_type="normal", init_noise_std=0.1)
    assert normal.network_kwargs()["init_noise_std"] == 0.1


def test_presets_spend_eetgs_episodes_in_whole_chunks():
    """At Table I x 1 and x 0.0002 (`make baselines`): EETG's total episodes, whole
    chunks, the shortfall under one chunk; `make baselines` leaves PPO-PMTG out unless
    named."""
    paper = driver.resolve_config("ppo_pmtg", "paper", budget_scale=1.0)
    assert paper.policy_episodes == sum(base.PAPER_BUDGETS["eetg"]) == 4_992_000
    assert paper.ppo_plan() == (609, 15) and paper.chunk_episodes() == 8_192
    small = driver.resolve_config("ppo_pmtg", "small", budget_scale=driver.SMALL_BUDGET_SCALE)
    chunks, _ = small.ppo_plan()
    assert (chunks, small.chunk_episodes()) == (7, 128)
    assert 0 <= small.policy_episodes - chunks * small.chunk_episodes() < small.chunk_episodes()
    assert "ppo_pmtg" in registry.ALGORITHMS and "ppo_pmtg" not in registry.TABLE_I
    assert len(registry.TABLE_I) == 7
