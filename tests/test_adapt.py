"""Intelligent Trial and Error over a repertoire (docs/adaptation.md): the GP search on
simulated returns (fast), then the transfer map and the adapt command on one tiny run (MJX)."""

import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax import tg
from eetg_jax.adapt import compare, ite, transfer
from eetg_jax.envs.a1 import terrain

K = terrain.NUM_CELLS
CFG = ite.ITEConfig(max_trials=10)


def _params(prior, valid=None, amplitude=1.0, noise=0.05, floor=-5.0, seed=0):
    g = tg.random_genotypes(jax.random.key(seed), K)
    valid = np.ones(K, bool) if valid is None else valid
    return g, ite.make_params(g, prior, valid, amplitude, noise, floor, CFG)


def _smooth_returns(g, key, n_envs):
    """Returns that vary smoothly with the TG parameters (what the kernel assumes):
    each environment prefers a random point of the normalised TG space."""
    f = ite.tg_features(g)
    targets = jax.random.uniform(key, (n_envs, f.shape[1]))
    d = jnp.linalg.norm(f[None] - targets[:, None], axis=-1)
    return 5.0 * jnp.exp(-(d**2) / 0.5)  # [envs, K]


def test_posterior_moves_toward_observation():
    _, p = _params(jnp.zeros(K))
    s = ite.ite_init(p, CFG)
    s2 = ite.ite_tell(s, jnp.int32(7), jnp.float32(3.0), p, CFG)
    assert abs(float(s2.mean[7]) - 3.0) < 0.1 and float(s2.std[7]) < 0.2 * float(s.std[7])
    # a neighbour in TG space moves the same way, but less
    others = np.delete(np.arange(K), 7)
    assert 0.0 < float(jnp.max(s2.mean[others])) < 3.0


def test_perfect_prior_picks_the_oracle_first():
    g = tg.random_genotypes(jax.random.key(0), K)
    true = _smooth_returns(g, jax.random.key(1), 1)[0]
    _, p = _params(true)
    state, m = ite.ite_run(jax.random.key(2), p, lambda k, c: true[c], CFG)
    assert int(m["candidate"][0]) == int(jnp.argmax(true))
    assert float(m["best_return"][0]) == pytest.approx(float(true.max()))


def test_nan_trial_is_the_floor_and_gp_stays_finite():
    _, p = _params(jnp.linspace(0.0, 1.0, K), floor=-7.0)
    s = ite.ite_tell(ite.ite_init(p, CFG), jnp.int32(K - 1), jnp.float32(jnp.nan), p, CFG)
    assert float(s.observed[0]) == -7.0 and float(s.best_return) == -7.0
    assert np.all(np.isfinite(np.asarray(s.mean))) and np.all(np.isfinite(np.asarray(s.std)))
    assert float(s.mean[K - 1]) < 0.0 and not bool(
        s.stopped
    )  # the failed elite is now expected to fail
    rets, _ = ite.random_run(jax.random.key(0), p, lambda k, c: jnp.float32(jnp.nan), 3)
    assert np.all(np.asarray(rets) == -7.0)


def test_invalid_candidates_are_never_tried_and_stopped_search_is_frozen():
    valid = np.zeros(K, bool)
    valid[:5] = True
    _, p = _params(
        jnp.arange(K, dtype=jnp.float32), valid=valid
    )  # invalid ones have the best prior
    state, m = ite.ite_run(jax.random.key(0), p, lambda k, c: jnp.float32(1.0) * c, CFG)
    assert np.all(np.asarray(m["candidate"]) < 5)
    _, order = ite.random_run(jax.random.key(0), p, lambda k, c: jnp.float32(0.0), 5)
    assert sorted(np.asarray(order).tolist()) == [0, 1, 2, 3, 4]
    frozen = ite.ite_tell(
        state.replace(stopped=jnp.bool_(True)), jnp.int32(0), jnp.float32(99.0), p, CFG
    )
    assert int(frozen.num_trials) == int(state.num_trials)


