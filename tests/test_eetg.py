"""EETG end to end on the real simulator: the grid and the policy improve; resume is exact."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax import qd, tg
from eetg_jax.algorithms import eetg
from eetg_jax.config import EnvConfig
from eetg_jax.driver import run_algorithm
from eetg_jax.envs.a1 import terrain
from eetg_jax.es import ars

# Every test here reads one real EETG run (module fixtures): minutes on a 2-core CPU.
pytestmark = pytest.mark.slow

CFG = eetg.EETGConfig(
    env=EnvConfig(episode_seconds=1.0),
    me=qd.MEConfig(batch_size=32, qd_offset=-100.0),
    ars=ars.ARSConfig(num_directions=8, top_directions=4, step_size=0.005, noise_std=0.005),
    tg_episodes=8 + 4 * 32,
    policy_episodes=16 * 16,
    me_chunk=2,
    ars_chunk=4,
    eval_replications=1,
    eval_batch=80,
    seed=3,
)
NON_BEAM = (terrain.NUM_TYPES - 1) * terrain.NUM_VARIANTS  # the beam is the last type


@pytest.fixture(scope="module")
def pieces():
    return eetg.build(CFG)


def run_eetg(cfg, run_dir, **kw):
    return run_algorithm("eetg", cfg, str(run_dir), **kw)


@pytest.fixture(scope="module")
def full_run(pieces, tmp_path_factory):
    d = tmp_path_factory.mktemp("eetg") / "run"
    out = run_eetg(CFG, d, progress=False, pieces=pieces, evaluate=False)
    return d, out


def test_run_directory_contract(full_run):
    d, out = full_run
    for name in (
        "config.json",
        "history.csv",
        "summary.json",
        "grid.png",
        "qd_score.png",
        "coverage.png",
        "ars_return.png",
        "tg_return.png",
    ):
        assert (d / name).exists(), name
    header = (d / "history.csv").read_text().splitlines()[0].split(",")
    for col in (
        "phase",
        "evaluations",
        "qd/qd_score",
        "qd/coverage",
        "qd/max_fitness",
        "ars/mean_return",
        "fixed_eval/mean_return",
        "fixed_eval/tg_mean_return",
    ):
        assert col in header
    summary = json.loads((d / "summary.json").read_text())
    # the machine beside the device kind (which alone says "cpu", not which CPU)
    assert isinstance(summary["device"], str)
    assert isinstance(summary["machine"]["cpu"], str) and summary["machine"]["cpu"].strip()
    ep = summary["episodes"]
    # CFG's budgets hold whole chunks: the plans spend them exactly.
    (me_n, me_k), (ars_n, ars_k) = CFG.me_plan(), CFG.ars_plan()
    tg_eps = CFG.me.num_init_cells(terrain.NUM_CELLS) + me_n * me_k * CFG.me.batch_size
    policy_eps = ars_n * ars_k * 2 * CFG.ars.num_directions
    assert (tg_eps, policy_eps) == (CFG.tg_episodes, CFG.policy_episodes)
    spent = (ep["tg_optimisation"], ep["policy_optimisation"], ep["total"])
    assert spent == (tg_eps, policy_eps, tg_eps + policy_eps)
    assert (ep["budget_tg"], ep["budget_policy"]) == (CFG.tg_episodes, CFG.policy_episodes)
    assert json.loads((d / "config.json").read_text())["me"]["batch_size"] == CFG.me.batch_size


def test_map_elites_improves_the_grid(full_run):
    rows = [r for r in _history(full_run[0]) if r["phase"] == "map_elites"]
    qd_scores = [float(r["qd/qd_score"]) for r in rows]
    assert qd_scores == sorted(qd_scores) and qd_scores[-1] > qd_scores[0]
    assert float(rows[-1]["qd/coverage"]) > 0.5
    rep = full_run[1]["state"].me.repertoire
    assert np.all(np.isfinite(np.asarray(rep.fitnesses)[np.asarray(rep.filled)]))


def test_ars_improves_the_policy(pieces):
    """ARS phase of EETG (ars_scan) on a grid whose non-beam cells hold a plain trot."""
    trot = jnp.asarray(tg.parse_tg("swing=0.08,turn=0,lift=0.05,y=0,gait=trot"))
    n = terrain.NUM_CELLS
    rep = qd.init_repertoire(n, tg.GENOTYPE_SIZE).replace(
        genotypes=jnp.tile(trot, (n, 1)), fitnesses=jnp.zeros(n), filled=jnp.arange(n) < NON_BEAM
    )
    state = ars.ars_init(
        jax.random.key(0),
        pieces.env.observation_size,
        pieces.policy.net.num_params,
        CFG.ars,
        init_params=pieces.policy.net.init(jax.random.key(1)),
    )
    # One ARS population: N cells, each under the +/- pair of one direction (2N rollouts).
    num_dirs = CFG.ars.num_directions
    cells = jnp.arange(0, NON_BEAM, 4, dtype=jnp.int32)[:num_dirs]
    score = jax.jit(
        lambda p, norm: jnp.mean(
            pieces.policy.evaluate_fn(
                jax.random.key(99),
                jnp.tile(p, (2 * num_dirs, 1)),
                norm,
                cells,
                rep.genotypes[cells],
            )[0]
        )
    )
    before = float(score(state.policy_params, state.normalizer))  # zero residual = the TG alone
    for c in range(5):
        state, metrics = pieces.policy.chunk(jax.random.key(c), state, rep)
        assert np.isfinite(float(metrics["ars/mean_return"]))
    after = float(score(state.policy_params, state.normalizer))
    assert after > before + 0.2, (before, after)


def test_resumed_run_equals_uninterrupted_run(full_run, pieces, tmp_path):
    d = tmp_path / "killed"
    stop = CFG.me_plan()[0] + 1  # killed in the ARS phase: after every ME chunk + 1 ARS chunk
    partial = run_eetg(CFG, d, progress=False, pieces=pieces, stop_after=stop, evaluate=False)
    assert partial["stopped_after"] == stop
    resumed = run_eetg(CFG, d, resume=True, progress=False, pieces=pieces, evaluate=False)
    a, b = full_run[1]["state"], resumed["state"]
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert _history(d) == _history(full_run[0])
    _assert_fixed_eval_compared(_history(d))


def test_max_minutes_stops_at_chunk_boundaries_and_resumes_exactly(full_run, pieces, tmp_path):
    """A run advanced in short leases (--max-minutes, then --resume) ends where the
    uninterrupted run ends; a limit shorter than one chunk still runs one chunk."""
    d = tmp_path / "leased"
    first = run_eetg(CFG, d, progress=False, pieces=pieces, evaluate=False, max_minutes=1e-6)
    assert first["stopped_after"] == 1
    second = run_eetg(
        CFG, d, resume=True, progress=False, pieces=pieces, evaluate=False, max_minutes=1e-6
    )
    assert second["stopped_after"] == 2
    assert not (d / "summary.json").exists()
    rest = run_eetg(
        CFG, d, resume=True, progress=False, pieces=pieces, evaluate=False, max_minutes=60
    )
    for x, y in zip(
        jax.tree.leaves(full_run[1]["state"]), jax.tree.leaves(rest["state"]), strict=True
    ):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert _history(d) == _history(full_run[0])
    _assert_fixed_eval_compared(_history(d))
    with pytest.raises(ValueError, match="max-minutes must be > 0, got 0"):
        run_eetg(CFG, tmp_path / "never", progress=False, pieces=pieces, max_minutes=0)
    assert not (tmp_path / "never").exists()


def test_bad_run_dir_and_config_errors(tmp_path, full_run):
    with pytest.raises(FileExistsError, match="already exists"):
        run_eetg(CFG, full_run[0], progress=False)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        run_eetg(CFG, tmp_path / "nothing", resume=True, progress=False)
    from eetg_jax.config import apply_overrides

    with pytest.raises(KeyError, match="unknown config key 'me.batch'"):
        apply_overrides(CFG, ["me.batch=3"])
    other = dataclasses.replace(CFG, seed=4)
    with pytest.raises(ValueError, match="differs from .* in: seed"):
        run_eetg(other, full_run[0], resume=True, progress=False)


def _assert_fixed_eval_compared(rows):
    """The histories compared above hold the fixed evaluation of every chunk (and the
    TGs alone in the ARS phase): a resumed run's curves equal the uninterrupted run's."""
    assert all(r["fixed_eval/mean_return"] != "" for r in rows)
    assert all(r["fixed_eval/tg_mean_return"] != "" for r in rows if r["phase"] == "ars")


def _history(d):
    import csv

    with open(d / "history.csv") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        r.pop("wall_seconds", None)
    return rows


def test_evaluation_protocol_on_the_final_grid(full_run, pieces):
    from eetg_jax import driver

    d, out = full_run
    ev = driver.evaluate_run(d, replications=1, cfg=CFG, pieces=pieces, state=out["state"])
    assert set(ev["median_return"]) == {"slope", "stairs", "uneven", "beam"}
    assert set(ev["median_return_tg_only"]) == set(ev["median_return"])
    z = np.load(d / "evaluation.npz")
    assert (
        z["returns"].shape
        == z["tg_only"].shape
        == z["distance_x"].shape
        == z["fell"].shape
        == (terrain.NUM_CELLS, 1)
    )
    assert np.all(np.isfinite(z["returns"]))
    assert set(np.unique(z["fell"])) <= {0.0, 1.0} and np.all(
        np.abs(z["distance_x"]) < 2.0
    )  # 1 s episodes
    assert 0.0 <= ev["fall_rate"]["beam"] <= 1.0 and set(ev["median_distance_x"]) == set(
        ev["median_return"]
    )
    assert json.loads((d / "evaluation.json").read_text())["replications"] == 1


def test_cell_controller_is_what_the_run_deploys(full_run):
    """render --run uses the cell's elite TG (empty cells: the type's best) and the policy."""
    from eetg_jax import driver
    from eetg_jax.evaluation import fill_empty

    d, out = full_run
    rep, ars_state = out["state"].me.repertoire, out["state"].ars
    expected = fill_empty(np.asarray(rep.genotypes), np.asarray(rep.fitnesses))
    for cell in (0, 35, 79):
        cfg, genotype, (flat, norm), net = driver.cell_controller(d, cell)
        np.testing.assert_array_equal(np.asarray(genotype), expected[cell])
        np.testing.assert_array_equal(np.asarray(flat), np.asarray(ars_state.policy_params))
        np.testing.assert_array_equal(np.asarray(norm.mean), np.asarray(ars_state.normalizer.mean))
        # the run saved the engine "auto" resolved to here (MuJoCo C on this CPU)
        assert net.num_params == flat.shape[0] and cfg == driver.resolved_backend(CFG)
        assert CFG.env.backend == "auto" and cfg.env.backend == "c"


def test_auto_backend_keeps_the_engine_a_run_was_made_with(tmp_path):
    """env.backend=auto resolves to MuJoCo C on a CPU for a new run, and to the saved
    engine for an existing one (a run made in MJX, e.g. on a GPU or before auto was the
    default, resumes in MJX); the resume check accepts auto against either."""
    from eetg_jax import config as cfgmod
    from eetg_jax import driver

    assert driver.resolved_backend(CFG).env.backend == "c"
    assert driver.resolved_backend(dataclasses.replace(CFG, num_devices=2)).env.backend == "mjx"
    made = driver.resolved_backend(
        dataclasses.replace(CFG, env=dataclasses.replace(CFG.env, backend="mjx"))
    )
    (tmp_path / "config.json").write_text(json.dumps({"algorithm": "eetg", **cfgmod.to_dict(made)}))
    assert driver.resolved_backend(CFG, tmp_path) == made
    old = json.loads((tmp_path / "config.json").read_text())
    del old["env"]["backend"]  # a run saved before env.backend existed was made in MJX
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "config.json").write_text(json.dumps(old))
    assert driver.resolved_backend(CFG, tmp_path / "old") == made
    assert driver.load_run_config(tmp_path / "old")[1] == made
    auto = json.loads(json.dumps(cfgmod.to_dict(CFG)))
    driver.check_same_config(tmp_path, "eetg", auto)  # auto matches the saved mjx
    c = json.loads(json.dumps(cfgmod.to_dict(driver.resolved_backend(CFG))))
    with pytest.raises(ValueError, match="differs from .* in: env"):
        driver.check_same_config(tmp_path, "eetg", c)  # an explicit other engine does not
    c_on_two = dataclasses.replace(
        CFG, num_devices=2, env=dataclasses.replace(CFG.env, backend="c")
    )
    with pytest.raises(
        ValueError, match="env.backend=c with num_devices=2: .* use env.backend=mjx"
    ):
        eetg.build(c_on_two)


def test_each_engine_trains_at_its_own_solver_and_a_run_records_it(tmp_path):
    """A solver left at 0 is the engine's own (C 10 / 20, MJX 6 / 12: docs/benchmarks.md,
    "Episode parity TG by TG"), written into config.json; a resumed run keeps the solver it
    was made with, a set one is kept, and re-scoring in another engine takes that engine's
    own unless --set names one."""
    from eetg_jax import config as cfgmod
    from eetg_jax import driver, sim_to_sim
    from eetg_jax.envs.a1.env import A1Env

    def solver(c):
        return (c.solver_iterations, c.ls_iterations)

    assert solver(CFG.env) == (0, 0)
    assert solver(driver.resolved_backend(CFG).env) == cfgmod.ENGINE_SOLVER["c"] == (10, 20)
    mjx_cfg = dataclasses.replace(CFG, env=dataclasses.replace(CFG.env, backend="mjx"))
    assert solver(driver.resolved_backend(mjx_cfg).env) == cfgmod.ENGINE_SOLVER["mjx"] == (6, 12)
    assert solver(A1Env(dataclasses.replace(CFG.env, backend="mjx")).config) == (6, 12)
    assert A1Env(dataclasses.replace(CFG.env, backend="mjx")).mj_model.opt.iterations == 6
    set_one = dataclasses.replace(CFG.env, backend="mjx", solver_iterations=30)
    assert solver(A1Env(set_one).config) == (30, 12)
    # A run made at another solver (a GPU run of 3 / 6) resumes at it from "auto" / 0.
    made = driver.resolved_backend(
        dataclasses.replace(mjx_cfg, env=dataclasses.replace(mjx_cfg.env, solver_iterations=3))
    )
    (tmp_path / "config.json").write_text(json.dumps({"algorithm": "eetg", **cfgmod.to_dict(made)}))
    assert solver(made.env) == (3, 12)
    assert driver.resolved_backend(CFG, tmp_path) == made
    driver.check_same_config(tmp_path, "eetg", json.loads(json.dumps(cfgmod.to_dict(CFG))))
    assert sim_to_sim.settings("c", []) == [
        "env.backend=c",
        "env.solver_iterations=0",
        "env.ls_iterations=0",
    ]
    assert sim_to_sim.settings("c", ["env.solver_iterations=50"]) == [
        "env.backend=c",
        "env.ls_iterations=0",
        "env.solver_iterations=50",
    ]
    rescored = cfgmod.apply_overrides(made, sim_to_sim.settings("c", []))
    assert solver(driver.resolved_backend(rescored).env) == (10, 20)


def test_elite_walk_check_figures(full_run, pieces):
    """The item-7 figures of a grid: walking non-beam cells, beams stayed on (0.5 s here)."""
    from eetg_jax.evaluation import elite_walk_check, policy_beats_tg

    rep = full_run[1]["state"].me.repertoire
    w = elite_walk_check(pieces.env, rep.genotypes, rep.fitnesses, seconds=0.5)
    beams, n = terrain.NUM_VARIANTS, terrain.NUM_CELLS
    sizes = (w["non_beam"], w["beams"], len(w["distance"]), len(w["fell"]))
    assert sizes == (NON_BEAM, beams, n, n)
    assert 0 <= w["walking_non_beam"] <= NON_BEAM and 0 <= w["beams_stayed_on"] <= beams
    assert set(w["median_distance"]) == {"slope", "stairs", "uneven", "beam"}
    b = policy_beats_tg({"slope": 2.0, "beam": 1.0}, {"slope": 1.0, "beam": 1.0})
    assert (b["types_beaten"], b["types"], b["beats"]["beam"]) == (1, 2, False)
