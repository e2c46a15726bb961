"""The Table I claims are decided over seeds (synthetic returns with known answers)."""

import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from eetg_jax import claims
from eetg_jax.algorithms.base import PAPER_BUDGETS
from eetg_jax.envs.a1 import terrain

MAX_RETURN = 100.0  # claim (c)'s delta = 4.0
DELTA = claims.NON_INFERIORITY_FRACTION * MAX_RETURN
# Table I's episodes (TG + policy budgets).
EPISODES = {n: sum(PAPER_BUDGETS[n]) for n in ("eetg", "cmaes_pmtg_ind")}
ROOT = Path(__file__).resolve().parents[1]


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


def test_the_same_returns_are_undecided_not_contradicted():
    """Every algorithm (and every type) the very same returns: every difference is 0 with a
    seed spread around it, so no interval shows a claim or its opposite."""
    one = _returns([15] * 4, seed_sd=0.0) + np.array([-6.0, -3, 0, 3, 6])[:, None, None]
    one[:, 60:] = one[:, :20]  # the beam the same cells as the slope
    # (c): an interval of 0 +- t(8) x 3 = 6.9 is wider than delta = 4: no margin shown
    same = dict.fromkeys(claims.MAIN, one)
    c = {x.key: x for x in claims.decide(same, EPISODES, MAX_RETURN)}
    assert {k: x.verdict for k, x in c.items()} == dict.fromkeys("abcd", "undecided")
    assert "eetg vs pmtg_enc: tie/tie/tie/tie (undecided)" in c["a"].detail
    assert "eetg: tie/tie/tie" in c["d"].detail


def test_the_opposite_shown_contradicts():
    """Both PMTGs clearly above the learnt TGs: (a) and (b) are contradicted, not just
    undecided; a type below the beam contradicts (d)."""
    r = _clear()
    r["pmtg_enc"], r["pmtg_ind"] = (_returns([30, 30, 30, 12], seed=20 + i) for i in range(2))
    r["eetg"] = _returns([20, 20, 8, 10], seed=30)  # uneven below the beam
    v = _verdicts(r)
    assert v["a"] == v["b"] == v["d"] == "contradicts"
    d = claims.decide(r, EPISODES, MAX_RETURN)[3]
    assert "eetg: win/win/loss" in d.detail


def test_three_of_four_types_known_answers():
    """A pair agrees with 3 wins, contradicts with 2 losses, else is undecided; a claim is
    contradicted by one contradicting pair, untestable before undecided."""
    w, lo, t = "win", "loss", "tie"
    assert claims.pair_verdict([w, w, w, t]) == "agrees"
    assert claims.pair_verdict([w, w, w, lo]) == "agrees"
    assert claims.pair_verdict([w, w, t, t]) == "undecided"
    assert claims.pair_verdict([w, t, lo, t]) == "undecided"
    assert claims.pair_verdict([w, w, lo, lo]) == "contradicts"
    assert claims.pair_verdict(["untestable"] * 4) == "untestable"
    assert claims.combine(["agrees", "undecided", "contradicts"]) == "contradicts"
    assert claims.combine(["agrees", "undecided", "untestable"]) == "untestable"
    assert claims.combine(["agrees", "undecided"]) == "undecided"
    assert claims.combine(["agrees", "agrees"]) == "agrees"
    with pytest.raises(ValueError, match=r"unknown verdict\(s\) \['disagrees'\]: allowed"):
        claims.combine(["disagrees"])
    # through decide: EETG wins on 3 types and ties the beam vs both PMTGs
    r = _clear()
    for n in claims.PMTG:
        r[n] = _returns([14, 14, 14, 10], seed=40 + claims.PMTG.index(n))
    c = claims.decide(r, EPISODES, MAX_RETURN)[0]
    assert c.verdict == "agrees" and "eetg vs pmtg_enc: win/win/win/tie (agrees)" in c.detail
    # ... and on 2 types only
    r["eetg"] = _returns([20, 20, 14, 10], seed=41)
    c = claims.decide(r, EPISODES, MAX_RETURN)[0]
    assert c.verdict == "undecided" and "eetg vs pmtg_ind: win/win/tie/tie (undecided)" in c.detail


