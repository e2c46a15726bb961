"""The Table I claims are decided over seeds (synthetic returns with known answers)."""

import json

import numpy as np
import pytest

from eetg_jax import claims
from eetg_jax.algorithms.base import PAPER_BUDGETS
from eetg_jax.envs.a1 import terrain

MAX_RETURN = 100.0  # claim (c)'s delta = 4.0
DELTA = claims.EQUIVALENCE_FRACTION * MAX_RETURN
# Table I's episodes (TG + policy budgets).
EPISODES = {n: sum(PAPER_BUDGETS[n]) for n in ("eetg", "cmaes_pmtg_ind")}


def _returns(per_type, seeds=5, seed_sd=0.2, noise=0.5, reps=4, seed=0):
    """[seeds, 80, reps]: a type mean, a per-seed offset (one trained model each) and
    episode noise."""
    rng = np.random.default_rng(seed)
    means = np.repeat(np.asarray(per_type, float), terrain.NUM_VARIANTS)[None, :, None]
    offset = seed_sd * rng.standard_normal((seeds, 1, 1))
    return means + offset + noise * rng.standard_normal((seeds, terrain.NUM_CELLS, reps))


def _clear(seeds=5):
    """Every claim holds by a wide margin."""
    per = {
        "eetg": [20, 20, 20, 10],
        "cmaes_pmtg_ind": [20, 20, 20, 10],
        "cmaes_pmtg_enc": [17, 17, 17, 9],
        "pmtg_enc": [14, 14, 14, 8],
        "pmtg_ind": [14, 14, 14, 8],
    }
    return {n: _returns(p, seeds, seed=i) for i, (n, p) in enumerate(per.items())}


def _verdicts(returns, episodes=EPISODES):
    return {c.key: c.verdict for c in claims.decide(returns, episodes, MAX_RETURN)}


def test_a_clear_difference_is_decided():
    assert _verdicts(_clear()) == dict.fromkeys("abcd", "agrees")


def test_no_real_difference_does_not_agree():
    """Every algorithm the same: (a), (b) refuted; (c) with seeds too spread to show
    equivalence within delta (a tie is not a pass); (d) with no beam effect refuted."""
    same = {n: _returns([15] * 4, seed_sd=3.0, seed=i) for i, n in enumerate(claims.MAIN)}
    v = _verdicts(same)
    assert v["a"] == v["b"] == v["d"] == "disagrees"
    assert v["c"] != "agrees"
    # with no seed spread, the same returns are equivalent: (c) agrees on its numbers
    tight = {n: _returns([15] * 4, seed_sd=0.0, seed=i) for i, n in enumerate(claims.MAIN)}
    assert _verdicts(tight)["c"] == "agrees"


def test_no_real_difference_rarely_passes_b():
    """Over many null data sets, "each pair wins on 3 of 4 types" almost never passes
    (wins > losses passed about a quarter of the time)."""
    passed = 0
    for s in range(10):
        same = {
            n: _returns([15] * 4, seeds=3, seed_sd=0.3, noise=1.0, reps=2, seed=100 * s + i)
            for i, n in enumerate(claims.SET_OF_TG + claims.SINGLE_TG)
        }
        res = claims.decide(same, EPISODES, MAX_RETURN)[1]
        passed += res.verdict == "agrees"
    assert passed == 0


def test_one_seed_is_untestable():
    one = _clear(seeds=1)
    v = _verdicts(one)
    assert v == dict.fromkeys("abcd", "untestable")
    c = {x.key: x for x in claims.decide(one, EPISODES, MAX_RETURN)}
    assert "untestable (seeds eetg 1, pmtg_enc 1)" in c["a"].detail
    # too many episodes refutes (c) whatever the seeds
    five_times = dict.fromkeys(EPISODES, EPISODES["cmaes_pmtg_ind"])
    assert _verdicts(one, five_times)["c"] == "disagrees"
    assert claims.compare(one, "eetg", "pmtg_enc") == ["untestable"] * 4