def test_ite_beats_random_on_simulated_returns():
    """Prior = the true returns of an environment's own cell blurred by noise; vmapped
    over 64 environments, ITE is nearer the best elite than random search after k trials."""
    n = 64
    g = tg.random_genotypes(jax.random.key(0), K)
    true = _smooth_returns(g, jax.random.key(1), n)  # [n, K]
    prior = true.mean(axis=0)  # the prior knows the average environment, not this one
    _, p = _params(prior, amplitude=float(jnp.std(true - prior)), noise=0.05, floor=0.0)
    cfg = ite.ITEConfig(max_trials=10, alpha=10.0)  # never stop early: compare full curves
    keys = jax.random.split(jax.random.key(2), n)
    run = jax.jit(
        jax.vmap(lambda k, t: ite.ite_run(k, p, lambda kk, c: t[c], cfg)[1]["best_return"])
    )
    rand = jax.jit(jax.vmap(lambda k, t: ite.random_run(k, p, lambda kk, c: t[c], 10)[0]))
    oracle = true.max(axis=1, keepdims=True)
    gap_ite = np.asarray(jnp.mean(oracle - run(keys, true), axis=0))
    gap_rand = np.asarray(jnp.mean(oracle - rand(keys, true), axis=0))
    assert np.all(np.diff(gap_ite) <= 1e-6)  # best-so-far never gets worse
    assert gap_ite[2] < gap_rand[2] and gap_ite[4] < gap_rand[4]


def test_no_elite_is_tried_twice():
    """In a committed run 57 % of the trials re-ran an elite already tried (argmax UCB
    over all candidates): tried candidates are masked."""
    g = tg.random_genotypes(jax.random.key(0), K)
    true = _smooth_returns(g, jax.random.key(1), 8)
    _, p = _params(true.mean(axis=0), amplitude=1.0, noise=0.05, floor=0.0)
    cfg = ite.ITEConfig(max_trials=10, alpha=10.0)  # runs all 10
    run = jax.vmap(lambda k, t: ite.ite_run(k, p, lambda kk, c: t[c], cfg)[1])
    m = run(jax.random.split(jax.random.key(2), 8), true)
    assert np.asarray(m["tried"]).all()
    for cands in np.asarray(m["candidate"]):
        assert len(set(cands.tolist())) == 10
    # a single valid elite: tried once, then the search has nothing left and stops
    valid = np.zeros(K, bool)
    valid[4] = True
    _, p1 = _params(jnp.zeros(K), valid=valid)
    state, m1 = ite.ite_run(jax.random.key(0), p1, lambda k, c: jnp.float32(1.0), cfg)
    assert np.asarray(m1["tried"]).tolist() == [True] + [False] * 9
    assert int(state.num_trials) == 1 and bool(state.stopped)


def test_the_stopping_rule_stops_above_the_floor():
    """Stop once best - floor >= alpha (max posterior mean - floor): with all returns
    negative, alpha still reads as a fraction (unshifted, -1 >= 0.9 x -1 never holds)."""
    prior = jnp.linspace(-4.0, -1.0, K)  # candidate K - 1 is expected best, at -1
    _, p = _params(prior, amplitude=0.5, noise=0.05, floor=-5.0)
    cfg = ite.ITEConfig(max_trials=10, alpha=0.9, kappa=0.0)

    def as_expected(k, c):
        return prior[c]

    state, m = ite.ite_run(jax.random.key(0), p, as_expected, cfg)
    assert int(m["candidate"][0]) == K - 1 and int(state.num_trials) == 1 and bool(state.stopped)
    # the expected best fails (floor): the posterior drops, the search goes on
    state, m = ite.ite_run(
        jax.random.key(0), p, lambda k, c: jnp.where(c == K - 1, -5.0, prior[c]), cfg
    )
    assert int(state.num_trials) >= 2
    # the rule itself: best 3.5 above the floor, the top mean 4 above it
    s = ite.ite_init(p, cfg).replace(best_return=jnp.float32(-1.5), num_trials=jnp.int32(1))
    assert bool(ite.should_stop(s, p, cfg.__class__(alpha=0.85))) is True
    assert bool(ite.should_stop(s, p, cfg.__class__(alpha=0.9))) is False


def _matern52(x1, x2, amplitude, scale):
    r = np.linalg.norm(x1[:, None] - x2[None], axis=-1) / scale
    return amplitude**2 * (1 + np.sqrt(5) * r + 5 * r**2 / 3) * np.exp(-np.sqrt(5) * r)


