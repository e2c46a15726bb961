"""ARS V2-t (eetg_jax.es) on synthetic control problems, and the policy network."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax.es import (
    ARSConfig,
    ars_ask,
    ars_init,
    ars_step,
    ars_tell,
    ars_update,
    normalize_obs,
)
from eetg_jax.es import ars as ars_mod
from eetg_jax.networks import make_policy_network

OBS_SIZE, HORIZON, DT = 2, 50, 0.1
NETWORK = make_policy_network(OBS_SIZE, action_size=1, hidden=(16,))


def rollout(params, normalizer, start):
    """Double integrator driven to the origin; returns (return, obs [T, 2])."""

    def step(x, _):
        action = NETWORK.apply(params, normalize_obs(x, normalizer))[0]
        pos, vel = x[0] + DT * x[1], x[1] + DT * 2.0 * action
        reward = -(pos**2) - 0.1 * vel**2
        return jnp.stack([pos, vel]), (reward, x)

    _, (rewards, obs) = jax.lax.scan(step, start, None, length=HORIZON)
    return jnp.sum(rewards), obs


def evaluate_fn(key, params_batch, normalizer):
    """One start state per direction, tiled so rows i and i + N share it."""
    n = params_batch.shape[0] // 2
    starts = jax.random.uniform(key, (n, OBS_SIZE), minval=-1.0, maxval=1.0)
    starts = jnp.concatenate([starts, starts])
    returns, obs = jax.vmap(rollout, in_axes=(0, None, 0))(params_batch, normalizer, starts)
    obs = jnp.swapaxes(obs, 0, 1)  # [T, 2N, obs]
    return returns, obs, jnp.ones(obs.shape[:-1], bool)


def test_policy_network_starts_at_zero():
    net = make_policy_network(10)
    params = net.init(jax.random.key(0))
    assert params.shape == (net.num_params,)
    assert net.num_params == 10 * 64 + 64 + 64 * 64 + 64 + 64 * 16 + 16
    obs = jax.random.normal(jax.random.key(1), (7, 10))
    np.testing.assert_array_equal(net.apply(params, obs), 0.0)
    perturbed = params + 0.1 * jax.random.normal(jax.random.key(2), params.shape)
    out = net.apply(perturbed, obs)
    assert out.shape == (7, 16) and jnp.all(jnp.abs(out) <= 1) and jnp.any(out != 0)


def test_ask_is_antithetic():
    config = ARSConfig(num_directions=6, top_directions=3, noise_std=0.05)
    state = ars_init(jax.random.key(0), 3, 11, config, init_params=jnp.arange(11.0))
    deltas, batch = ars_ask(jax.random.key(1), state, config)
    assert deltas.shape == (6, 11) and batch.shape == (12, 11)
    theta = state.policy_params
    np.testing.assert_allclose(batch[:6], theta + 0.05 * deltas, rtol=1e-6)
    np.testing.assert_allclose(batch[6:], theta - 0.05 * deltas, rtol=1e-6)


def _ars_step_by_hand(returns, deltas, sel, step):
    """sigma_R and the ARS V2 step from theta = 0 for the selected directions."""
    r, n = np.asarray(returns), len(deltas)
    sigma = np.std(np.concatenate([r[:n][sel], r[n:][sel]]))
    return sigma, step / (len(sel) * sigma) * ((r[:n] - r[n:])[sel] @ np.asarray(deltas)[sel])


def test_update_matches_formula():
    config = ARSConfig(num_directions=4, top_directions=2, step_size=0.1)
    deltas = jax.random.normal(jax.random.key(0), (4, 3))
    returns = jnp.array([1.0, 5.0, 2.0, 0.0, 3.0, 1.0, 4.0, 9.0])
    theta, m = ars_update(jnp.zeros(3), deltas, returns, config)
    # max(r+, r-) = [3, 5, 4, 9]: the top 2 are directions 3 and 1.
    sel = np.array([3, 1])
    sigma, expected = _ars_step_by_hand(returns, deltas, sel, 0.1)
    np.testing.assert_allclose(theta, expected, rtol=1e-5)
    assert float(m["ars/sigma_r"]) == pytest.approx(sigma)
    assert int(m["ars/num_nan_directions"]) == 0 and int(m["ars/num_selected"]) == 2


def test_nan_directions_are_excluded():
    config = ARSConfig(num_directions=4, top_directions=2, step_size=0.1)
    deltas = jax.random.normal(jax.random.key(0), (4, 3))
    returns = jnp.array([1.0, jnp.nan, 2.0, 0.0, 3.0, 1.0, 4.0, jnp.nan])
    theta, m = ars_update(jnp.zeros(3), deltas, returns, config)
    # Directions 1 and 3 are NaN; 2 (max 4) and 0 (max 3) are the top 2.
    sel = np.array([2, 0])
    sigma, expected = _ars_step_by_hand(returns, deltas, sel, 0.1)
    np.testing.assert_allclose(theta, expected, rtol=1e-5)
    assert int(m["ars/num_nan_directions"]) == 2
    all_nan, m = ars_update(jnp.ones(3), deltas, jnp.full(8, jnp.nan), config)
    np.testing.assert_array_equal(all_nan, 1.0)
    assert int(m["ars/num_selected"]) == 0 and np.isfinite(float(m["ars/update_norm"]))


def test_equal_returns_give_zero_step():
    config = ARSConfig(num_directions=4, top_directions=2)
    theta, m = ars_update(jnp.zeros(3), jnp.ones((4, 3)), jnp.ones(8), config)
    np.testing.assert_array_equal(theta, 0.0)
    assert float(m["ars/sigma_r"]) == 1.0


def test_normalizer_ignores_masked_and_nan_obs():
    config = ARSConfig(num_directions=2, top_directions=1)
    state = ars_init(jax.random.key(0), 2, 3, config)
    obs = jnp.array([[[1.0, 2.0], [3.0, 4.0]], [[1e6, jnp.nan], [jnp.nan, 5.0]]])
    mask = jnp.array([[True, True], [False, True]])  # [T=2, 2N=2]
    deltas = jnp.zeros((2, 3))
    state, _ = ars_tell(state, deltas, jnp.zeros(4), obs, mask, config)
    np.testing.assert_allclose(state.normalizer.mean, [2.0, 3.0], rtol=1e-6)
    np.testing.assert_allclose(state.normalizer.std, [1.0, 1.0], rtol=1e-6)
    state, _ = ars_tell(state, deltas, jnp.zeros(4), obs, jnp.zeros_like(mask), config)
    np.testing.assert_allclose(state.normalizer.mean, [2.0, 3.0], rtol=1e-6)
    assert int(state.iteration) == 2


def nan_evaluate_fn(key, params_batch, normalizer):
    """evaluate_fn with NaN returns (and NaN, masked obs) for every third row."""
    returns, obs, mask = evaluate_fn(key, params_batch, normalizer)
    bad = jnp.arange(returns.shape[0]) % 3 == 0
    obs = jnp.where(bad[None, :, None], jnp.nan, obs)
    return jnp.where(bad, jnp.nan, returns), obs, mask & ~bad[None]


def train(evaluate, iterations, config):
    state = ars_init(
        jax.random.key(0),
        OBS_SIZE,
        NETWORK.num_params,
        config,
        init_params=NETWORK.init(jax.random.key(1)),
    )
    step = jax.jit(functools.partial(ars_step, evaluate_fn=evaluate, config=config))
    history = []
    for key in jax.random.split(jax.random.key(2), iterations):
        state, metrics = step(key, state)
        history.append(metrics)
    return state, jax.tree.map(lambda *x: np.stack(x), *history)


def mean_return(state, num_starts=256):
    starts = jax.random.uniform(jax.random.key(99), (num_starts, OBS_SIZE), minval=-1, maxval=1)
    returns, _ = jax.vmap(rollout, in_axes=(None, None, 0))(
        state.policy_params, state.normalizer, starts
    )
    return float(jnp.mean(returns))


CONFIG = ARSConfig(num_directions=16, top_directions=8, step_size=0.05, noise_std=0.05)


def test_ars_improves_double_integrator():
    config = CONFIG
    init = ars_init(
        jax.random.key(0),
        OBS_SIZE,
        NETWORK.num_params,
        config,
        init_params=NETWORK.init(jax.random.key(1)),
    )
    before = mean_return(init)
    state, history = train(evaluate_fn, 30, config)
    after = mean_return(state)
    assert after > 0.2 * before, (before, after)  # returns are negative
    assert np.all(history["ars/num_nan_directions"] == 0)
    assert int(state.iteration) == 30


def test_ars_with_nan_rows_stays_finite_and_learns():
    init = ars_init(
        jax.random.key(0),
        OBS_SIZE,
        NETWORK.num_params,
        CONFIG,
        init_params=NETWORK.init(jax.random.key(1)),
    )
    state, history = train(nan_evaluate_fn, 30, CONFIG)
    assert mean_return(state) > 0.2 * mean_return(init)
    assert np.all(np.isfinite(np.asarray(state.policy_params)))
    assert np.all(np.isfinite(np.asarray(state.normalizer.mean)))
    assert np.all(np.isfinite(np.asarray(state.normalizer.std)))
    assert np.all(history["ars/num_nan_directions"] > 0)
    assert np.all(np.isfinite(history["ars/update_norm"]))


def test_ask_and_evaluate_keys_differ():
    """The evaluation key must not be the one that drew the deltas."""
    config = ARSConfig(num_directions=4, top_directions=2)
    state = ars_init(jax.random.key(0), OBS_SIZE, NETWORK.num_params, config)
    seen = {}

    def recording_evaluate(key, params_batch, normalizer):
        seen["key"], seen["batch"] = key, params_batch
        return evaluate_fn(key, params_batch, normalizer)

    ars_step(jax.random.key(5), state, recording_evaluate, config)
    deltas = seen["batch"][:4] / config.noise_std  # theta = 0
    same_key_deltas, _ = ars_ask(seen["key"], state, config)
    assert not np.allclose(deltas, same_key_deltas)
    np.testing.assert_allclose(seen["batch"][4:], -seen["batch"][:4])


def test_spread_ranking_sees_the_perturbation_not_the_cell():
    """Direction 0 ran in an easy cell (both returns high, no difference); direction 1 in
    a hard cell with a real gain. max(r+, r-) picks the easy cell; spread picks the gain."""
    r_plus, r_minus = jnp.array([10.0, 2.0]), jnp.array([10.0, 0.0])
    assert ars_mod._select_top(r_plus, r_minus, 1, "max").tolist() == [True, False]
    assert ars_mod._select_top(r_plus, r_minus, 1, "spread").tolist() == [False, True]
    # sigma_R over the pair-centred returns: adding a cell offset to a pair changes nothing
    cfg = ARSConfig(
        num_directions=2, top_directions=2, step_size=0.1, noise_std=0.1, rank_by="spread"
    )
    deltas = jnp.eye(2)
    a, _ = ars_update(jnp.zeros(2), deltas, jnp.array([1.0, 3.0, 0.0, 1.0]), cfg)
    b, _ = ars_update(jnp.zeros(2), deltas, jnp.array([101.0, 3.0, 100.0, 1.0]), cfg)
    np.testing.assert_allclose(a, b, rtol=1e-6)
    with pytest.raises(ValueError, match="ars.rank_by 'min' is not allowed; allowed: max, spread"):
        ARSConfig(rank_by="min")
    with pytest.raises(ValueError, match="ars.cell_sampling 'episode' is not allowed"):
        ARSConfig(cell_sampling="episode")


def test_grid_iteration_samples_one_cell_or_one_per_direction():
    from eetg_jax import qd
    from eetg_jax.algorithms import policy_stages

    rep = qd.init_repertoire(80, 5)
    rep = rep.replace(filled=jnp.ones_like(rep.filled))
    seen = {}

    def evaluate_fn(key, params, norm, cells, genotypes):
        seen["cells"] = cells
        n = params.shape[0]
        return jnp.zeros(n), jnp.zeros((n, 1, 3)), jnp.zeros((n, 1), bool)

    state = ars_init(jax.random.key(0), 3, 4, ARSConfig(num_directions=16, top_directions=4))
    for mode, distinct in (("iteration", 1), ("direction", 5)):
        cfg = ARSConfig(num_directions=16, top_directions=4, cell_sampling=mode)
        policy_stages.grid_ars_iteration(jax.random.key(1), state, rep, evaluate_fn, cfg)
        n = len(set(np.asarray(seen["cells"]).tolist()))
        assert (n == 1) if distinct == 1 else (n >= distinct), (mode, n)


def test_one_selected_direction_steps_full_length_whatever_the_returns():
    """With b = 1, sigma_R = |r+ - r-| / 2, so V2-t steps 2 alpha sign(r+ - r-) delta: a
    tiny difference moves as far as a large one. That is why no preset ranks 1 direction."""
    config = ARSConfig(num_directions=1, top_directions=1, step_size=0.1)
    delta = jnp.array([[0.6, -0.8, 0.0]])
    for returns in ([5.0, 4.999], [9.0, 1.0]):
        theta, _ = ars_update(jnp.zeros(3), delta, jnp.array(returns), config)
        np.testing.assert_allclose(theta, 2 * 0.1 * delta[0], rtol=1e-3)


def test_every_preset_ranks_at_least_two_directions():
    from eetg_jax.algorithms.registry import ALGORITHMS

    with_ars = [n for n in ALGORITHMS if n != "ppo_pmtg"]  # PPO-PMTG trains by PPO, no ARS
    assert len(with_ars) == 7  # Table I's seven
    for name in with_ars:
        for preset, cfg in ALGORITHMS[name].presets().items():
            assert cfg.ars.top_directions >= 2, (name, preset, cfg.ars)


def test_small_presets_spend_nearly_all_their_policy_budget():
    """At `make baselines`' scale, whole ARS chunks leave less than one iteration (or 10 %
    of the budget) unspent: Table I compares algorithms at the paper's budget ratios."""
    from eetg_jax import driver
    from eetg_jax.algorithms.base import iteration_episodes
    from eetg_jax.algorithms.registry import ALGORITHMS

    for name in ALGORITHMS:
        if name == "ppo_pmtg":  # no ARS; its budget: tests/test_ppo_pmtg.py
            continue
        for scale in (None, driver.SMALL_BUDGET_SCALE):
            cfg = driver.resolve_config(name, "small", budget_scale=scale)
            chunks, size = cfg.ars_plan()
            per_iteration = iteration_episodes(cfg.ars, getattr(cfg, "independent", False))
            # EETG Itr.: the plan is of one of its K MAP-Elites/ARS rounds
            spent = chunks * size * per_iteration * getattr(cfg, "iterations", 1)
            assert spent <= cfg.policy_episodes, (name, scale)
            short = cfg.policy_episodes - spent
            assert short < max(per_iteration, 0.1 * cfg.policy_episodes), (name, scale, spent)