def test_equivalence_at_both_sides_of_delta():
    base = {n: r for n, r in _clear().items() if n in ("eetg", "cmaes_pmtg_ind")}
    for shift, verdict in ((-0.8 * DELTA, "agrees"), (-1.2 * DELTA, "disagrees")):
        r = dict(base, eetg=base["cmaes_pmtg_ind"] + shift)
        c = claims.decide(r, EPISODES, MAX_RETURN)[2]
        assert c.verdict == verdict, c.detail
        assert f"delta = {DELTA:.4g}" in c.detail
    # the paper's ratio (0.205) passes, a bit more does not
    for eetg_eps, verdict in ((205, "agrees"), (215, "disagrees")):
        ep = {"eetg": eetg_eps, "cmaes_pmtg_ind": 1000}
        assert claims.decide(base, ep, MAX_RETURN)[2].verdict == verdict


def test_beam_lowest_needs_an_interval_not_an_argmin():
    r = _clear()
    # PMTG (Enc.)'s beam a hair below its other types: the argmin says beam, the test not
    r["pmtg_enc"] = _returns([14, 14, 14, 13.95], seed=9)
    d = claims.decide(r, EPISODES, MAX_RETURN)[3]
    assert d.verdict == "disagrees" and "pmtg_enc: tie/tie/tie" in d.detail


def test_within_noise_is_a_tie_not_a_win():
    rng = np.random.default_rng(0)
    a = rng.standard_normal((5, 20, 4))
    b = rng.standard_normal((5, 20, 4)) + 0.01
    _, lo, hi = claims.difference_interval(a, b)
    assert lo < 0 < hi
    _, lo, _ = claims.difference_interval(a + 1.0, b)
    assert lo > 0


def test_seed_spread_widens_the_interval():
    """The unit of replication is the seed: the same episodes, but a spread between
    seeds, give a wider interval than episodes pooled from one model would."""
    tight = _returns([15] * 4, seed_sd=0.0)
    spread = _returns([15] * 4, seed_sd=2.0)
    _, lo_t, hi_t = claims.interval(claims.type_values(tight, 0))
    _, lo_s, hi_s = claims.interval(claims.type_values(spread, 0))
    assert hi_s - lo_s > 3 * (hi_t - lo_t)


def test_same_cells_sees_a_gain_that_cell_spread_hides():
    """One model with and without its policy, on the same cells and noise draws: a gain of
    0.5 in every cell, under a cell-to-cell spread of 5, is a win when both are drawn
    alike, a tie when drawn apart; differences that cancel between cells stay a tie."""
    rng = np.random.default_rng(1)
    alone = 5.0 * rng.standard_normal((3, 20, 1)) + 0.1 * rng.standard_normal((3, 20, 2))
    _, lo, hi = claims.difference_interval(alone + 0.5, alone, paired=True)
    assert lo < 0 < hi
    d, lo, _ = claims.difference_interval(alone + 0.5, alone, same_cells=True)
    assert lo > 0 and d == pytest.approx(0.5, abs=0.1)
    mixed = alone + np.where(rng.random((3, 20, 1)) < 0.5, 1.0, -1.0)
    _, lo, hi = claims.difference_interval(mixed, alone, same_cells=True)
    assert lo < 0 < hi
    with pytest.raises(ValueError, match="equal shapes"):
        claims.difference_interval(alone, alone[:, :, :1], same_cells=True)


def test_nan_scores_the_lowest_return_of_its_type():
    r = _clear()
    r["pmtg_enc"] = r["pmtg_enc"] - 30.0  # negative returns: 0 would outrank a real fall
    r["eetg"][0, 3, 0] = np.nan
    floor = claims.type_floor(r)
    assert floor[0] == pytest.approx(np.nanmin(r["pmtg_enc"][:, :20])) and floor[0] < 0
    assert claims.type_values(r["eetg"], 0, floor[0])[0, 3, 0] == floor[0]
    from eetg_jax.evaluation import per_type_medians, scored_returns

    one = r["eetg"][0]
    assert scored_returns(one)[3, 0] == np.nanmin(one[:20])  # alone: its own type's lowest
    assert np.isfinite(list(per_type_medians(one).values())).all()


def test_bad_inputs_say_what_is_wrong():
    with pytest.raises(ValueError, match=r"max_episode_return must be > 0, got 0"):
        claims.decide(_clear(), EPISODES, 0.0)
    with pytest.raises(ValueError, match=r"returns must be \[seeds, 80, replications\]"):
        claims.type_values(np.zeros((80, 3)), 0)