def test_gp_posterior_equals_the_closed_form():
    """GP regression on the residual y - prior (Rasmussen & Williams, Eq. 2.23-2.24):
    mean = prior + K*x (Kxx + s^2 I)^-1 (y - prior_x), var = a^2 - diag(K*x (..)^-1 Kx*)."""
    amp, noise, scale = 1.3, 0.2, 0.5
    prior = np.linspace(0.0, 2.0, K).astype(np.float32)
    g, p = _params(prior, amplitude=amp, noise=noise)
    cfg = ite.ITEConfig(max_trials=6, lengthscale=scale)
    tried = jnp.array([3, 40, 77, -1, -1, -1], jnp.int32)
    obs = jnp.array([1.5, -0.5, 2.5, 0.0, 0.0, 0.0], jnp.float32)
    mean, std = ite.posterior(tried, obs, p, cfg)
    f = np.asarray(p.features, np.float64)
    seen = [3, 40, 77]
    kxx = _matern52(f[seen], f[seen], amp, scale) + noise**2 * np.eye(3)
    ksx = _matern52(f, f[seen], amp, scale)
    resid = np.asarray(obs[:3], np.float64) - prior[seen]
    ref_mean = prior + ksx @ np.linalg.solve(kxx, resid)
    ref_var = amp**2 - np.einsum("ij,ji->i", ksx, np.linalg.solve(kxx, ksx.T))
    np.testing.assert_allclose(np.asarray(mean), ref_mean, atol=2e-4)
    # the variance is a^2 minus a near-equal term: float32 keeps it to ~1e-3 of a^2
    np.testing.assert_allclose(np.asarray(std) ** 2, ref_var, atol=1e-3 * amp**2)