def test_one_seed_is_untestable():
    one = _clear(seeds=1)
    v = _verdicts(one)
    assert v == dict.fromkeys("abcd", "untestable")
    c = {x.key: x for x in claims.decide(one, EPISODES, MAX_RETURN)}
    assert "untestable (seeds eetg 1, pmtg_enc 1)" in c["a"].detail
    # too many episodes contradicts (c) whatever the seeds
    five_times = dict.fromkeys(EPISODES, EPISODES["cmaes_pmtg_ind"])
    assert _verdicts(one, five_times)["c"] == "contradicts"
    assert claims.compare(one, "eetg", "pmtg_enc") == ["untestable"] * 4


def test_two_seeds_are_untestable_three_are_not():
    """The boundary: 2 seeds give an interval (1 degree of freedom) but no claim; 3 decide
    the clear case; 1 seed has no interval at all."""
    assert _verdicts(_clear(seeds=2)) == dict.fromkeys("abcd", "untestable")
    assert _verdicts(_clear(seeds=3)) == dict.fromkeys("abcd", "agrees")
    mixed = dict(_clear(seeds=3), pmtg_ind=_clear(seeds=2)["pmtg_ind"])
    assert claims.compare(mixed, "eetg", "pmtg_ind") == ["untestable"] * 4
    assert claims.compare(mixed, "eetg", "pmtg_enc") == ["win"] * 4
    two = _clear(seeds=2)["eetg"]
    d, lo, hi = claims.difference_interval(two, two - 1.0)
    assert d == pytest.approx(1.0) and lo < hi
    with pytest.raises(ValueError, match=r"the first side has 1 seed\(s\): .* needs >= 2"):
        claims.difference_interval(two[:1], two)
    with pytest.raises(ValueError, match=r"of the same cells, got shapes \(2, 80, 4\) and \(2, 19"):
        claims.difference_interval(two, two[:, :19])
    with pytest.raises(ValueError, match=r"paired needs the same seeds, got 2 and 3"):
        claims.difference_interval(two, _clear(seeds=3)["eetg"], paired=True)


def test_claim_d_needs_every_main_algorithm():
    only = {"eetg": _clear()["eetg"]}
    d = claims.decide(only, EPISODES, MAX_RETURN)[3]
    assert d.verdict == "untestable"
    assert d.detail == "no runs of pmtg_enc, pmtg_ind, cmaes_pmtg_enc, cmaes_pmtg_ind"


def test_c_is_a_non_inferiority_test():
    """(c) agrees when the interval of EETG - CMAES-PMTG (Ind.) lies above -delta (EETG far
    better passes: not an equivalence test), contradicts when it lies below -delta, and is
    undecided when it straddles -delta."""
    base = {n: r for n, r in _clear().items() if n in ("eetg", "cmaes_pmtg_ind")}
    cases = ((-0.8 * DELTA, "agrees"), (10 * DELTA, "agrees"), (-1.2 * DELTA, "contradicts"))
    for shift, verdict in cases:
        r = dict(base, eetg=base["cmaes_pmtg_ind"] + shift)
        c = claims.decide(r, EPISODES, MAX_RETURN)[2]
        assert c.verdict == verdict, (shift, c.detail)
        assert f"non-inferiority test, margin delta = {DELTA:.4g}" in c.detail
    offsets = np.array([-6.0, -3, 0, 3, 6])[:, None, None]  # Welch half-width ~5.9 > delta
    spread = dict(base, eetg=base["cmaes_pmtg_ind"] + offsets)
    c = claims.decide(spread, EPISODES, MAX_RETURN)[2]
    assert c.verdict == "undecided", c.detail
    assert claims.non_inferiority_verdict(-1.0, 5.0, 2.0) == "agrees"
    assert claims.non_inferiority_verdict(-3.0, 5.0, 2.0) == "undecided"
    assert claims.non_inferiority_verdict(-9.0, -2.5, 2.0) == "contradicts"
    # the paper's ratio (0.205) passes, a bit more contradicts
    for eetg_eps, verdict in ((205, "agrees"), (215, "contradicts")):
        ep = {"eetg": eetg_eps, "cmaes_pmtg_ind": 1000}
        assert claims.decide(base, ep, MAX_RETURN)[2].verdict == verdict


def test_beam_lowest_needs_an_interval_not_an_argmin():
    r = _clear()
    # PMTG (Enc.)'s beam a hair below its other types: the argmin says beam, the test not
    r["pmtg_enc"] = _returns([14, 14, 14, 13.95], seed=9)
    d = claims.decide(r, EPISODES, MAX_RETURN)[3]
    assert d.verdict == "undecided" and "pmtg_enc: tie/tie/tie" in d.detail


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


