"""Training curves on a fixed evaluation set (docs/runs.md, "Training curves: the fixed
evaluation set"): the same episodes at every chunk, a zero residual equal to its TGs alone,
the columns in a run's history, resume exact with them, old runs still plotted."""

import dataclasses
import json
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax import qd, tg
from eetg_jax.algorithms import base, cmaes_pmtg, eetg, fixed_eval, pmtg
from eetg_jax.algorithms.fixed_eval import EPISODES, MEAN, TG_MEAN, FixedEval, FixedEvalRun
from eetg_jax.algorithms.policy_stages import ars_start
from eetg_jax.config import EnvConfig
from eetg_jax.driver import run_algorithm
from eetg_jax.envs.a1 import terrain
from eetg_jax.run_io import POLICY_OPTIMISATION, TG_OPTIMISATION, Phase, read_history

# A tiny EETG run (0.25 s episodes): 2 MAP-Elites chunks, 3 ARS chunks.
CFG = eetg.EETGConfig(
    env=EnvConfig(episode_seconds=0.25),
    me=qd.MEConfig(batch_size=8, qd_offset=-100.0),
    ars=base.ars_config(2),
    tg_episodes=8 + 4 * 8,
    policy_episodes=4 * 3,
    me_chunk=2,
    ars_chunk=1,
    eval_replications=1,
    eval_batch=80,
    seed=1,
)
TYPES = terrain.ENV_TYPES
STEP = tg.parse_tg("swing=0.08,turn=0,lift=0.05,y=0,gait=trot")
COLUMNS = ["mean_return", *(f"mean_return_{t}" for t in TYPES), "fall_fraction", "nan_episodes"]


@pytest.fixture(scope="module")
def pieces():
    return eetg.build(CFG)


@pytest.fixture(scope="module")
def tiny(pieces, tmp_path_factory):
    d = tmp_path_factory.mktemp("fixed") / "run"
    out = run_algorithm("eetg", CFG, str(d), progress=False, pieces=pieces, evaluate=False)
    return d, out


def _rows(d):
    return read_history(d)


@pytest.mark.slow  # the tiny run: a minute or more with a cold compile cache
def test_the_columns_are_in_a_tiny_eetg_runs_history(tiny, pieces):
    d, out = tiny
    rows = _rows(d)
    assert [r["phase"] for r in rows] == ["map_elites"] * 2 + ["ars"] * 3
    for r in rows:
        for c in COLUMNS:
            assert np.isfinite(float(r["fixed_eval/" + c])), (r["phase"], c)
        assert r[EPISODES] == 80  # one replication of the 80 cells
    for r in rows[2:]:  # ARS: the mean policy, and its TGs alone on the same set
        for c in COLUMNS:
            assert np.isfinite(float(r["fixed_eval/tg_" + c]))
        assert r["fixed_eval/gain_over_tg"] == pytest.approx(r[MEAN] - r[TG_MEAN], abs=1e-12)
    for r in rows[:2]:
        assert r.get(TG_MEAN, "") == ""
    # Not training episodes: the budget's accounting is untouched.
    summary = json.loads((d / "summary.json").read_text())
    assert summary["episodes"]["total"] == CFG.tg_episodes + CFG.policy_episodes
    assert summary["fixed_eval"]["episodes_per_chunk"] == 80
    assert summary["fixed_eval"]["chunks"] == 5
    # Compiled once per run (shape-stable), not once per chunk.
    assert pieces.fixed_eval.compiled() == {"open_loop": 1, "policy": 1}
    assert (d / "ars_return.png").exists() and (d / "tg_return.png").exists()