def _table_study(m=48, seed=0):
    """Returns of every elite in m worlds (a table as transfer.world_returns gives),
    12 worlds per type, and everything the comparison needs."""
    rng = np.random.default_rng(seed)
    g = tg.random_genotypes(jax.random.key(seed), K)
    table = np.asarray(_smooth_returns(g, jax.random.key(seed + 1), m)) + 1.0
    table[0, 5] = np.nan  # a failed episode counts as the floor
    cells = np.repeat(np.arange(terrain.NUM_TYPES) * terrain.NUM_VARIANTS, m // terrain.NUM_TYPES)
    # the prior as the driver makes it: finite (a NaN prior is argmax UCB, then NaN everywhere)
    _, p = _params(np.nanmean(table, axis=0), amplitude=1.0, noise=0.05, floor=0.0)
    choices = np.stack(
        [cells, rng.integers(0, K, m), np.full(m, int(np.nanargmax(table.mean(0))))]
    ).astype(np.int32)
    return table, cells, p, choices


def test_percent_of_the_hindsight_oracle_is_at_most_100():
    table, cells, p, choices = _table_study()
    cfg = ite.ITEConfig(max_trials=10)
    out = compare.make_adaptation(cfg)(jax.random.key(0), p, jnp.asarray(table), choices)
    res = {k: np.asarray(v) for k, v in out.items()}
    assert np.all(res["ite"] <= res["hindsight"][:, None] + 1e-6)
    assert np.all(res["random"] <= res["hindsight"][:, None] + 1e-6)
    np.testing.assert_allclose(res["hindsight"], np.nanmax(table, axis=1), rtol=1e-6)
    pct = compare.percent_of_oracle(cells // terrain.NUM_VARIANTS, res, num_resamples=200)
    for row in pct.values():
        for method in compare.METHODS:
            point, lo, hi = row[method]
            assert point.shape == (10,) and np.all(point <= 100 + 1e-6)
            assert np.all(hi <= 100 + 1e-6) and np.all(lo <= point + 1e-6)
    g = compare.goal(pct)
    assert g["met"] is (not g["reasons"])  # met exactly when nothing falls short
    assert compare.goal({t: {"ite": (np.ones(3),) * 3} for t in pct})["met"] is None


def test_ite_is_compared_at_equal_effort():
    """ITE's curve at k has run k episodes, as random's has: with alpha 0 the stop rule
    fires after the first trial (reported apart: 1 trial, that trial's return), while the
    curve runs all N distinct elites and is their best so far, above the stop somewhere."""
    table, cells, p, choices = _table_study()
    n = 5
    out = compare.make_adaptation(ite.ITEConfig(max_trials=n, alpha=0.0))(
        jax.random.key(0), p, jnp.asarray(table), choices
    )
    res = {k: np.asarray(v) for k, v in out.items()}
    rows = np.where(np.isfinite(table), table, float(p.floor))
    assert np.all(res["ite_stop_trials"] == 1) and res["ite_tried"].all()
    tried = np.take_along_axis(rows, res["ite_candidate"], axis=1)
    np.testing.assert_allclose(res["ite_at_stop"], tried[:, 0], rtol=1e-6)
    np.testing.assert_allclose(res["ite"], np.maximum.accumulate(tried, axis=1), rtol=1e-6)
    assert all(len(set(c)) == n for c in res["ite_candidate"].tolist())
    assert np.any(res["ite"][:, -1] > res["ite_at_stop"] + 1e-6)
    types = cells // terrain.NUM_VARIANTS
    stops = compare.stop_rule(types, res, num_resamples=100)
    for k, name in enumerate(terrain.ENV_TYPES):
        sel = types == k
        pct = 100 * np.median(res["ite_at_stop"][sel]) / np.median(res["hindsight"][sel])
        assert stops[name]["trials"] == (1.0, 1.0, 1.0)
        assert stops[name]["pct"][0] == pytest.approx(pct, rel=1e-6)


def test_prior_error_known_answers():
    """A prior equal to every world's returns: RMSE 0, rank correlation 1; reversed: -1."""
    prior = np.arange(K, dtype=float)
    types = np.repeat(np.arange(terrain.NUM_TYPES), 2)
    valid = np.ones(K, bool)
    e = compare.prior_error(types, np.tile(prior, (8, 1)), prior, valid)
    assert e["slope"] == {"rmse": 0.0, "rank_corr": pytest.approx(1.0)}
    e = compare.prior_error(types, np.tile(prior[::-1], (8, 1)), prior, valid)
    assert e["beam"]["rank_corr"] == pytest.approx(-1.0)


def _goal_row(ite_pct, gap, n=5, b=50):
    """One type's percent_of_oracle row: ITE at ite_pct every k, best-on-average and random
    ``gap`` points below, each method's draws that value +- 1 (paired)."""
    jitter = np.linspace(-1.0, 1.0, b)[:, None] * np.ones((1, n))
    row = {"draws": {}}
    for method, value in (("ite", ite_pct), ("best_average", ite_pct - gap)):
        row[method] = (np.full(n, value), np.full(n, value - 1), np.full(n, value + 1))
        row["draws"][method] = value + jitter
    row["random"], row["draws"]["random"] = row["best_average"], row["draws"]["best_average"]
    return row


def test_the_goal_has_known_answers():
    """>= 90 % of the oracle at k = 5 on every type and above both others: met; a type at
    80 %, or a type where ITE does not beat the others, names that type."""
    ok = {t: _goal_row(95.0, 10.0) for t in terrain.ENV_TYPES}
    assert compare.goal(ok) == {"met": True, "reasons": []}
    low = dict(ok, beam=_goal_row(80.0, 10.0))
    g = compare.goal(low)
    assert g["met"] is False and g["reasons"] == ["beam: ITE at k=5 is 80 % (< 90)"]
    tied = dict(ok, stairs=_goal_row(95.0, 0.0))
    g = compare.goal(tied)
    assert g["met"] is False
    assert g["reasons"] == [
        "stairs: ITE not above best_average with an interval at k=[1, 2, 3, 5]",
        "stairs: ITE not above random with an interval at k=[1, 2, 3, 5]",
    ]


def test_gp_noise_is_measured_from_three_replications():
    rng = np.random.default_rng(0)
    t = rng.normal(0.0, 0.7, (K, 4, 5)) + np.arange(4)[None, :, None]
    amp, noise, floor = transfer.gp_scales(t, np.zeros(K), np.ones(K, bool))
    assert noise == pytest.approx(0.7, rel=0.1) and floor == pytest.approx(t.min())
    with pytest.raises(ValueError, match=r"1 replication\(s\).*allowed >= 3"):
        transfer.gp_scales(t[..., :1], np.zeros(K), np.ones(K, bool))


def test_priors_and_fixed_choices_from_a_map():
    t = np.zeros((K, K, 2), np.float32)
    t[np.arange(K), np.arange(K)] = 10.0  # every elite best in its own cell
    t[3, : terrain.NUM_VARIANTS] = 5.0  # elite 3 is good on all slopes
    t[3, 3] = 10.0
    t[41, 0, 0] = np.nan
    assert transfer.prior_mean(t, "own")[3] == 10.0
    v = terrain.NUM_VARIANTS  # elite 3: 10 in its own slope cell, 5 in the other v - 1
    assert transfer.prior_mean(t, "type")[3] == pytest.approx(((v - 1) * 5 + 10) / v)
    cells = np.array([0, 25, 79])
    ch = compare.fixed_choices(t, np.ones(K, bool), cells)
    assert ch["cell_elite"].tolist() == [0, 25, 79] and ch["type_oracle"][0] == 3
    assert ch["best_average"][0] == 3
    with pytest.raises(ValueError, match="unknown prior"):
        transfer.prior_mean(t, "nearest")


# ------------------------------------------------------------------ MJX, one tiny run
@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    from eetg_jax import driver

    cfg = driver.resolve_config(
        "eetg",
        "small",
        0,
        None,
        (
            "env.episode_seconds=1",
            "tg_episodes=24",
            "me.batch_size=16",
            "me.init_fraction=0.1",
            "me_chunk=1",
            "policy_episodes=16",
            "ars.num_directions=4",
            "ars.top_directions=2",
            "ars_chunk=2",
            "eval_batch=40",
        ),
    )
    path = tmp_path_factory.mktemp("adapt") / "run"
    driver.run_algorithm("eetg", cfg, str(path), progress=False, evaluate=False)
    return path


@pytest.fixture(scope="session")
def tiny_rep(tiny_run):
    from eetg_jax.adapt.source import load_repertoire

    rep = load_repertoire(tiny_run)
    return rep, transfer.Player(rep.env, rep.policy_fn)


@pytest.mark.slow
def test_transfer_map_pairs_worlds_and_matches_direct_rollouts(tiny_rep):
    rep, player = tiny_rep
    g = np.stack([rep.genotypes[0], rep.genotypes[0], rep.genotypes[79]])
    cells = np.array([0, 79], np.int32)
    key = jax.random.key(5)
    t = transfer.transfer_map(player, key, g, 2, rep.policy_params, cells=cells, batch_size=5)
    assert t.shape == (3, 2, 2)
    np.testing.assert_allclose(t[0], t[1], rtol=1e-5)  # same elite, same worlds
    from eetg_jax import rollout as R

    tasks, keys = R.cell_batch(jnp.tile(jnp.asarray(cells), 2), key, noise=True)  # world r * C + j
    direct = player.play(
        jnp.asarray(g[[2, 2, 2, 2]]),
        tasks,
        keys,
        jnp.tile(jnp.asarray(cells), 2),
        rep.policy_params,
    )
    np.testing.assert_allclose(t[2].T.reshape(-1), np.asarray(direct), rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="replications"):
        transfer.transfer_map(player, key, g, 0)


def _fake_map(rep, path):
    """A transfer map written by hand (the 80 x 80 map costs minutes of CPU): the adapt
    command then reuses it, and only the trial-and-error episodes run."""
    rng = np.random.default_rng(0)
    f = np.nan_to_num(rep.fitness, nan=0.0)
    t = (f[:, None, None] + rng.normal(0, 0.3, (K, K, 3))).astype(np.float32)
    np.savez(
        path / "transfer.npz",
        policy=t,
        open_loop=t,
        genotypes=rep.genotypes,
        fitness=rep.fitness,
        prior_own=transfer.prior_mean(t, "own"),
        prior_type=transfer.prior_mean(t, "type"),
    )


@pytest.mark.slow
def test_adapt_writes_its_files(tiny_run, tiny_rep):
    from eetg_jax.adapt.driver import adapt

    _fake_map(tiny_rep[0], tiny_run)
    s = adapt(tiny_run, trials=3, replications=3)
    for name in ("adaptation.md", "adaptation.csv", "adaptation.png", "adaptation.json"):
        assert (tiny_run / name).exists()
    assert set(s["pct_of_hindsight"]) == set(terrain.ENV_TYPES)
    res = np.load(tiny_run / "adaptation.npz")
    assert res["ite"].shape == (K, 3) and np.all(np.isfinite(res["ite"]))
    assert np.all(np.diff(res["ite"], axis=1) >= 0)
    assert np.all(res["ite"] <= res["hindsight"][:, None]) and res["world_returns"].shape == (K, K)
    # the first trial is the candidate with the highest prior upper bound, the same everywhere
    assert len(set(res["ite_candidate"][:, 0].tolist())) == 1
    md = (tiny_run / "adaptation.md").read_text()
    assert "% of the hindsight oracle" in md and "k=3" in md and "not measured" in md
    t = np.load(tiny_run / "transfer.npz")["policy"][tiny_rep[0].filled]  # the filled elites
    measured = np.sqrt(np.mean(np.var(t, axis=-1, ddof=1)))  # the spread of 3 replications
    assert s["gp"]["noise"] == pytest.approx(measured, rel=1e-3)


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "eetg_jax", "adapt", *args],
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["--trials", "0"], "argument --trials: 0 out of range; allowed: 1.."),
        (["--replications", "-1"], "argument --replications: -1 out of range; allowed: 3.."),
        (["--replications", "1"], "argument --replications: 1 out of range; allowed: 3.."),
        (["--prior", "nearest"], "invalid choice"),
        (["--bogus"], "unrecognized arguments"),
    ],
)
def test_adapt_bad_options(tmp_path, args, message):
    (tmp_path / "config.json").write_text(
        json.dumps({"algorithm": "eetg"})
    )  # the option is what is wrong
    r = _cli(str(tmp_path), *args)
    assert r.returncode == 2 and message in r.stderr


