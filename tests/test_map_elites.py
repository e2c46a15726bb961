"""Synthetic tests (no physics) of the multi-task MAP-Elites of eetg_jax.qd: on EETG's
grid (4 x 20 cells, TG genotypes) with made-up fitnesses, and on a small grid of another
shape (qd/ takes the grid as an input)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax import tg
from eetg_jax.algorithms.tg_stages import TG_GRID as GRID
from eetg_jax.envs.a1 import terrain
from eetg_jax.qd import (
    MEConfig,
    TaskGrid,
    add,
    init_repertoire,
    iso_line_dd,
    me_init,
    me_scan,
    me_step,
    qd_metrics,
    select_parents,
    select_targets,
    step_keys,
)

LOW, HIGH = jnp.asarray(tg.TG_LOW), jnp.asarray(tg.TG_HIGH)
TARGETS = jax.random.uniform(jax.random.key(123), (terrain.NUM_CELLS, 4))


def quadratic_scoring(key, genotypes, cells):
    """Fitness -||normalised genotype[:4] - target(cell)||^2, in [-4, 0]."""
    del key
    z = (genotypes - LOW) / (HIGH - LOW)
    fitness = -jnp.sum((z[:, :4] - TARGETS[cells]) ** 2, axis=-1)
    return fitness, {"cell": cells.astype(jnp.float32)}


def nan_scoring(key, genotypes, cells):
    """quadratic_scoring, but NaN for genotypes with normalised swing > 0.5."""
    fitness, extras = quadratic_scoring(key, genotypes, cells)
    z_swing = (genotypes[:, 0] - LOW[0]) / (HIGH[0] - LOW[0])
    return jnp.where(z_swing > 0.5, jnp.nan, fitness), extras


def all_nan_scoring(key, genotypes, cells):
    return jnp.full(cells.shape, jnp.nan), {}


CONFIG = MEConfig(batch_size=64, qd_offset=-10.0)
SCAN_STEPS = 40


def run_scan(scoring_fn, num_steps=SCAN_STEPS, seed=0):
    state, init_metrics = me_init(jax.random.key(seed), scoring_fn, CONFIG, GRID)
    scan = jax.jit(
        functools.partial(
            me_scan, scoring_fn=scoring_fn, config=CONFIG, grid=GRID, num_steps=num_steps
        )
    )
    state, metrics = scan(jax.random.key(seed + 1), state)
    return init_metrics, state, jax.tree.map(np.asarray, metrics)


# Repertoire


def test_add_elitism_collisions_and_force():
    rep = init_repertoire(80, 5)
    g = jnp.arange(4 * 5, dtype=jnp.float32).reshape(4, 5)
    rep = add(rep, g[:1], jnp.array([3]), jnp.array([1.0]))
    assert bool(rep.filled[3]) and float(rep.fitnesses[3]) == 1.0
    # Worse and equal do not replace; better does.
    rep2 = add(rep, g[1:3], jnp.array([3, 3]), jnp.array([0.5, 1.0]))
    np.testing.assert_array_equal(rep2.genotypes[3], g[0])
    rep3 = add(rep, g[1:2], jnp.array([3]), jnp.array([2.0]))
    np.testing.assert_array_equal(rep3.genotypes[3], g[1])
    # A batch collision keeps the max, with its own genotype.
    rep4 = add(init_repertoire(80, 5), g, jnp.array([7, 7, 7, 2]), jnp.array([0.1, 5.0, 3.0, -1.0]))
    np.testing.assert_array_equal(rep4.genotypes[7], g[1])
    assert float(rep4.fitnesses[7]) == 5.0 and float(rep4.fitnesses[2]) == -1.0
    assert int(rep4.filled.sum()) == 2
    # force inserts a worse solution.
    rep5 = add(rep, g[2:3], jnp.array([3]), jnp.array([-3.0]), force=True)
    np.testing.assert_array_equal(rep5.genotypes[3], g[2])
    assert float(rep5.fitnesses[3]) == -3.0


@pytest.mark.parametrize("force", [False, True])
def test_add_never_inserts_nan_or_minus_inf(force):
    g = jnp.ones((3, 5))
    rep = add(
        init_repertoire(80, 5),
        g,
        jnp.array([0, 1, 1]),
        jnp.array([jnp.nan, -jnp.inf, jnp.nan]),
        force=force,
    )
    assert not bool(rep.filled.any())
    rep = add(
        init_repertoire(80, 5),
        g,
        jnp.array([4, 4, 4]),
        jnp.array([jnp.nan, 2.0, jnp.nan]),
        force=force,
    )
    assert bool(rep.filled[4]) and float(rep.fitnesses[4]) == 2.0


def test_qd_metrics_by_hand():
    rep = add(
        init_repertoire(80, 5),
        jnp.zeros((3, 5)),
        jnp.array([0, 1, 45]),
        jnp.array([1.0, 3.0, -2.0]),
    )
    m = qd_metrics(rep, qd_offset=-10.0, num_types=terrain.NUM_TYPES)
    assert float(m["qd/coverage"]) == pytest.approx(3 / terrain.NUM_CELLS)
    assert float(m["qd/qd_score"]) == pytest.approx(11 + 13 + 8)
    assert float(m["qd/max_fitness"]) == 3.0
    tm = np.asarray(m["qd/type_mean"])
    assert tm[0] == pytest.approx(2.0) and tm[2] == pytest.approx(-2.0)
    assert np.isnan(tm[1]) and np.isnan(tm[3])
    empty = qd_metrics(init_repertoire(80, 5), qd_offset=-10.0, num_types=4)
    assert float(empty["qd/qd_score"]) == 0.0 and float(empty["qd/coverage"]) == 0.0


# Emitters


def test_goal_switching_frequencies():
    n, p = 100_000, 0.7
    parents = jax.random.randint(jax.random.key(1), (n,), 0, terrain.NUM_CELLS)
    targets = np.asarray(select_targets(jax.random.key(2), parents, GRID, p))
    parent_type = np.asarray(parents) // terrain.NUM_VARIANTS
    shift = (targets // terrain.NUM_VARIANTS - parent_type) % terrain.NUM_TYPES
    freq = np.bincount(shift, minlength=4) / n
    expected = np.array([p, (1 - p) / 3, (1 - p) / 3, (1 - p) / 3])
    se = np.sqrt(expected * (1 - expected) / n)
    assert np.all(np.abs(freq - expected) < 4 * se), freq
    variants = np.bincount(targets % terrain.NUM_VARIANTS, minlength=20) / n
    se_v = np.sqrt(0.05 * 0.95 / n)
    assert np.all(np.abs(variants - 0.05) < 4 * se_v), variants


def test_select_parents_uniform_among_filled():
    cells = jnp.array([3, 10, 50, 79])
    rep = add(init_repertoire(80, 5), jnp.ones((4, 5)) * cells[:, None], cells, jnp.zeros(4))
    genotypes, chosen = select_parents(jax.random.key(0), rep, 40_000)
    counts = np.bincount(np.asarray(chosen), minlength=80)
    assert set(np.nonzero(counts)[0]) == {3, 10, 50, 79}
    assert np.all(np.abs(counts[[3, 10, 50, 79]] / 40_000 - 0.25) < 4 * np.sqrt(0.1875 / 40_000))
    np.testing.assert_array_equal(genotypes[:, 0], chosen.astype(jnp.float32))


def test_iso_only_mean_and_std():
    n, sigma = 20_000, 0.01
    x1 = jnp.broadcast_to((LOW + HIGH) / 2, (n, 5))
    x2 = tg.random_genotypes(jax.random.key(5), n)
    children = np.asarray(iso_line_dd(jax.random.key(6), x1, x2, sigma, 0.0, GRID))
    std = sigma * np.asarray(HIGH - LOW)
    np.testing.assert_array_less(np.abs(children.mean(0) - x1[0]), 4 * std / np.sqrt(n))
    np.testing.assert_allclose(children.std(0), std, rtol=0.04)


def test_line_only_on_the_line():
    n, sigma = 20_000, 0.1
    x1 = jnp.broadcast_to(LOW + 0.4 * (HIGH - LOW), (n, 5))
    x2 = jnp.broadcast_to(LOW + jnp.array([0.6, 0.5, 0.3, 0.45, 0.55]) * (HIGH - LOW), (n, 5))
    children = np.asarray(iso_line_dd(jax.random.key(7), x1, x2, 0.0, sigma, GRID))
    t = (children - x1) / (x2 - x1)  # one coefficient per child if on the line
    np.testing.assert_allclose(t, t[:, :1] * np.ones((1, 5)), atol=1e-3)
    spread = np.asarray(sigma * np.abs(x2[0] - x1[0]))
    np.testing.assert_allclose(np.std(children - np.asarray(x1), 0), spread, rtol=0.04)
    assert abs(t[:, 0].mean()) < 4 * sigma / np.sqrt(n)


def test_iso_line_dd_stays_in_range():
    x1 = tg.random_genotypes(jax.random.key(8), 5000)
    x2 = tg.random_genotypes(jax.random.key(9), 5000)
    children = np.asarray(iso_line_dd(jax.random.key(10), x1, x2, 0.5, 2.0, GRID))
    assert np.all(children >= tg.TG_LOW) and np.all(children[:, :4] <= tg.TG_HIGH[:4])
    assert np.all(children[:, 4] <= tg.GAIT_GENE_MAX)
    assert np.all(np.asarray(tg.gait_index(jnp.asarray(children))) <= 3)


# MAP-Elites


def test_me_init_seeds_ten_percent():
    state, metrics = me_init(jax.random.key(0), quadratic_scoring, CONFIG, GRID)
    seeded = round(CONFIG.init_fraction * terrain.NUM_CELLS)  # 10 % of the 80 cells
    assert CONFIG.init_fraction == 0.1 and seeded == CONFIG.num_init_cells(terrain.NUM_CELLS)
    assert int(state.repertoire.filled.sum()) == seeded
    assert int(metrics["evaluations"]) == seeded and int(state.total_evaluations) == seeded


def test_map_elites_improves_synthetic_task():
    init_metrics, state, m = run_scan(quadratic_scoring)
    qd = np.concatenate([[float(init_metrics["qd/qd_score"])], m["qd/qd_score"]])
    assert np.all(np.diff(qd) >= 0), "QD score decreased"
    assert m["qd/coverage"][-1] == 1.0
    assert m["qd/max_fitness"][-1] > float(init_metrics["qd/max_fitness"])
    assert m["qd/mean_fitness"][-1] > m["qd/mean_fitness"][0] + 0.1
    assert np.all(m["evaluations"] == CONFIG.batch_size)
    seeded = CONFIG.num_init_cells(terrain.NUM_CELLS)
    assert int(state.total_evaluations) == seeded + SCAN_STEPS * CONFIG.batch_size
    assert m["qd/type_mean"].shape == (SCAN_STEPS, terrain.NUM_TYPES)


def test_nan_scores_never_enter():
    _, state, m = run_scan(nan_scoring, num_steps=20)
    rep = jax.tree.map(np.asarray, state.repertoire)
    assert rep.filled.sum() > 0 and m["qd/failed_evaluations"].sum() > 0
    assert np.all(np.isfinite(rep.fitnesses[rep.filled]))
    z_swing = (rep.genotypes[rep.filled, 0] - tg.TG_LOW[0]) / (tg.TG_HIGH[0] - tg.TG_LOW[0])
    assert np.all(z_swing <= 0.5)
    assert np.all(np.isfinite(m["qd/qd_score"]))


def test_empty_grid_falls_back_to_random_parents():
    state, metrics = me_init(jax.random.key(0), all_nan_scoring, CONFIG, GRID)
    assert int(state.repertoire.filled.sum()) == 0
    assert float(metrics["qd/qd_score"]) == 0.0
    state, metrics = jax.jit(
        functools.partial(me_step, scoring_fn=quadratic_scoring, config=CONFIG, grid=GRID)
    )(jax.random.key(1), state)
    assert int(state.repertoire.filled.sum()) > 10


def test_step_keys_distinct():
    keys = step_keys(jax.random.key(0))
    data = {tuple(np.asarray(jax.random.key_data(k)).ravel()) for k in keys}
    assert len(data) == len(keys)


def test_parents_and_partners_use_distinct_keys():
    """With iso off, reusing one key for x1 and x2 would give x2 == x1, so every
    child would copy an elite exactly; distinct keys move most children."""
    cells = jnp.arange(terrain.NUM_CELLS)
    genotypes = tg.random_genotypes(jax.random.key(3), terrain.NUM_CELLS)
    state, _ = me_init(jax.random.key(0), quadratic_scoring, CONFIG, GRID)
    state = state.replace(repertoire=add(init_repertoire(80, 5), genotypes, cells, jnp.zeros(80)))
    seen = []

    def recording_scoring(key, children, targets):
        def record(c, k):
            seen.append((np.asarray(c), np.asarray(k)))

        jax.debug.callback(record, children, jax.random.key_data(key))
        return quadratic_scoring(key, children, targets)

    config = MEConfig(batch_size=256, iso_sigma=0.0, qd_offset=-10.0)
    key = jax.random.key(4)
    step = jax.jit(
        functools.partial(me_step, scoring_fn=recording_scoring, config=config, grid=GRID)
    )
    jax.block_until_ready(step(key, state))
    children, scoring_key = seen[0]
    dist = np.min(np.abs(children[:, None, :] - np.asarray(genotypes)[None]).sum(-1), 1)
    assert np.mean(dist > 1e-6) > 0.9
    assert not np.array_equal(scoring_key, np.asarray(jax.random.key_data(key)))


# Another grid: qd/ knows nothing of the robot

TOY = TaskGrid(num_types=3, cells_per_type=4, genotype_low=(-1.0, 0.0), genotype_high=(2.0, 5.0))
TOY_TARGETS = jnp.stack(  # one target point of the box per cell (12 tasks)
    [jnp.linspace(-0.8, 1.8, TOY.num_cells), jnp.linspace(4.5, 0.5, TOY.num_cells)], axis=1
)


def toy_scoring(key, genotypes, cells):
    """Fitness -||x - target(cell)||^2 over the 2-D box; NaN right of x = 1.9."""
    del key
    fitness = -jnp.sum((genotypes - TOY_TARGETS[cells]) ** 2, axis=-1)
    return jnp.where(genotypes[:, 0] > 1.9, jnp.nan, fitness), {}


def test_map_elites_on_a_three_type_toy_grid():
    config = MEConfig(batch_size=32, iso_sigma=0.05, init_fraction=0.25, qd_offset=-50.0)
    state, m0 = me_init(jax.random.key(0), toy_scoring, config, TOY)
    assert int(state.repertoire.filled.sum()) == 3  # 25 % of 12 cells
    assert state.repertoire.genotypes.shape == (12, 2)
    scan = functools.partial(me_scan, scoring_fn=toy_scoring, config=config, grid=TOY)
    state, m = jax.jit(functools.partial(scan, num_steps=60))(jax.random.key(1), state)
    rep = jax.tree.map(np.asarray, state.repertoire)
    assert rep.filled.all() and m["qd/type_mean"].shape == (60, 3)
    assert np.all(np.diff(np.asarray(m["qd/qd_score"])) >= 0)
    # Every elite near its own cell's target, inside the box, and never a NaN fitness.
    dist = np.linalg.norm(rep.genotypes - np.asarray(TOY_TARGETS), axis=1)
    assert np.all(dist < 0.3), dist
    assert np.all(rep.genotypes >= TOY.genotype_low) and np.all(rep.genotypes <= TOY.genotype_high)
    assert np.all(np.isfinite(rep.fitnesses)) and m["qd/failed_evaluations"].sum() > 0


def test_goal_switching_on_three_types_and_on_one():
    n, p = 60_000, 0.7
    parents = jax.random.randint(jax.random.key(1), (n,), 0, TOY.num_cells)
    targets = np.asarray(select_targets(jax.random.key(2), parents, TOY, p))
    shift = (targets // 4 - np.asarray(parents) // 4) % 3
    freq = np.bincount(shift, minlength=3) / n
    expected = np.array([p, (1 - p) / 2, (1 - p) / 2])
    assert np.all(np.abs(freq - expected) < 4 * np.sqrt(expected * (1 - expected) / n)), freq
    one = TaskGrid(num_types=1, cells_per_type=6, genotype_low=(0.0,), genotype_high=(1.0,))
    targets = np.asarray(select_targets(jax.random.key(3), jnp.zeros(1000, jnp.int32), one, p))
    assert set(np.unique(targets)) == set(range(6))


def test_task_grid_bounds_and_bad_inputs():
    g = np.asarray(TOY.random_genotypes(jax.random.key(0), 5000))
    assert g.shape == (5000, 2) and np.all(g >= [-1.0, 0.0]) and np.all(g <= [2.0, 5.0])
    np.testing.assert_allclose(g.mean(0), [0.5, 2.5], atol=0.1)
    np.testing.assert_array_equal(
        np.asarray(TOY.clip(jnp.array([[-3.0, 9.0], [1.0, 1.0]]))), [[-1.0, 5.0], [1.0, 1.0]]
    )
    # EETG's grid clips the gait gene just below 4 (floor(4) is not a gait).
    assert float(GRID.clip(jnp.full(5, 9.0))[4]) == float(tg.GAIT_GENE_MAX)
    with pytest.raises(ValueError, match="num_types=0"):
        TaskGrid(num_types=0, cells_per_type=4, genotype_low=(0.0,), genotype_high=(1.0,))
    with pytest.raises(ValueError, match="lengths low 2, high 1"):
        TaskGrid(num_types=1, cells_per_type=4, genotype_low=(0.0, 0.0), genotype_high=(1.0,))
    with pytest.raises(ValueError, match="gene 0: low 1.0, high 1.0"):
        TaskGrid(num_types=1, cells_per_type=4, genotype_low=(1.0,), genotype_high=(1.0,))