def test_same_cells_sees_a_gain_that_seed_spread_hides():
    """One model with and without its policy, on the same cells and noise draws: a gain of
    0.5 in every cell, under a seed-to-seed spread of 5, is a win paired by seed and a tie
    unpaired (Welch); gains of +1, -1 and 0 in the three seeds stay a tie."""
    rng = np.random.default_rng(1)
    cells = rng.standard_normal((1, 20, 1))
    alone = 5.0 * rng.standard_normal((3, 1, 1)) + cells + 0.1 * rng.standard_normal((3, 20, 2))
    _, lo, hi = claims.difference_interval(alone + 0.5, alone)
    assert lo < 0 < hi
    d, lo, hi = claims.difference_interval(alone + 0.5, alone, same_cells=True)
    assert (d, lo, hi) == pytest.approx((0.5, 0.5, 0.5))
    mixed = alone + np.array([1.0, -1.0, 0.0])[:, None, None]
    d, lo, hi = claims.difference_interval(mixed, alone, same_cells=True)
    half = stats.t.ppf(0.975, 2) * 1.0 / np.sqrt(3)  # per-seed gains' SD is 1
    assert (d, lo, hi) == pytest.approx((0.0, -half, half))
    with pytest.raises(ValueError, match="equal shapes"):
        claims.difference_interval(alone, alone[:, :, :1], same_cells=True)


def test_policy_gain_per_type_known_answers():
    """claims.policy_gain (the learning curve's and the README's line): a policy that adds
    2 on every slope cell and nothing elsewhere, on 4 seeds with a seed spread of 5, is
    above on slope and undecided on the others; its interval is the paired t over seeds."""
    rng = np.random.default_rng(3)
    alone = 5.0 * rng.standard_normal((4, 1, 1)) + rng.standard_normal((4, terrain.NUM_CELLS, 2))
    gain = np.zeros((1, terrain.NUM_CELLS, 1))
    gain[:, : terrain.NUM_VARIANTS] = 2.0
    jitter = np.array([0.1, -0.1, 0.2, -0.2])[:, None, None]
    pol = alone + gain + jitter
    g = claims.policy_gain(pol, alone)
    assert [x["type"] for x in g] == list(terrain.ENV_TYPES)
    assert [x["outcome"] for x in g] == ["win", "tie", "tie", "tie"]
    half = stats.t.ppf(0.975, 3) * np.std([0.1, -0.1, 0.2, -0.2], ddof=1) / 2
    assert (g[0]["gain"], g[0]["lo"], g[0]["hi"]) == pytest.approx((2.0, 2 - half, 2 + half))
    assert g[0]["seeds_needed"] == 3 and g[1]["seeds_needed"] is None
    with pytest.raises(ValueError, match="1 seed"):
        claims.policy_gain(pol[:1], alone[:1])


def test_welch_interval_known_answer():
    """Welch's interval by hand: seeds 1, 2, 3 against 0, 0, 3, 5 (variances 1 and 6)."""
    va, vb = 1.0, 6.0
    se = np.sqrt(va / 3 + vb / 4)
    df = se**4 / ((va / 3) ** 2 / 2 + (vb / 4) ** 2 / 3)
    half = stats.t.ppf(0.975, df) * se
    got = claims.welch_interval(np.array([1.0, 2, 3]), np.array([0.0, 0, 3, 5]))
    assert got == pytest.approx((0.0, -half, half))
    assert claims.welch_df(va, vb, 3, 4) == pytest.approx(df)