@pytest.mark.slow  # the tiny run: a minute or more with a cold compile cache
def test_resumed_run_equals_uninterrupted_with_the_fixed_columns(tiny, pieces, tmp_path):
    """Killed after the last MAP-Elites chunk: the resumed process draws the fixed set
    again and computes the TGs-alone line afresh; every column, fixed_eval/ included,
    equals the uninterrupted run's."""
    d = tmp_path / "killed"
    run_algorithm("eetg", CFG, str(d), progress=False, pieces=pieces, evaluate=False, stop_after=2)
    resumed = run_algorithm(
        "eetg", CFG, str(d), resume=True, progress=False, pieces=pieces, evaluate=False
    )
    a, b = _rows(tiny[0]), _rows(d)
    drop = {"wall_seconds"}
    assert [{k: v for k, v in r.items() if k not in drop} for r in a] == [
        {k: v for k, v in r.items() if k not in drop} for r in b
    ]
    assert any(k.startswith("fixed_eval/tg_") for k in b[-1])
    # The TGs alone in the ARS phase are the elites of the last MAP-Elites chunk on the
    # same episodes: the set is one across phases and processes.
    assert {r[TG_MEAN] for r in b[2:]} == {b[1][MEAN]}
    leaves = jax.tree.leaves(tiny[1]["state"]), jax.tree.leaves(resumed["state"])
    for x, y in zip(*leaves, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow  # the tiny run: a minute or more with a cold compile cache
def test_every_second_chunk_logs_the_set_and_trains_the_same(tiny, pieces, tmp_path):
    """fixed_eval_every=2 (the small preset's): the fixed set after the last chunk of each
    phase and every second one before it, the other rows without the columns, and the
    run itself (its history's other columns, its final state) unchanged."""
    cfg = dataclasses.replace(CFG, fixed_eval_every=2)
    d = tmp_path / "every2"
    out = run_algorithm("eetg", cfg, str(d), progress=False, pieces=pieces, evaluate=False)
    a, b = _rows(tiny[0]), _rows(d)
    logged = [(r["phase"], r["chunk"]) for r in b if r.get(MEAN, "") != ""]
    assert logged == [("map_elites", 1), ("ars", 0), ("ars", 2)]  # 2 ME chunks, 3 ARS
    for x, y in zip(a, b, strict=True):
        for k, v in y.items():
            if k != "wall_seconds" and (v != "" or not k.startswith("fixed_eval/")):
                assert x[k] == v, (y["phase"], y["chunk"], k)
    for x, y in zip(*(jax.tree.leaves(o["state"]) for o in (tiny[1], out)), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    cost = fixed_eval.cost(b)
    assert cost is not None and (cost["chunks"], cost["of_chunks"]) == (3, 5)
    assert "after 3 of the 5 chunks" in fixed_eval.cost_note(cost)


def test_the_evaluation_is_the_same_at_any_batch_size(pieces):
    """The small preset evaluates in batches of 80 (sharing the fixed set's compiled
    rollouts): in MuJoCo C the returns are the same bits as in one batch of 160."""
    from eetg_jax.evaluation import Deployment

    genotypes = jnp.asarray(np.tile(STEP, (terrain.NUM_CELLS, 1)))
    zero = ars_start(jax.random.key(5), pieces.env, pieces.policy.net, CFG.ars)
    params = (zero.policy_params + 0.01, zero.normalizer)
    out = []
    for batch in (80, 160):
        dep = Deployment(pieces.env, pieces.policy.net, replications=2, batch_size=batch)
        episodes = dep.draw(jax.random.key(3))
        out.append([dep.evaluate_on(episodes, genotypes, p, extras=True) for p in (None, params)])
    for x, y in zip(*out, strict=True):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)
    assert np.ptp(out[0][1]["returns"]) > 0  # episodes that differ, so the check can fail


def test_a_run_resumes_at_another_eval_batch_not_another_fixed_set(tmp_path):
    """How the evaluation is batched may change on resume (the runs made at 160 resume in
    the preset's 80); how often the fixed set is logged may not (the history's meaning)."""
    from eetg_jax import config as cfgmod
    from eetg_jax import driver

    saved = {"algorithm": "eetg", **cfgmod.to_dict(dataclasses.replace(CFG, eval_batch=160))}
    del saved["fixed_eval_every"]  # a run saved before the key existed: every chunk
    (tmp_path / "config.json").write_text(json.dumps(saved))
    now = json.loads(json.dumps(cfgmod.to_dict(CFG)))
    driver.check_same_config(tmp_path, "eetg", now)
    every2 = json.loads(json.dumps(cfgmod.to_dict(dataclasses.replace(CFG, fixed_eval_every=2))))
    with pytest.raises(ValueError, match="differs from .* in: fixed_eval_every"):
        driver.check_same_config(tmp_path, "eetg", every2)


@pytest.mark.slow  # the tiny run: a minute or more with a cold compile cache
def test_the_set_is_the_same_at_every_chunk(tiny, pieces):
    """A chunk that leaves the state unchanged logs the same fixed evaluation every time
    (a perturbed policy: rolled out every chunk, nothing cached); another seed's set
    gives other numbers, so a set drawn per chunk would show."""
    state = tiny[1]["state"]
    policy = state.ars.replace(policy_params=state.ars.policy_params + 0.01)
    phase = Phase("still", POLICY_OPTIMISATION, 3, lambda k, s: s, lambda k, s: (s, {}), 0)

    def rows_of(seed):
        wrapped = FixedEvalRun(pieces.fixed_eval, seed).wrap(
            phase, lambda s: (fixed_eval.grid_elites(s), policy)
        )
        return [wrapped.after_chunk(c, state) for c in range(3)]

    rows = rows_of(CFG.seed)
    assert rows[0] == rows[1] == rows[2]
    assert rows[0][MEAN] != rows[0][TG_MEAN]  # the perturbation changed the returns
    assert rows_of(CFG.seed + 1)[0][MEAN] != rows[0][MEAN]
    a, b = pieces.fixed_eval.draw(CFG.seed), pieces.fixed_eval.draw(CFG.seed)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(_plain(x), _plain(y))
    cells = np.asarray(a[0])
    np.testing.assert_array_equal(cells, np.arange(terrain.NUM_CELLS))  # one replication


def _plain(x):
    is_key = jnp.issubdtype(x.dtype, jax.dtypes.prng_key)
    return np.asarray(jax.random.key_data(x) if is_key else x)


def _assert_zero_residual_is_the_tgs_alone(row):
    for c in COLUMNS:
        assert row["fixed_eval/" + c] == row["fixed_eval/tg_" + c], c  # exactly
    assert row["fixed_eval/gain_over_tg"] == 0.0


@pytest.mark.slow  # the tiny run: a minute or more with a cold compile cache
def test_a_zero_residual_is_exactly_its_tgs_alone(tiny, pieces):
    state = tiny[1]["state"]
    genotypes = fixed_eval.grid_elites(state)
    zero = ars_start(jax.random.key(5), pieces.env, pieces.policy.net, CFG.ars)
    out = pieces.policy.net.apply(zero.policy_params, jnp.ones(pieces.env.observation_size))
    assert not np.any(np.asarray(out))  # the network's initial output: a zero residual
    run = FixedEvalRun(pieces.fixed_eval, CFG.seed)
    _assert_zero_residual_is_the_tgs_alone(run.row(genotypes, zero, baseline=True))
    trained = run.row(genotypes, state.ars, baseline=True)  # the check can fail
    assert trained["fixed_eval/gain_over_tg"] != 0.0
    # One policy per cell (the Ind. baselines' packed network) as well.
    per_cell = FixedEval.build(pieces.env, pieces.policy.net, 1, 80, independent=True)
    states = ars_start(jax.random.key(6), pieces.env, pieces.policy.net, CFG.ars, independent=True)
    row = FixedEvalRun(per_cell, CFG.seed).row(genotypes, states, baseline=True)
    _assert_zero_residual_is_the_tgs_alone(row)
    assert row[TG_MEAN] == trained[TG_MEAN]  # the same set, built twice


def test_a_nan_episode_is_a_counted_failure():
    returns = np.arange(160, dtype=float).reshape(80, 2) / 10
    fell = np.zeros((80, 2))
    returns[3, 1], fell[3, 1] = np.nan, 1.0  # a slope cell, as Deployment flags it
    row = fixed_eval.summarise({"returns": returns, "fell": fell})
    assert row["fixed_eval/nan_episodes"] == 1
    scored = returns.copy()
    scored[3, 1] = np.nanmin(returns[:20])  # the slope's lowest finite return
    assert row[MEAN] == pytest.approx(scored.mean())
    assert row["fixed_eval/mean_return_slope"] == pytest.approx(scored[:20].mean())
    assert row["fixed_eval/fall_fraction"] == pytest.approx(1 / 160)


def test_a_nan_simulation_in_the_fixed_set_is_logged_as_one():
    """Cell 3's TG diverges: the row counts one NaN episode (and a fall), the means stay
    numbers (the failure scored its type's lowest return), under the policy too."""
    from eetg_jax.envs.a1.env import A1Env

    env = A1Env(EnvConfig(episode_seconds=0.25, backend="c", c_threads=1))
    net = base.PolicySpec().network(env)
    genotypes = np.tile(STEP, (80, 1))
    genotypes[3, 0] = np.nan
    run = FixedEvalRun(FixedEval.build(env, net, 1, 80), seed=0)
    zero = ars_start(jax.random.key(0), env, net, CFG.ars)
    row = run.row(genotypes, zero, baseline=True)
    for p in ("fixed_eval/", "fixed_eval/tg_"):
        assert row[p + "nan_episodes"] == 1
        assert row[p + "fall_fraction"] >= 1 / 80
        assert all(np.isfinite(row[p + c]) for c in COLUMNS)


@pytest.mark.parametrize("cls", [eetg.EETGConfig, pmtg.PMTGConfig, cmaes_pmtg.CMAESPMTGConfig])
@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_a_bad_fixed_eval_replications_is_a_clear_error(cls, bad):
    with pytest.raises(ValueError, match=r"config key fixed_eval_replications=.* out of range; "):
        cls(fixed_eval_replications=bad)


def test_zero_turns_the_fixed_evaluation_off():
    cfg = dataclasses.replace(CFG, fixed_eval_replications=0)
    p = eetg.build(cfg)
    assert p.fixed_eval is None
    plain = [(p.map_elites.phase("map_elites", 1, lambda s: None), None)]
    assert fixed_eval.wrap_phases(None, 0, plain)[0] is plain[0][0]
    small = eetg.presets()["small"]
    assert (small.fixed_eval_replications, small.fixed_eval_every) == (1, 2)
    assert small.eval_batch == terrain.NUM_CELLS * small.fixed_eval_replications


RESULTS = Path(__file__).resolve().parents[1] / "results"


@pytest.mark.parametrize("run", ["eetg-cpu5s", "gpu_eetg"])
def test_runs_written_before_the_fixed_set_still_load_and_plot(run, tmp_path):
    from eetg_jax import html_report, report

    src = RESULTS / run
    assert (src / "history.csv").exists(), f"{src} is committed with its history"
    shutil.copy(src / "history.csv", tmp_path / "history.csv")
    rows = read_history(tmp_path)
    assert rows and not any(k.startswith("fixed_eval/") for r in rows for k in r)
    names = list(dict.fromkeys(r["phase"] for r in rows))
    phases = [
        Phase(n, POLICY_OPTIMISATION if n.startswith("ars") else TG_OPTIMISATION, 1, None, None, 0)
        for n in names
    ]
    report.write_run_plots(tmp_path, rows, None, phases)
    assert (tmp_path / "ars_return.png").exists() and not (tmp_path / "tg_return.png").exists()
    assert [p for p, _ in html_report.curves_svg(rows)] == names
    assert "Population statistics only" in html_report._curves_note(rows)
    assert fixed_eval.cost(rows) is None


def test_the_committed_small_run_has_the_fixed_set_curve():
    """`make eetg`'s committed run logs the fixed evaluation set (80 episodes) after every
    second chunk of both phases, counted back from each phase's last (the small preset's
    fixed_eval_every=2), and its report says what it cost."""
    rows = read_history(RESULTS / "eetg-small-s0")
    fixed = [r for r in rows if r.get("fixed_eval/mean_return") not in (None, "")]
    assert {r["phase"] for r in fixed} == {r["phase"] for r in rows}
    for phase in {r["phase"] for r in rows}:
        chunks = [int(r["chunk"]) for r in rows if r["phase"] == phase]
        logged = [int(r["chunk"]) for r in fixed if r["phase"] == phase]
        assert logged == [c for c in chunks if (max(chunks) - c) % 2 == 0], (phase, logged)
    assert all(r["fixed_eval/episodes"] == 80 for r in fixed)
    assert fixed_eval.cost(rows) is not None
