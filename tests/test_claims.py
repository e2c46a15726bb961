"""The Table I claims are decided by the numbers (synthetic returns with known answers)."""

import numpy as np
import pytest

from eetg_jax import claims
from eetg_jax.algorithms.base import PAPER_BUDGETS
from eetg_jax.envs.a1 import terrain

RNG = np.random.default_rng(0)


def _returns(per_type, noise=0.5, reps=20):
    """[80, reps] returns with the given median per type."""
    means = np.repeat(np.asarray(per_type, float), terrain.NUM_VARIANTS)[:, None]
    return means + noise * RNG.standard_normal((terrain.NUM_CELLS, reps))


PAPERLIKE = {  # Table I's medians, divided by 10
    "eetg": _returns([19.4, 17.3, 16.8, 14.0]),
    "pmtg_enc": _returns([15.7, 15.7, 15.7, 15.7]),
    "pmtg_ind": _returns([14.5, 14.3, 15.3, 15.3]),
    "cmaes_pmtg_enc": _returns([18.7, 16.4, 16.8, 15.9]),
    "cmaes_pmtg_ind": _returns([18.7, 16.9, 16.8, 16.6]),
}
# Table I's episodes (TG + policy budgets).
EPISODES = {n: sum(PAPER_BUDGETS[n]) for n in ("eetg", "cmaes_pmtg_ind")}


def _verdicts(returns, episodes=EPISODES):
    return {c.key: c.verdict for c in claims.decide(returns, episodes)}


def test_paper_table_agrees_with_all_four_claims():
    assert _verdicts(PAPERLIKE) == {"a": "agrees", "b": "agrees", "c": "agrees", "d": "agrees"}


def test_claims_fail_when_the_numbers_say_otherwise():
    flipped = dict(
        PAPERLIKE,
        pmtg_enc=_returns([25.0, 25.0, 25.0, 25.0]),
        eetg=_returns([10.0, 10.0, 10.0, 12.0]),
    )
    v = _verdicts(flipped)
    assert v["a"] == v["b"] == v["c"] == v["d"] == "disagrees"
    # the same returns as CMAES-PMTG (Ind.), but five times its episodes: (c) fails on budget
    same = dict(PAPERLIKE, eetg=PAPERLIKE["cmaes_pmtg_ind"])
    episodes = dict.fromkeys(EPISODES, EPISODES["cmaes_pmtg_ind"])
    assert _verdicts(same, episodes)["c"] == "disagrees"


def test_within_noise_is_a_tie_not_a_win():
    a, b = RNG.standard_normal(400), RNG.standard_normal(400) + 0.01
    d, lo, hi = claims.median_difference_interval(a, b)
    assert lo < 0 < hi
    d, lo, hi = claims.median_difference_interval(a + 1.0, b)
    assert lo > 0


def test_missing_algorithms_are_untestable_and_nans_are_dropped():
    only = {"eetg": PAPERLIKE["eetg"].copy()}
    only["eetg"][0, 0] = np.nan
    v = _verdicts(only, {"eetg": 1})
    assert v == {"a": "untestable", "b": "untestable", "c": "untestable", "d": "agrees"}
    small = {"eetg": round(EPISODES["eetg"] * 0.01)}  # Table I x 0.01
    md = claims.to_markdown(claims.decide(only, small), small, {"eetg": 2}, "cpu")
    assert "Table I x 0.01" in md and "untestable" in md


def test_table_writes_the_claims_with_budget_seeds_and_card(tmp_path):
    import json

    from eetg_jax import report

    results = {
        n: {
            "returns": r,
            "episodes": {"total": EPISODES.get(n, 1) // 100},
            "seeds": 2,
            "devices": ["NVIDIA H100 80GB HBM3"],
        }
        for n, r in PAPERLIKE.items()
    }
    md = report.write_claims(results, tmp_path)
    assert "Table I x 0.01" in md and "NVIDIA H100 80GB HBM3" in md and "eetg 2" in md
    saved = json.loads((tmp_path / "claims.json").read_text())
    assert [c["verdict"] for c in saved["claims"]] == ["agrees"] * 4
    assert saved["budget_scale"] == 0.01


def test_table_refuses_runs_of_different_episode_lengths(tmp_path):
    """A return grows with the episode: driver.collect (behind `table`) refuses to put a
    5 s run and a 2 s run in one Table I, naming both, instead of ranking them by length."""
    import json

    from eetg_jax import driver
    from eetg_jax.config import to_dict

    for name, seconds in (("eetg", 5.0), ("pmtg_enc", 2.0)):
        run = tmp_path / f"{name}-small-s0"
        run.mkdir()
        cfg = driver.resolve_config(name, "small", 0, None, (f"env.episode_seconds={seconds}",))
        (run / "config.json").write_text(json.dumps({"algorithm": name, **to_dict(cfg)}))
        episodes = {"tg_optimisation": 0, "policy_optimisation": 0, "total": 0}
        (run / "summary.json").write_text(json.dumps({"algorithm": name, "episodes": episodes}))
        np.savez(run / "evaluation.npz", returns=np.ones((80, 2)))
    with pytest.raises(ValueError, match=r"eetg-small-s0: 5.0 s.*pmtg_enc-small-s0: 2.0 s"):
        driver.collect(tmp_path)
    # the same length: collected
    (tmp_path / "eetg-small-s0" / "summary.json").unlink()  # no longer a finished run
    assert set(driver.collect(tmp_path)) == {"pmtg_enc"}