def _calibration():
    spec = importlib.util.spec_from_file_location(
        "interval_calibration", ROOT / "experiments" / "interval_calibration.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_intervals_keep_their_error_rate_at_3_and_5_seeds():
    """The null and power simulation that chose the interval over seeds
    (experiments/interval_calibration.py; docs/choices.md, "Claims"): two algorithms of one
    distribution (seed SD 2, cell-by-seed 0.5, episode noise 0.5, the same cells, R = 2) are
    decided on <= 7 % of 1,000 types at 3 and at 5 seeds (the percentile bootstrap decided 16 %
    at 3); a gap of twice the seed SD is a win on >= 70 % at 5."""
    cal = _calibration()
    rates = {
        (s, gap): cal.decided_rate(cal.welch, s, gap, 1000, seed=10 * s + int(gap))
        for s in (3, 5)
        for gap in (0.0, 2 * cal.SEED_SD)
    }
    assert rates[3, 0.0] <= 0.07 and rates[5, 0.0] <= 0.07, rates
    assert rates[5, 4.0] >= 0.70, rates


def test_seeds_needed_known_answers():
    """The fewest seeds a side at which the observed difference would be decided: a gap of
    1 under per-seed SDs of 1 (Welch) needs the n with t(df) sqrt(2 / n) < 1."""
    a, b = np.array([0.0, 1.0, 2.0]) + 1.0, np.array([0.0, 1.0, 2.0])
    n = claims.seeds_needed(a, b)
    assert stats.t.ppf(0.975, 2 * n - 2) * np.sqrt(2 / n) < 1
    assert stats.t.ppf(0.975, 2 * n - 4) * np.sqrt(2 / (n - 1)) >= 1
    assert n == 9  # t(16) x 0.471 = 0.999
    assert claims.seeds_needed(a, b, paired=True) == claims.MIN_SEEDS  # differences all 1
    assert claims.seeds_needed(b, b) is None  # no difference is never decided
    assert claims.seeds_needed(b + 30, b) == claims.MIN_SEEDS
    # non-inferiority: a difference of -1 with margin 1 is never decided, with margin 3 is
    assert claims.seeds_needed(b - 1, b, margin=1.0) is None
    assert claims.seeds_needed(b - 1, b, margin=3.0) == claims.seeds_needed(b + 2, b)
    with pytest.raises(ValueError, match=r"has 1 seed\(s\)"):
        claims.seeds_needed(b[:1], b)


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
    # per seed, 40 % / 50 % / 60 % of the episodes above 1: mean 0.5, SD 0.1 over seeds
    p = np.zeros((3, 20, 2))
    for s, k in enumerate((16, 20, 24)):
        p[s].flat[:k] = 2.0
    point, lo, hi = claims.performance_profile(p, np.array([-1.0, 1.0, 3.0]))
    half = stats.t.ppf(0.975, 2) * 0.1 / np.sqrt(3)
    np.testing.assert_allclose(point, [1.0, 0.5, 0.0])
    np.testing.assert_allclose(lo, [1.0, 0.5 - half, 0.0])
    np.testing.assert_allclose(hi, [1.0, 0.5 + half, 0.0])
    point, lo, _ = claims.performance_profile(p[:1], np.array([1.0]))
    assert point[0] == 0.4 and np.isnan(lo[0])  # one seed: no band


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
    assert [r["claim"] for r in saved["seeds_needed"]] == list("aaaaaabbbbcddddd")
    c = saved["seeds_needed"][10]
    assert c["comparison"] == "eetg - cmaes_pmtg_ind" and c["types"] == list(terrain.ENV_TYPES)
    assert saved["seeds_needed"][0]["seeds"] == [claims.MIN_SEEDS] * 4  # a clear gap
    assert re.search(r"\| \(a\) \| eetg - pmtg_enc \| \+[56]\.\d\d: 3 \|", md)
    report.profile_figure(_results(_clear(seeds=2)), tmp_path / "fig_profiles.png")
    import matplotlib.image

    img = matplotlib.image.imread(tmp_path / "fig_profiles.png")
    assert img.shape[:2] == (374, 1584)  # 4 panels of 3.6 x 3.4 in at 110 dpi
    one = report.write_claims(_results(_clear(seeds=1)), tmp_path)  # a GPU table of 1 seed
    saved = json.loads((tmp_path / "claims.json").read_text())
    assert [c["verdict"] for c in saved["claims"]] == ["untestable"] * 4
    assert saved["seeds_needed"] == [] and saved["iqm"]["eetg"]["slope"][1:] == [None, None]
    assert "| eetg | 2" in one and "(1 seed) |" in one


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


def test_one_seed_gain_is_the_paired_difference_over_a_types_cells():
    """make eetg's last line: per type the mean over 20 cells of policy minus TGs alone,
    with a t-interval over the cells; a NaN episode scored as in the evaluation."""
    rng = np.random.default_rng(0)
    alone = rng.normal(5.0, 1.0, (80, 3))
    policy = alone + np.repeat([0.5, -0.5, 0.0, 2.0], 20)[:, None] + rng.normal(0, 0.1, (80, 3))
    gain = claims.one_seed_gain(policy, alone)
    assert list(gain) == ["slope", "stairs", "uneven", "beam"]
    for t, want in zip(gain, (0.5, -0.5, 0.0, 2.0), strict=True):
        m, lo, hi = gain[t]
        assert lo < want < hi and lo < m < hi and hi - lo < 0.2
    policy[0, 0] = np.nan  # a failed episode: its type's lowest finite return, not NaN
    assert np.isfinite(claims.one_seed_gain(policy, alone)["slope"]).all()