def test_budget_rule_sizes_directions_by_signal_then_fills_the_card():
    """The rule's floors: >= 4 SD of shared gradient a step (216 directions at rho 0.08),
    >= 50 iterations, the whole budget spent; a GPU preset widens to 16,384 rollouts while
    50 iterations remain; a budget below both keeps the signal and says so."""
    from eetg_jax.algorithms import base

    cpu, gpu = ars_mod.BudgetRule(), ars_mod.BudgetRule(fill_rollouts=16_384)
    assert cpu.signal_directions() == 216 and cpu.signal_sd(216) >= 4.0 > cpu.signal_sd(215)
    for budget in (46_080, 138_240, 4_608_000):
        s = cpu.size(budget)
        assert s.meets_rule and s.directions >= 216 and s.iterations >= 50
        assert budget - 2 * s.directions * s.iterations < 2 * s.iterations  # all spent
    paper = gpu.size(4_608_000)
    assert (paper.directions, paper.iterations) == (8199, 281) and paper.meets_rule
    assert gpu.size(92_160).iterations == 50  # the fill gives way to the iterations
    small = cpu.size(1_024)
    assert not small.meets_rule and small.signal_sd >= 4.0 and small.iterations == 2
    assert "BELOW the budget rule" in small.describe(cpu)
    assert "25,600 policy episodes at 256 directions, >= 21,600 at the rule's fewest" in (
        small.describe(cpu)
    )
    # too wide for its budget: the episodes its own width needs, and the rule's fewest
    wide = ars_mod.Sizing(8192, 8, cpu.signal_sd(8192), False).describe(cpu)
    assert "819,200 policy episodes at 8192 directions" in wide and "21,600" in wide
    # The presets are sized by it (shared policies; per-cell ARS keeps its own).
    from eetg_jax import driver

    assert driver.resolve_config("eetg", "paper").ars.num_directions == 8199
    # the report counts the iterations the run makes: 56 whole chunks of 5
    assert "8199 directions x 280 iterations" in base.rule_report(
        driver.resolve_config("eetg", "paper"), "paper"
    )
    x01 = driver.resolve_config("eetg", "small", budget_scale=0.01)
    assert x01.ars.num_directions == cpu.size(46_080).directions
    assert "BELOW" not in base.rule_report(x01, "small")
    # Per-cell ARS (Ind.): the same floors at one cell's signal on one cell's share
    cell = base.CELL_RULES["paper"]
    s = cell.size(base.PAPER_BUDGETS["pmtg_ind"][1] // base.NUM_CELLS)
    gpu_ind = driver.resolve_config("pmtg_ind", "paper")  # 80 cells x 2N fill the card
    assert s.meets_rule and gpu_ind.ars.num_directions == s.directions
    assert s.directions >= cell.signal_directions()
    assert 2 * base.NUM_CELLS * gpu_ind.ars.num_directions >= 16_384 - 2 * base.NUM_CELLS
    assert "directions per cell x" in base.rule_report(gpu_ind, "paper")
    # on a CPU preset too (its C calls take the cells in groups: planning.cells_per_call)
    ind = driver.resolve_config("pmtg_ind", "small", budget_scale=1.0)
    assert ind.ars.num_directions >= base.CELL_RULES["small"].signal_directions()
    tiny = driver.resolve_config("pmtg_ind", "small", budget_scale=driver.SMALL_BUDGET_SCALE)
    assert tiny.ars.top_directions >= 2 and "BELOW" in base.rule_report(tiny, "small")
    assert base.rule_report(driver.resolve_config("ppo_pmtg", "small"), "small") is None


def test_cma_rule_sizes_the_population_by_signal():
    """CMA-ES's analogue of the rule (es/cma_es.py: CMABudgetRule): the fewest candidates
    whose mean step carries >= 4 SD of shared signal at the measured repeatability, in
    whole chunks of generations that spend the TG budget; below the floors it says so; the
    presets are sized by it."""
    from evosax.algorithms import CMA_ES

    from eetg_jax import driver
    from eetg_jax.algorithms import base
    from eetg_jax.es import cma_es

    for lam in (3, 4, 9, 22, 36):  # the mean's weights are evosax's own
        es = CMA_ES(population_size=lam, solution=jnp.zeros(5))
        w = np.asarray(es.default_params.weights)[: es.num_elites]
        np.testing.assert_allclose(cma_es.mean_weights(lam), w, rtol=1e-5)
    sd = cma_es.signal_sd
    assert sd(64, 0.5) > sd(16, 0.5) > sd(16, 0.1) > 0
    assert 1.7 < sd(64, 0.5) / sd(16, 0.5) < 2.3  # about sqrt(lambda), like N in ARS's
    rule = cma_es.CMABudgetRule(rho=0.5)
    lam = rule.signal_population()
    assert rule.signal_sd(lam) >= 4.0 > rule.signal_sd(lam - 1)
    s = rule.size(1_000_000, 40, chunk=25)
    assert s.meets_rule and s.generations % 25 == 0 and s.population_size >= lam
    assert s.population_size * s.generations * 40 <= 1_000_000
    assert (s.population_size + 1) * s.generations * 40 > 1_000_000  # the budget spread
    below = rule.size(40 * lam * 3, 40)
    assert not below.meets_rule and below.population_size >= lam
    assert "BELOW the budget rule" in below.describe(rule)
    for name, ind in (("cmaes_pmtg_enc", False), ("cmaes_pmtg_ind", True)):
        for preset, scale in (("small", 1.0), ("paper", None)):
            cfg = driver.resolve_config(name, preset, budget_scale=scale)
            crule, per = base.cma_rule(cfg, preset)
            assert crule.rho == base.RHO_CMA[ind]
            assert cfg.cma.population_size == crule.size(cfg.tg_episodes, per, cfg.cma_chunk)[0]
            chunks, size = cfg.cma_plan()
            assert chunks * size * cfg.generation_episodes() > 0.97 * cfg.tg_episodes
            assert "CMA-ES" in base.rule_report(cfg, preset).splitlines()[1]


def test_an_input_the_normaliser_never_saw_vary_cannot_blow_up():
    """An observation entry whose running std sits at brax's floor (a gait one-hot no
    elite uses) enters the policy clipped at +-OBS_CLIP, not at 1e6."""
    config = ARSConfig(num_directions=2, top_directions=1)
    state = ars_init(jax.random.key(0), 2, 3, config)
    obs = jnp.stack([jnp.linspace(-1.0, 1.0, 8), jnp.zeros(8)], axis=-1)[:, None, :]
    state, _ = ars_tell(state, jnp.zeros((2, 3)), jnp.zeros(4), obs, jnp.ones((8, 1), bool), config)
    assert float(state.normalizer.std[1]) <= 1e-5  # never varied
    x = normalize_obs(jnp.array([0.5, 1.0]), state.normalizer)
    assert float(x[1]) == ars_mod.OBS_CLIP and abs(float(x[0])) < ars_mod.OBS_CLIP
