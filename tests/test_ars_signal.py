"""experiments/ars_signal.py (docs/choices.md, "ARS: signal or drift at the small budgets"):
the signal-or-drift measurement of ARS's update on a tiny setting (a small MLP, 0.5 s episodes
in MuJoCo C, a few directions).

In 0.5 s the robot stays on the flat start pad, where neither the terrain nor the
parameter noise acts: a random TG per cell makes the cell count, and a spawn velocity
drawn from the terrain key makes the keys count."""

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax import scoring, tg
from eetg_jax.algorithms.base import PolicySpec
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.es import ars

ROOT = Path(__file__).resolve().parents[1]
N = 6  # directions


def _module():
    spec = importlib.util.spec_from_file_location("ars_signal", ROOT / "experiments/ars_signal.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def tiny():
    sig = _module()
    env = A1Env(EnvConfig(episode_seconds=0.5, backend="c", spawn_velocity_noise=0.1))
    net = PolicySpec(hidden=(8,)).network(env)
    config = ars.ARSConfig(num_directions=4, top_directions=2, step_size=0.005, noise_std=0.005)
    state = ars.ars_init(
        jax.random.key(0),
        env.observation_size,
        net.num_params,
        config,
        init_params=net.init(jax.random.key(1)),
    )
    genotypes = tg.random_genotypes(jax.random.key(2), 80)
    filled = jnp.ones(80, bool).at[jnp.arange(0, 80, 3)].set(False)
    pair_fn = sig.make_pair_fn(env, net, noise=True)
    line_fn = sig.make_line_fn(env, net, noise=True)
    return sig, env, net, config, state, genotypes, filled, pair_fn, line_fn


def test_halves_hold_every_type_and_are_disjoint():
    sig = _module()
    a, b = sig.half_masks()
    assert not np.any(a & b) and np.all(a | b)
    types = np.arange(80) // terrain.NUM_VARIANTS
    for half in (a, b):
        assert np.bincount(types[half], minlength=4).tolist() == [10, 10, 10, 10]
    cells, keys = sig.draw_sets(jax.random.key(3), jnp.ones(80, bool), 64)
    cells = np.asarray(cells)
    assert cells.shape == (3, 64) and keys.shape == (3,)
    assert a[cells[0]].all() and b[cells[1]].all() and (cells[2] == cells[0]).all()
    # only filled cells are drawn
    filled = np.ones(80, bool)
    filled[::4] = False
    cells = np.asarray(sig.draw_sets(jax.random.key(4), jnp.asarray(filled), 64)[0])
    assert filled[cells].all()


def test_same_cells_and_keys_correlate_exactly(tiny):
    sig, env, net, config, state, genotypes, filled, pair_fn, line_fn = tiny
    cells, keys = sig.draw_sets(jax.random.key(5), filled, N)
    # B = A: the same cells and the same episode keys; C: A's cells with C's own key.
    same = (jnp.stack([cells[0], cells[0], cells[0]]), jnp.stack([keys[0], keys[0], keys[2]]))
    out = sig.measure(
        jax.random.key(6),
        pair_fn,
        state.policy_params,
        state.normalizer,
        genotypes,
        filled,
        config,
        N,
        [0.005, 0.05],
        sets=same,
        line_fn=line_fn,
        line_norms=[0.0, 0.5],
    )
    assert len(out) == 2 and [s["noise_std"] for s in out] == [0.005, 0.05]
    for s in out:
        assert s["corr_ab"]["r"] == pytest.approx(1.0, abs=1e-9), s["corr_ab"]
        assert s["cos_all"]["ab"] == pytest.approx(1.0, abs=1e-6)
        assert s["cos_top"]["ab"] == pytest.approx(1.0, abs=1e-6)
        raw = s["raw"]
        assert np.array_equal(raw["r_plus"][0], raw["r_plus"][1])
        assert not np.array_equal(raw["r_plus"][0], raw["r_plus"][2])  # C's key counts
        assert s["corr_ac"]["r"] < 1.0
        assert np.array(raw["r_plus"]).shape == (3, N) and np.array(raw["cells"]).shape == (3, N)
        assert s["episodes"] == 2 * 3 * N and s["directions"] == N
        assert s["top_directions"] == round(N * config.top_directions / config.num_directions)
        assert set(s["flip_fraction"]) == {"a", "b", "c"}
        for k in (
            "corr_ac",
            "corr_ab_without_flips",
            "noise_reference",
            "preset_step",
            "directions_needed",
            "std_d",
            "mean_return",
            "nan_directions",
        ):
            assert k in s, k
        assert s["preset_step"]["directions"] == config.num_directions
        assert s["preset_step"]["cos_ab"]["mean"] == pytest.approx(1.0, abs=1e-6)
        assert abs(s["noise_reference"]["cos_all"]["mean"]) < 0.5
        assert np.std(np.subtract(raw["r_plus"][0], raw["r_minus"][0])) > 0  # the deltas act
        line = s["line"]
        assert line["episodes"] == 5 * N and line["norms"] == [0.0, 0.5]
        # length 0 is theta itself on the same episodes: no change at all
        assert line["along_step"][0]["mean"] == 0.0 and line["random"][0]["mean"] == 0.0
        assert line["along_step"][1]["mean"] != 0.0 and line["predicted"][0] == 0.0
    # the pure-noise reference is about 0 for many directions: permutations break pairing
    rng = np.random.default_rng(0)
    dl = jnp.asarray(rng.normal(size=(256, 50)), jnp.float32)
    gram = np.asarray(dl @ dl.T, np.float64)
    rp, rm = rng.normal(size=(2, 256)), rng.normal(size=(2, 256))
    cfg = sig.scaled_config(config, 256)
    ref = sig.noise_reference(
        gram, rp[0] - rm[0], rp[1], rm[1], rp[0], rm[0], cfg, jax.random.key(0), 500
    )
    assert abs(ref["cos_all"]["mean"]) < 0.02 and ref["cos_all"]["hi"] < 0.3


def test_pairs_are_ars_training_episodes(tiny):
    """Set A's returns are those make_ars_evaluate_fn gives the same population, and the
    held-out check's episode k of set B is direction k's of the pairs."""
    sig, env, net, config, state, genotypes, filled, pair_fn, line_fn = tiny
    cells, keys = sig.draw_sets(jax.random.key(7), filled, N)  # B: episode k = direction k
    deltas = jax.random.normal(jax.random.key(8), (N, net.num_params))
    genos = genotypes[cells]
    rp, rm, _, _ = pair_fn(
        state.policy_params, state.normalizer, deltas, jnp.float32(0.05), genos, cells, keys
    )
    ev = scoring.make_ars_evaluate_fn(env, net, noise=True)
    step = 0.05 * deltas
    batch = jnp.concatenate([state.policy_params + step, state.policy_params - step])
    ret, _, _ = ev(keys[0], batch, state.normalizer, cells[0], genos[0])
    np.testing.assert_allclose(np.asarray(rp[0]), np.asarray(ret[:N]), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(rm[0]), np.asarray(ret[N:]), rtol=1e-5, atol=1e-5)
    # the held-out check rolls a parameter vector out on a set's own episodes
    plus = state.policy_params + 0.05 * deltas[:2]
    line, _ = line_fn(plus, state.normalizer, genos[1], cells[1], keys[1])
    for k in range(2):
        np.testing.assert_allclose(np.asarray(line[k, k]), np.asarray(rp[1, k]), rtol=1e-5)


@pytest.mark.parametrize("rank_by", ["max", "spread"])
def test_v2t_coefficients_are_ars_update(rank_by):
    sig = _module()
    cfg = ars.ARSConfig(
        num_directions=16, top_directions=8, step_size=0.005, noise_std=0.005, rank_by=rank_by
    )
    rng = np.random.default_rng(1)
    deltas = rng.normal(size=(16, 40)).astype(np.float32)
    rp, rm = rng.normal(size=16) * 3, rng.normal(size=16) * 3
    rp[3] = np.nan  # dropped, as ars_update drops it
    c = sig.v2t_coefficients(rp, rm, cfg)
    theta = jnp.zeros(40)
    new, _ = ars.ars_update(theta, jnp.asarray(deltas), jnp.asarray(np.concatenate([rp, rm])), cfg)
    np.testing.assert_allclose(c @ deltas, np.asarray(new), rtol=1e-4, atol=1e-7)
    assert c[3] == 0 and np.count_nonzero(c) == 8
    need = sig.directions_needed(0.2)
    assert need["for_snr_1"] == 6 and need["for_snr_2"] == 24
    assert sig.directions_needed(-0.1)["for_snr_1"] is None


def test_preset_steps_at_all_directions_equal_the_subsets_own_grams():
    """preset_steps' norms and cosines, computed through the [N, N] gram (bounded memory at
    the paper's k = N), equal the same forms on each subset's own [k, k] gram, also where
    the subsets hold every direction (k = N)."""
    sig = _module()
    rng = np.random.default_rng(3)
    for n, k in ((12, 12), (12, 5)):
        cfg = ars.ARSConfig(num_directions=k, top_directions=max(1, k // 2), step_size=0.01)
        deltas = rng.normal(size=(n, 30))
        gram = deltas @ deltas.T
        rp, rm = rng.normal(size=(3, n)), rng.normal(size=(3, n))
        key = jax.random.key(4)
        got = sig.preset_steps(gram, rp, rm, 0.01, cfg, key, num_subsets=50)
        # the same subsets, as preset_steps draws them, on their own grams
        draw = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel())
        subsets = np.stack([draw.choice(n, k, replace=False) for _ in range(50)])
        c_a = sig.v2t_coefficients(rp[0][subsets], rm[0][subsets], cfg)
        c_b = sig.v2t_coefficients(rp[1][subsets], rm[1][subsets], cfg)
        steps_a = np.einsum("mi,mip->mp", c_a, deltas[subsets])
        steps_b = np.einsum("mi,mip->mp", c_b, deltas[subsets])
        norm = np.linalg.norm(steps_a, axis=1)
        cos = np.sum(steps_a * steps_b, 1) / (norm * np.linalg.norm(steps_b, axis=1))
        np.testing.assert_allclose(got["update_norm"]["mean"], norm.mean(), rtol=1e-9)
        np.testing.assert_allclose(got["cos_ab"]["mean"], cos.mean(), rtol=1e-9)
        np.testing.assert_allclose(got["cos_ab"]["lo"], np.quantile(cos, 0.025), rtol=1e-9)


def test_points_of_the_committed_run():
    """The ARS start is rebuilt with the run's own key: the last checkpoint (`make eetg`'s
    run, ARS sized by the budget rule at its budget: 256 directions x 2 iterations, one
    chunk) lies within two small steps of it (0.04 measured), while another key's initial
    parameters are about sqrt(2) |theta| (~16) away."""
    from eetg_jax import driver
    from eetg_jax.algorithms.registry import ALGORITHMS

    sig = _module()
    run = ROOT / "results/eetg-small-s0"
    name, cfg = driver.load_run_config(run)
    pieces = ALGORITHMS[name].build(cfg)
    start, rep, d0 = sig.load_point(run, "start", cfg, pieces, name)
    norm, _, d1 = sig.load_point(run, "start+norm", cfg, pieces, name)
    last, rep_last, d2 = sig.load_point(run, "last", cfg, pieces, name)
    assert d0["ars_iterations"] == 0 and d2["ars_iterations"] == 2 and d2["ars_chunk"] == 0
    assert int(start.normalizer.count) == 0 and int(norm.normalizer.count) > 0
    np.testing.assert_array_equal(np.asarray(norm.policy_params), np.asarray(start.policy_params))
    np.testing.assert_array_equal(np.asarray(norm.normalizer.std), np.asarray(last.normalizer.std))
    np.testing.assert_array_equal(np.asarray(rep.genotypes), np.asarray(rep_last.genotypes))
    gap = float(jnp.linalg.norm(last.policy_params - start.policy_params))
    other = pieces.policy.net.init(jax.random.key(12345))
    assert gap < 0.5 < 2.0 < float(jnp.linalg.norm(last.policy_params - other)), gap
    with pytest.raises(ValueError, match="kept"):
        sig.load_point(run, "chunk:2", cfg, pieces, name)