def test_iqm_and_profile():
    v = claims.type_values(_clear()["eetg"], 0)
    m, lo, hi = claims.interval(v, claims.iqm)
    assert lo < m < hi and abs(m - 20) < 0.5
    taus = np.array([0.0, 20.0, 40.0])
    point, lo, hi = claims.performance_profile(v, taus)
    assert point[0] == 1.0 and point[2] == 0.0 and lo[1] <= point[1] <= hi[1]


def _results(returns, scale=0.01):
    return {
        n: {
            "returns": np.concatenate(list(r), axis=1),
            "seed_returns": r,
            "episodes": {"total": EPISODES.get(n, 1) * scale},
            "devices": ["NVIDIA H100 80GB HBM3"],
            "max_episode_return": MAX_RETURN,
        }
        for n, r in returns.items()
    }


def test_table_writes_the_claims_iqm_and_profiles(tmp_path):
    from eetg_jax import report

    md = report.write_claims(_results(_clear()), tmp_path)
    assert "Table I x 0.01" in md and "NVIDIA H100 80GB HBM3" in md and "eetg 5" in md
    assert "Interquartile mean" in md
    saved = json.loads((tmp_path / "claims.json").read_text())
    assert [c["verdict"] for c in saved["claims"]] == ["agrees"] * 4
    assert saved["budget_scale"] == 0.01 and saved["min_seeds"] == 3
    assert set(saved["iqm"]["eetg"]) == set(terrain.ENV_TYPES)
    report.profile_figure(_results(_clear(seeds=2)), tmp_path / "fig_profiles.png")
    assert (tmp_path / "fig_profiles.png").stat().st_size > 0


def _write_run(root, name, seed, overrides=(), returns=None):
    from eetg_jax import driver
    from eetg_jax.config import to_dict

    run = root / f"{name}-s{seed}-{len(list(root.iterdir()))}"
    run.mkdir()
    cfg = driver.resolve_config(name, "small", seed, None, tuple(overrides))
    (run / "config.json").write_text(json.dumps({"algorithm": name, **to_dict(cfg)}))
    episodes = {"tg_optimisation": 0, "policy_optimisation": 0, "total": 0}
    (run / "summary.json").write_text(json.dumps({"algorithm": name, "episodes": episodes}))
    np.savez(run / "evaluation.npz", returns=np.ones((80, 2)) if returns is None else returns)
    return run


def test_table_refuses_runs_of_different_episode_lengths(tmp_path):
    """A return grows with the episode: driver.collect (behind `table`) refuses to put a
    5 s run and a 2 s run in one Table I, naming both, instead of ranking them by length."""
    from eetg_jax import driver

    a = _write_run(tmp_path, "eetg", 0, ("env.episode_seconds=5.0",))
    b = _write_run(tmp_path, "eetg", 1, ("env.episode_seconds=2.0",))
    with pytest.raises(ValueError, match=rf"{a.name}: 5.0 s.*{b.name}: 2.0 s"):
        driver.collect(tmp_path)
    (a / "summary.json").unlink()  # no longer a finished run: the rest is collected
    assert set(driver.collect(tmp_path)) == {"eetg"}


def test_table_refuses_mixed_budgets_and_duplicate_seeds(tmp_path):
    from eetg_jax import driver

    a = _write_run(tmp_path, "pmtg_enc", 0)
    b = _write_run(tmp_path, "pmtg_enc", 1, ("policy_episodes=4224",))  # 4 x the other
    with pytest.raises(ValueError, match=rf"differ in budget scale.*{a.name}: x0.0002.*{b.name}"):
        driver.collect(tmp_path)
    (b / "summary.json").unlink()
    c = _write_run(tmp_path, "pmtg_enc", 0)
    with pytest.raises(ValueError, match=rf"runs {a.name}, {c.name} are all pmtg_enc seed 0"):
        driver.collect(tmp_path)
    (c / "summary.json").unlink()
    for s in (2, 1):  # seeds come back in order of cfg.seed, whatever the run names
        _write_run(tmp_path, "pmtg_enc", s, returns=np.full((80, 2), float(s)))
    out = driver.collect(tmp_path)["pmtg_enc"]
    assert out["seed_ids"] == [0, 1, 2] and out["seed_returns"].shape == (3, 80, 2)
    assert out["seed_returns"][:, 0, 0].tolist() == [1.0, 1.0, 2.0]
    assert out["max_episode_return"] > 0
