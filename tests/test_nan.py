"""A simulation that produced NaN returns NaN, and each consumer says what it does with it
(docs/choices.md, "Reward (Eq. 2) and episodes"): the grid never takes it, ARS gives its
direction no weight, CMA-ES ranks it worst, the evaluation counts it as a failure scored its
type's lowest return, the history row counts it; an old config.json naming the retired
env.nan_return still loads."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax import claims, config, report, tg
from eetg_jax import rollout as R
from eetg_jax.algorithms import planning, pmtg, tg_stages
from eetg_jax.config import EnvConfig
from eetg_jax.envs.a1 import terrain
from eetg_jax.envs.a1.env import A1Env
from eetg_jax.es import ars, cma_es
from eetg_jax.evaluation import (
    Deployment,
    nan_counts,
    per_type_medians,
    scored_returns,
)

TROT = tg.parse_tg("swing=0.08,turn=0,lift=0.05,y=0,gait=trot")


@pytest.fixture(scope="module")
def c_env():
    """The MuJoCo C backend with short episodes: no MJX compile, so these stay cheap."""
    return A1Env(EnvConfig(episode_seconds=0.25, backend="c", c_threads=1))


def test_rollout_returns_nan_for_a_nan_simulation(c_env):
    genotypes = np.tile(TROT, (4, 1))
    genotypes[2, 0] = np.nan
    cells = jnp.full(4, 10, jnp.int32)
    tasks, keys = R.cell_batch(cells, jax.random.key(0), noise=False)
    res = R.make_rollout(c_env)(jnp.asarray(genotypes), tasks, keys, cells)
    assert list(np.asarray(res.nan)) == [False, False, True, False]
    ret = np.asarray(res.ret)
    assert np.isnan(ret[2]) and np.isfinite(ret[[0, 1, 3]]).all()
    assert float(res.distance_x[2]) == 0.0 and not bool(res.fell[2])


def test_deployment_counts_a_nan_episode_as_a_failure(c_env):
    genotypes = np.tile(TROT, (terrain.NUM_CELLS, 1))
    genotypes[3, 0] = np.nan  # cell 3 (slope) diverges in every replication
    out = Deployment(c_env, replications=2, batch_size=160).evaluate(
        jax.random.key(0), genotypes, extras=True
    )
    assert np.isnan(out["returns"][3]).all() and np.isfinite(np.delete(out["returns"], 3, 0)).all()
    np.testing.assert_array_equal(out["nan"][3], 1.0)
    np.testing.assert_array_equal(out["fell"][3], 1.0)  # a failure, like a fall
    assert out["nan"].sum() == 2 and out["distance_x"][3].tolist() == [0.0, 0.0]
    assert nan_counts(out["returns"]) == {"slope": 2, "stairs": 0, "uneven": 0, "beam": 0}


def test_medians_claims_and_table_score_nan_as_a_failure(tmp_path):
    rng = np.random.default_rng(0)
    returns = rng.uniform(-2.0, 2.0, (terrain.NUM_CELLS, 3))  # a fall can score below 0
    returns[:20, :2] = np.nan  # 40 of the 60 slope episodes failed
    lowest = float(np.nanmin(returns[:20]))  # a failure ranks with the worst real episode
    med = per_type_medians(returns)
    assert med["slope"] == lowest and np.isfinite(list(med.values())).all()
    np.testing.assert_array_equal(scored_returns(returns)[:20, :2], lowest)
    v = claims.type_values(returns[None], 0)
    assert v.size == 60 and np.count_nonzero(v == lowest) == 40 + 1
    results = {
        "eetg": {
            "returns": returns,
            "episodes": {"tg_optimisation": 1, "policy_optimisation": 2, "total": 3},
        }
    }
    report.write_table(results, tmp_path)
    md = (tmp_path / "table1.md").read_text()
    assert "NaN episodes" in md and "EETG 40" in md
    assert "nan" not in (tmp_path / "table1.csv").read_text().lower()


def test_ars_gives_a_nan_direction_no_weight():
    config_all = ars.ARSConfig(num_directions=3, top_directions=3, step_size=0.1)
    deltas = jax.random.normal(jax.random.key(0), (3, 4))
    returns = jnp.array([1.0, jnp.nan, 2.0, 0.5, 3.0, 1.5])  # direction 1's r+ is NaN
    theta, m = ars.ars_update(jnp.zeros(4), deltas, returns, config_all)
    keep = np.array([0, 2])  # even with every direction in the top b, 1 has no weight
    r = np.asarray(returns)
    sigma = np.std(np.concatenate([r[:3][keep], r[3:][keep]]))
    expected = 0.1 / (2 * sigma) * ((r[:3] - r[3:])[keep] @ np.asarray(deltas)[keep])
    np.testing.assert_allclose(theta, expected, rtol=1e-5)
    assert int(m["ars/num_selected"]) == 2 and np.isfinite(np.asarray(theta)).all()
    state = ars.ars_init(jax.random.key(0), 2, 4, config_all)
    obs = jnp.ones((1, 6, 2)).at[0, 1].set(jnp.nan)
    state, m = ars.ars_tell(state, deltas, returns, obs, jnp.ones((1, 6), bool), config_all)
    assert int(m["nan_episodes"]) == 1 and np.isfinite(np.asarray(state.normalizer.mean)).all()


def test_cma_es_ranks_nan_worst():
    es, params = cma_es.make_cma(cma_es.CMAConfig(population_size=4), 2)
    state = cma_es.cma_init(jax.random.key(0), es, params, 2)
    fixed = jnp.array([1.0, 0.0, 3.0, 2.0])

    def run(worst):
        def returns_fn(key, genotypes):
            return fixed.at[1].set(worst), {"nan_episodes": jnp.isnan(worst).sum()}

        return cma_es.cma_step(jax.random.key(1), state, es, params, returns_fn, lambda u: u)

    (with_nan, m), (with_low, _) = run(jnp.nan), run(-1e30)
    for a, b in zip(jax.tree.leaves(with_nan), jax.tree.leaves(with_low), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # NaN = the lowest return
    assert float(m["cma/max_return"]) == 3.0 and float(m["cma/mean_return"]) == 2.0
    assert int(m["nan_episodes"]) == 1


def test_history_rows_count_a_chunks_nan_episodes():
    def step(key, s):
        return s + 1, {"ars/mean_return": s * 1.0, "evaluations": 4, "nan_episodes": s % 2}

    _, last = planning.scan_last(step, jax.random.key(0), jnp.int32(0), 5)
    assert int(last["nan_episodes"]) == 2 and int(last["evaluations"]) == 20
    m = {  # two MAP-Elites steps' metrics, stacked
        "evaluations": jnp.array([8, 8]),
        "qd/failed_evaluations": jnp.array([3, 1]),
        "qd/type_mean": jnp.zeros((2, 4)),
    }
    row = tg_stages.me_row(m)
    assert int(row["nan_episodes"]) == 4 and int(row["qd/failed_evaluations"]) == 1


def test_a_retired_config_key_loads_but_cannot_be_set():
    saved = config.to_dict(pmtg.PMTGConfig())
    saved["env"]["nan_return"] = -1000.0  # what every config.json before the change holds
    assert config.from_dict(pmtg.PMTGConfig, saved) == pmtg.PMTGConfig()
    with pytest.raises(KeyError, match="unknown config key 'env.nan_return'"):
        config.apply_overrides(pmtg.PMTGConfig(), ["env.nan_return=-5"])
    with pytest.raises(KeyError, match="unknown config key 'nan_returns'"):
        config.from_dict(EnvConfig, {**dataclasses.asdict(EnvConfig()), "nan_returns": 1.0})
