"""The grid as a brax env (envs/a1/brax_env.py): one episode through brax's own wrappers
(``brax.envs.training.wrap``: vmap, episode, auto-reset) is ``rollout.make_rollout``'s
episode on the same cell, noise, terrain key and policy, bit for bit.

The comparison runs in a subprocess (this file as a script) with XLA's
while-loop-invariant-code-motion pass off: the two programs' loop nests differ (brax's
EpisodeWrapper wraps each step in a scan of ``action_repeat``), and with the pass on (the
default) it hoists their invariant work differently, so the episodes part by float32
rounding from the second control step on, and contact grows it: measured on these 8
worlds under the suite's flags, the same episode lengths and returns within 1.1e-3 (7e-5
relative) after 2 s; an ulp can also flip a contact and part two episodes by more. With
the pass off both compute the same arithmetic, and this test asks for every bit.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TG = "swing=0.08,turn=0,lift=0.05,y=0,gait=trot"  # pmtg.FIXED_TG
SECONDS = 2.0  # 120 control steps: the walkers leave the flat start pad
WORLDS = 8  # from PRNGKey(0): cells 41, 37, 69, 15, 20, 38, 51, 61 (all four types)
NO_LICM = "--xla_disable_hlo_passes=while-loop-invariant-code-motion"


def compare(out: Path) -> None:
    """One episode of WORLDS worlds through brax's wrappers and through make_rollout, under
    one feedback policy; writes both and two controls that must differ."""
    import jax
    import jax.numpy as jnp
    from brax.envs.wrappers import training as brax_training

    from eetg_jax import rollout as R
    from eetg_jax import tg
    from eetg_jax.config import EnvConfig
    from eetg_jax.envs.a1 import terrain
    from eetg_jax.envs.a1.brax_env import GridEnv

    env = GridEnv(
        EnvConfig(episode_seconds=SECONDS, env_encoding=True, backend="mjx"), tg.parse_tg(TG)
    )
    T = env.episode_steps
    w, b = jax.random.normal(jax.random.key(4), (2, env.action_size))

    def policy(params, obs):
        """A feedback policy of elementwise operations (no dot product, whose summation
        order XLA may choose per program): on stairs and beams the residuals and frequency
        offsets follow the body's velocities and joints (and the cell's variant), and the
        robots fall; elsewhere it is 0, the plain TG, which walks off the start pad onto
        the noisy terrain."""
        del params
        wild = obs[..., 66] + obs[..., 68]  # the Enc. one-hot: stairs, beam
        variant = obs[..., 69:85]  # the Enc. one-hot of variants 0..15
        return wild[..., None] * jnp.tanh(2.0 * w * obs[..., 3:19] + b + variant)

    wrapped = brax_training.wrap(env, episode_length=T)
    rngs = jax.random.split(jax.random.PRNGKey(0), WORLDS)  # brax's raw keys

    @jax.jit
    def brax_episode(rngs):
        s0 = wrapped.reset(rngs)

        def body(carry, _):
            s, ret, length, seen, back = carry
            s = wrapped.step(s, policy(None, s.obs))
            first = (s.info["episode_done"] > 0) & ~seen  # the first episode ends here
            ret = jnp.where(first, s.info["episode_metrics"]["sum_reward"], ret)
            length = jnp.where(first, s.info["episode_metrics"]["length"], length)
            # auto-reset put the world's own first state back, its world untouched
            same = jnp.all(s.obs == s0.obs, axis=-1) & jnp.all(
                s.info["world"]["hfield"] == s0.info["world"]["hfield"], axis=-1
            )
            back = jnp.where(first, same, back)
            return (s, ret, length, seen | first, back), None

        z = jnp.zeros(WORLDS)
        no = jnp.zeros(WORLDS, bool)
        (_, ret, length, seen, back), _ = jax.lax.scan(body, (s0, z, z, no, no), None, length=T)
        return ret, length, seen, back

    b_ret, b_len, seen, back = brax_episode(rngs)
    cells, tasks, keys = jax.jit(jax.vmap(env.draw))(rngs)
    ro = R.make_rollout(env.a1, T, policy_fn=policy)
    res = ro(env.genotypes[cells], tasks, keys, cells)
    # Controls: the cells without their noise, and each with another world's terrain key.
    nominal = ro(env.genotypes[cells], terrain.cell_task(cells), keys, cells)
    rekeyed = ro(env.genotypes[cells], tasks, jnp.roll(keys, 1), cells)
    f = lambda a: np.asarray(a).tolist()  # noqa: E731
    out.write_text(
        json.dumps(
            {
                "brax_return": f(b_ret),
                "brax_length": f(b_len),
                "ended": f(seen),
                "reset_back": f(back),
                "return": f(res.ret),
                "steps": f(res.steps),
                "fell": f(res.fell),
                "distance_x": f(res.distance_x),
                "nominal_return": f(nominal.ret),
                "rekeyed_return": f(rekeyed.ret),
                "cells": f(cells),
                "noise": f(tasks.param - terrain.cell_param(cells)),
                "steps_per_episode": T,
            }
        )
    )


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    out = tmp_path_factory.mktemp("brax") / "episodes.json"
    flags = " ".join([*os.environ.get("XLA_FLAGS", "").split(), NO_LICM])
    r = subprocess.run(
        [sys.executable, __file__, str(out)],
        env={**os.environ, "XLA_FLAGS": flags},
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-4000:]
    return json.loads(out.read_text())


@pytest.mark.slow
def test_a_brax_episode_is_make_rollouts_bit_for_bit(episodes):
    e = episodes
    ret = np.asarray(e["return"], np.float32)
    assert np.isfinite(ret).all()
    np.testing.assert_array_equal(np.asarray(e["brax_return"], np.float32), ret)
    np.testing.assert_array_equal(np.asarray(e["brax_length"]), np.asarray(e["steps"]))
    # Both ends of an episode are exercised: a fall before the time limit, and truncation.
    T = e["steps_per_episode"]
    assert any(e["fell"]) and not all(e["fell"]), e["steps"]
    assert {s < T for s in e["steps"]} == {True, False}
    assert all(e["ended"]) and all(e["reset_back"])
    # The draw spans types (slopes on the ramp, uneven squares on the heightfield) and
    # carries the paper's noise.
    assert len({c // 20 for c in e["cells"]}) >= 2
    assert all(abs(n) > 0 for n in e["noise"])


@pytest.mark.slow
def test_the_comparison_can_fail(episodes):
    """The same worlds without their parameter noise, or with another world's terrain key,
    return otherwise wherever the robot reached terrain that they change: the equality
    above is of these worlds (their cell, noise and key), not of any."""
    b = np.asarray(episodes["brax_return"], np.float32)
    cells = np.asarray(episodes["cells"])
    nominal = np.asarray(episodes["nominal_return"], np.float32) != b
    rekeyed = np.asarray(episodes["rekeyed_return"], np.float32) != b
    assert nominal.sum() >= 2, episodes["nominal_return"]
    # The key draws the heights of the uneven squares (type 2) and nothing else.
    assert rekeyed.any() and np.all(cells[rekeyed] // 20 == 2), episodes["rekeyed_return"]


def test_the_brax_env_refuses_what_it_cannot_run():
    from eetg_jax import tg
    from eetg_jax.config import EnvConfig
    from eetg_jax.envs.a1.brax_env import GridEnv

    g = tg.parse_tg(TG)
    with pytest.raises(ValueError, match="only MJX"):
        GridEnv(EnvConfig(backend="c"), g)
    with pytest.raises(ValueError, match=r"\(5,\) or \(80, 5\)"):
        GridEnv(EnvConfig(backend="mjx"), np.zeros((3, 5)))
    with pytest.raises(ValueError, match="0..79"):
        GridEnv(EnvConfig(backend="mjx"), g, cells=[80])
    env = GridEnv(EnvConfig(backend="mjx", env_encoding=True), g, cells=[47])
    assert (env.observation_size, env.action_size, env.backend) == (89, 16, "mjx")


if __name__ == "__main__":
    compare(Path(sys.argv[1]))
