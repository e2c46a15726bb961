"""Baselines of Table I on tiny budgets (0.5 s episodes): exact episode accounting,
the Enc. one-hot, reproducible deployment, and the CMA-ES adapter (no physics)."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax import driver, report, tg
from eetg_jax import rollout as R
from eetg_jax.algorithms import base, pmtg, registry, tg_stages
from eetg_jax.envs.a1 import terrain
from eetg_jax.es import ars, cma_es
from eetg_jax.evaluation import Deployment
from eetg_jax.run_io import read_history

TINY_ARS = ars.ARSConfig(num_directions=2, top_directions=1)
# (tg_episodes, policy_episodes) that the tiny configurations below divide exactly.
TINY_BUDGETS = {
    "pmtg_enc": (0, 8),  # 2 ARS iterations x 4 rollouts
    "pmtg_ind": (0, 320),  # 1 iteration x 80 cells x 4 rollouts
    "cmaes_pmtg_enc": (16, 8),  # 2 generations x 4 candidates x 2 cells
    "cmaes_pmtg_ind": (240, 320),  # 1 generation x 80 cells x 3 candidates
    "eetg_itr": (24, 8),  # 8 random + 2 iterations x 1 step x 8; 2 x 1 ARS iteration
    "eetg_itr_policy": (24, 8),
}


def tiny_config(name: str):
    cfg = driver.resolve_config(name, "small", overrides=("env.episode_seconds=0.5",))
    tg_eps, pol_eps = TINY_BUDGETS[name]
    cfg = dataclasses.replace(
        cfg, tg_episodes=tg_eps, policy_episodes=pol_eps, ars=TINY_ARS, ars_chunk=2
    )
    if name.startswith("cmaes"):
        cfg = dataclasses.replace(
            cfg,
            cma=cma_es.CMAConfig(population_size=4 if "enc" in name else 3, cells_per_candidate=2),
            cma_chunk=2,
        )
    if name.startswith("eetg_itr"):
        cfg = dataclasses.replace(
            cfg, me=dataclasses.replace(cfg.me, batch_size=8), me_chunk=1, ars_chunk=1
        )
    return cfg


@pytest.mark.slow
@pytest.mark.parametrize("name", list(TINY_BUDGETS))
def test_baseline_spends_exactly_its_budget(name, tmp_path):
    cfg = tiny_config(name)
    summary = driver.run_algorithm(name, cfg, str(tmp_path / name), progress=False, evaluate=False)
    ep = summary["episodes"]
    assert (ep["tg_optimisation"], ep["policy_optimisation"]) == TINY_BUDGETS[name]
    assert ep["total"] == sum(TINY_BUDGETS[name])
    assert ep["planned"] == {
        "tg_optimisation": ep["tg_optimisation"],
        "policy_optimisation": ep["policy_optimisation"],
    }
    on_disk = json.loads((tmp_path / name / "summary.json").read_text())
    assert on_disk["episodes"]["total"] == ep["total"]
    assert np.isfinite(summary["final"]["ars/mean_return"])
    # Every chunk's controller on the fixed set, and in ARS the TGs alone beside it.
    rows = read_history(tmp_path / name)
    assert all(np.isfinite(r["fixed_eval/mean_return"]) for r in rows)
    ars_rows = [r for r in rows if r["phase"].startswith("ars")]
    assert ars_rows and all(np.isfinite(r["fixed_eval/tg_mean_return"]) for r in ars_rows)


def test_registry_names_are_table1():
    assert set(registry.ALGORITHMS) == set(base.PAPER_BUDGETS)
    for name in registry.ALGORITHMS:
        cfg = driver.resolve_config(name, "paper", budget_scale=1.0)
        assert (cfg.tg_episodes, cfg.policy_episodes) == base.PAPER_BUDGETS[name]


@pytest.fixture(scope="module")
def enc_pieces():
    return pmtg.build(tiny_config("pmtg_enc"))


@pytest.mark.slow
def test_enc_one_hot_is_the_cell(enc_pieces):
    env = enc_pieces.env
    cells = jnp.arange(terrain.NUM_CELLS, dtype=jnp.int32)
    tasks, keys = R.cell_batch(cells, jax.random.key(0), noise=False)
    genotypes = jnp.broadcast_to(jnp.asarray(tg.parse_tg(pmtg.FIXED_TG)), (terrain.NUM_CELLS, 5))
    obs = np.asarray(jax.jit(jax.vmap(env.reset))(genotypes, tasks, keys, cells).obs)
    one_hot = obs[:, -(terrain.NUM_TYPES + terrain.NUM_VARIANTS) :]
    expected = np.zeros_like(one_hot)
    c = np.arange(terrain.NUM_CELLS)
    expected[c, c // terrain.NUM_VARIANTS] = 1.0
    expected[c, terrain.NUM_TYPES + c % terrain.NUM_VARIANTS] = 1.0
    np.testing.assert_array_equal(one_hot, expected)


@pytest.mark.slow
def test_deployment_of_a_fixed_policy_is_seeded(enc_pieces):
    env, net = enc_pieces.env, enc_pieces.policy.net
    state = ars.ars_init(
        jax.random.key(0),
        env.observation_size,
        net.num_params,
        TINY_ARS,
        init_params=net.init(jax.random.key(3)) + 0.01,
    )
    params = (state.policy_params, state.normalizer)
    genotypes = np.broadcast_to(tg.parse_tg(pmtg.FIXED_TG), (terrain.NUM_CELLS, 5))
    dep = Deployment(env, net, replications=1, batch_size=80)
    a = dep.evaluate(jax.random.key(1), genotypes, params)
    b = dep.evaluate(jax.random.key(1), genotypes, params)
    c = dep.evaluate(jax.random.key(2), genotypes, params)
    assert a.shape == (terrain.NUM_CELLS, 1)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_cma_adapter_maximises_a_quadratic_peak():
    """Synthetic returns -||g - g*||^2 (normalised); the adapter negates them once."""
    target = jnp.asarray(tg.parse_tg("swing=0.05,turn=0.03,lift=0.12,y=0.02,gait=1"))
    target = target.at[4].set(1.5)
    span = jnp.asarray(tg.TG_HIGH - tg.TG_LOW)

    def returns_fn(key, genotypes):
        return -jnp.sum(((genotypes - target) / span) ** 2, axis=-1), {}

    es, params = cma_es.make_cma(
        cma_es.CMAConfig(population_size=8, std_init=0.3), tg.GENOTYPE_SIZE
    )

    @jax.jit
    def run(key):
        state = cma_es.cma_init(key, es, params, tg.GENOTYPE_SIZE)

        def body(s, k):
            return cma_es.cma_step(k, s, es, params, returns_fn, tg_stages.decode_unit)

        state, m = jax.lax.scan(body, state, jax.random.split(key, 150))
        return tg_stages.CMAStage.genotype(state), m["cma/max_return"]

    genotype, best = run(jax.random.key(0))
    np.testing.assert_allclose(np.asarray((genotype - target) / span), 0.0, atol=0.02)
    assert best[-1] > best[0]
    assert float(cma_es.negated_fitness(jnp.asarray(2.0))) == -2.0
    assert float(cma_es.negated_fitness(jnp.asarray(jnp.nan))) == np.inf


def test_table_and_figures_from_returns(tmp_path):
    rng = np.random.default_rng(0)
    results = {
        n: {
            "returns": rng.normal(size=(terrain.NUM_CELLS, 2)),
            "distance_x": rng.uniform(0, 1, size=(terrain.NUM_CELLS, 2)),
            "fell": rng.integers(0, 2, size=(terrain.NUM_CELLS, 2)).astype(float),
            "episodes": {"tg_optimisation": 1, "policy_optimisation": 2, "total": 3},
        }
        for n in registry.ALGORITHMS
    }
    report.write_table(results, tmp_path)
    report.box_plot(results, registry.MAIN, tmp_path / "fig3.png", "Fig. 3")
    report.box_plot(results, registry.ABLATION, tmp_path / "fig4.png", "Fig. 4")
    rows = (tmp_path / "table1.csv").read_text().splitlines()
    assert len(rows) == 1 + len(registry.ALGORITHMS)
    assert rows[1].startswith("EETG,1,2,3,")
    assert (tmp_path / "fig3.png").stat().st_size > 0 and (tmp_path / "fig4.png").stat().st_size > 0
    report.walk_figure(results, tmp_path / "fig_walk.png")
    assert (tmp_path / "fig_walk.png").stat().st_size > 10_000