def test_adapt_needs_a_finished_repertoire(tmp_path):
    r = _cli(str(tmp_path))
    assert r.returncode == 2 and "not a run directory" in r.stderr
    (tmp_path / "config.json").write_text(json.dumps({"algorithm": "eetg"}))
    r = _cli(str(tmp_path))
    assert r.returncode == 2 and "no finished repertoire" in r.stderr.strip().splitlines()[-1]


def test_unseen_worlds_are_in_other_cells_than_the_map():
    """--cells-per-type K: the unseen worlds' K cells per type are not the map's (before the
    fix, 4 of the 20 were at K = 5 with adapt's default seed) wherever a type has K others;
    draws that met none of the map's cells are unchanged (make eetg's K = 1 study)."""
    from eetg_jax.adapt.driver import study_cells

    v = terrain.NUM_VARIANTS
    for per_type in (1, 2, 3, 5, 8, 10):
        map_, env = study_cells(0, per_type)
        assert env is not None and not set(map_.tolist()) & set(env.tolist()), per_type
        assert np.array_equal(np.bincount(env // v, minlength=4), np.full(4, per_type))
        assert np.unique(env).size == env.size
    for per_type in (1, 2, 3):  # these draws never met the map's cells
        assert np.array_equal(
            study_cells(0, per_type)[1], transfer.map_cells(jax.random.key(60_000), per_type)
        )
    map_, env = study_cells(0, 15)  # 5 others per type: 10 of the map's must be taken
    assert len(set(map_.tolist()) & set(env.tolist())) == 4 * (15 - (v - 15))
    assert study_cells(0, v)[1] is None and study_cells(0, v)[0].size == K


@pytest.mark.slow
def test_cheap_study_over_a_subset_of_cells(tiny_run, tiny_rep):
    """--cells-per-type 1: a map over 4 cells plus each elite in its own cell, unseen
    worlds in 4 other cells; the priors and choices come from the subset. 20 worlds per
    cell and 3 trials: the 80 worlds and the trial budget of test_adapt_writes_its_files,
    so the trial-and-error program compiles once for both (the persistent compile cache)."""
    from eetg_jax.adapt.driver import adapt

    types = terrain.NUM_TYPES  # one cell per type
    cells = transfer.map_cells(jax.random.key(0), 1)
    assert cells.shape == (types,)
    assert np.array_equal(cells // terrain.NUM_VARIANTS, np.arange(types))
    assert np.array_equal(transfer.map_cells(jax.random.key(0), terrain.NUM_VARIANTS), np.arange(K))
    s = adapt(
        tiny_run,
        trials=3,
        replications=3,
        envs_per_cell=K // types,
        cells_per_type=1,
        open_loop=False,
        recompute=True,
    )
    saved = np.load(tiny_run / "transfer.npz")
    assert saved["policy"].shape == (K, types, 3) and saved["own_policy"].shape == (K, 3)
    np.testing.assert_allclose(saved["prior_own"], saved["own_policy"].mean(axis=1), rtol=1e-5)
    assert (
        s["envs"] == K
        and s["env_cells"] == types
        and s["map_cells"] == types
        and set(s["pct_of_hindsight"]) == set(terrain.ENV_TYPES)
    )
    assert f"in {types} random cells" in (tiny_run / "adaptation.md").read_text()
