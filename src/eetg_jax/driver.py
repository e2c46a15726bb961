"""Runs and evaluates the algorithms of the registry (all file I/O of a run is here and
in run_io / report): config resolution, training into a run directory (resumable),
the paper's evaluation of a run.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from eetg_jax import config as cfgmod
from eetg_jax import multihost, report
from eetg_jax.algorithms import base, fixed_eval
from eetg_jax.algorithms.base import GridPolicyState
from eetg_jax.algorithms.registry import ALGORITHMS
from eetg_jax.envs.a1.terrain import NUM_CELLS
from eetg_jax.episode import concrete
from eetg_jax.evaluation import (
    elite_walk_check,
    nan_counts,
    per_type_means,
    per_type_medians,
    policy_beats_tg,
    scored_returns,
)
from eetg_jax.run_io import PHASE_KINDS, Phase, RunDir, read_summary, run_phases
from eetg_jax.utils import Stages, machine

SMALL_BUDGET_SCALE = 2e-4


def resolve_config(
    name: str,
    preset: str,
    seed: int = 0,
    budget_scale: float | None = None,
    overrides: tuple[str, ...] = (),
):
    """Preset -> seed -> Table I budgets x scale -> dotted overrides."""
    presets = ALGORITHMS[name].presets()
    if preset not in presets:
        raise ValueError(f"unknown config {preset!r}; allowed: {', '.join(presets)}")
    cfg = dataclasses.replace(presets[preset], seed=seed)
    if budget_scale is not None:
        tg_eps, pol_eps = base.scaled_budget(name, budget_scale)
        cfg = dataclasses.replace(cfg, tg_episodes=tg_eps, policy_episodes=pol_eps)
    cfg = base.sized_by_rule(cfg, preset)
    cfg = cfgmod.apply_overrides(cfg, list(overrides))
    if hasattr(cfg, "validate"):
        cfg.validate()
    return cfg


def run_name(name: str, preset: str, seed: int, budget_scale: float | None = None) -> str:
    """The directory name of a run: ``<algo>-<preset>-s<seed>`` at the preset's own
    budgets, ``<algo>-<preset>-x<scale>-s<seed>`` at Table I x scale (``--budget-scale``),
    so that runs of one algorithm and seed at two budgets (``make eetg``'s preset and
    ``make baselines``' x 0.0002) live side by side. Other ``--set`` overrides are not in
    the name: ``existing_run`` refuses a directory holding another configuration."""
    scale = "" if budget_scale is None else f"-x{budget_scale:g}"
    return f"{name}-{preset}{scale}-s{seed}"


def existing_run(run_dir: str | Path, name: str, cfg, option: str = "--reuse") -> str:
    """What a run directory holds for ``name`` with ``cfg``: "new" (absent or without a
    config.json: train it; check_run_dir refuses a non-empty directory that is no run),
    "finished" (this configuration's finished run: nothing to train) or "resume" (this
    configuration's killed run). A run of another configuration is a ValueError naming
    the keys that differ (check_same_config)."""
    p = Path(run_dir)

    def look() -> str:  # process 0 reads the run directory, for every process
        if not (p.is_dir() and (p / "config.json").is_file()):
            return "new"
        check_same_config(p, name, json.loads(json.dumps(cfgmod.to_dict(cfg))), option=option)
        return "finished" if (p / "summary.json").is_file() else "resume"

    return multihost.lead_value(look)


def planned_episodes(phases: list[Phase]) -> dict[str, int]:
    """Episodes the phases will spend, by kind."""
    out: dict[str, int] = dict.fromkeys(PHASE_KINDS, 0)
    for p in phases:
        out[p.kind] += p.planned_evaluations
    return out


def spent_episodes(rows: list[dict], phases: list[Phase]) -> dict[str, int]:
    """Episodes actually counted by the chunks (history rows), by kind; a phase start's
    episodes (the random ME initialisation) count with its first chunk."""
    kind = {p.name: p.kind for p in phases}
    out: dict[str, int] = dict.fromkeys(PHASE_KINDS, 0)
    prev = 0
    for r in rows:
        out[kind[str(r["phase"])]] += int(r["evaluations"]) - prev
        prev = int(r["evaluations"])
    return out


# Config keys a resumed or reused run may change: how the work is batched, not what it is.
RESUME_FREE = ("num_devices", "eval_batch")


def _check_resume(run: RunDir, name: str, cfg_dict: dict) -> None:
    multihost.lead_value(lambda: check_same_config(run.path, name, cfg_dict))


def check_same_config(run_path: Path, name: str, cfg_dict: dict, option: str = "--resume") -> None:
    """ValueError unless ``run_path/config.json`` (when there is one) is ``name``'s run with
    the configuration ``cfg_dict`` (``to_dict`` form; the device count may differ)."""
    saved_path = Path(run_path) / "config.json"
    if not saved_path.exists():
        return
    saved = read_config_json(saved_path)
    if saved.pop("algorithm", name) != name:
        raise ValueError(
            f"{option} with algorithm {name!r}, but {saved_path} is a different algorithm"
        )
    # A key added to a config since the run started (e.g. env.reward.form) takes its
    # default, the value the run was trained with: the saved config, completed.
    try:
        saved = json.loads(
            json.dumps(cfgmod.to_dict(cfgmod.from_dict(ALGORITHMS[name].config_cls, saved)))
        )
    except (KeyError, ValueError, TypeError) as e:
        raise ValueError(
            f"{option}: {saved_path} is not a configuration of {name!r}: {e}"
        ) from None
    # env.backend "auto" and a solver left at 0 continue with the engine and solver the run
    # was made with (resolved_backend).
    env, old = dict(cfg_dict.get("env", {})), saved.get("env", {})
    for key, unset in (("backend", "auto"), ("solver_iterations", 0), ("ls_iterations", 0)):
        if env.get(key) == unset and key in old:
            env[key] = old[key]
    cfg_dict = {**cfg_dict, "env": env} if "env" in cfg_dict else cfg_dict
    # The device count may change between sessions (results agree up to SPMD rounding),
    # and so may the evaluation's batch size (the same numbers in MuJoCo C at any batch size,
    # tests/test_fixed_eval.py; MJX up to rounding).
    diff = sorted(
        k
        for k in set(saved) | set(cfg_dict)
        if k not in RESUME_FREE and saved.get(k) != cfg_dict.get(k)
    )
    if diff:
        raise ValueError(
            f"{option} with a configuration that differs from {saved_path} in: {', '.join(diff)}"
        )


def resolved_backend(cfg, run_path: str | Path | None = None):
    """``cfg`` with its physics made concrete, so that a run's config.json names the engine
    and the solver it was made with: ``env.backend`` "auto" and a solver field left at 0
    take the values of the run at ``run_path`` when it has a config.json (a resumed run
    keeps its physics on any machine), else the engine ``episode.resolve_backend`` picks
    here for ``cfg.num_devices`` and that engine's own solver (config.ENGINE_SOLVER)."""
    saved = Path(run_path) / "config.json" if run_path is not None else None

    def saved_env() -> dict:  # process 0 reads the run directory
        if saved is None or not saved.is_file():
            return {}
        return read_config_json(saved).get("env", {})

    env = cfg.env
    if env.backend == "auto" or not (env.solver_iterations and env.ls_iterations):
        old = multihost.lead_value(saved_env)
        if env.backend == "auto" and old.get("backend", "auto") != "auto":
            env = dataclasses.replace(env, backend=old["backend"])
        for key in ("solver_iterations", "ls_iterations"):
            if not getattr(env, key) and old.get(key):
                env = dataclasses.replace(env, **{key: int(old[key])})
    return dataclasses.replace(cfg, env=concrete(env, getattr(cfg, "num_devices", 1)))


def run_algorithm(
    name: str,
    cfg,
    run_dir: str,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
    evaluate: bool = True,
    pieces: Any = None,
    max_minutes: float | None = None,
) -> dict:
    """Trains one algorithm into run_dir (resumable) and writes summary.json and plots.

    Returns the summary plus "state" (the final run state); a run stopped early by
    ``stop_after`` or ``max_minutes`` returns {"stopped_after": chunks, "state": ...}.
    """
    if max_minutes is not None and not max_minutes > 0:  # before anything is written
        raise ValueError(f"--max-minutes must be > 0, got {max_minutes}")
    if hasattr(cfg, "validate"):
        cfg.validate()
    algo = ALGORITHMS[name]
    cfg = resolved_backend(cfg, run_dir if resume else None)
    run = RunDir(run_dir, resume=resume)
    cfg_dict = json.loads(json.dumps(cfgmod.to_dict(cfg)))
    if resume:
        _check_resume(run, name, cfg_dict)
    run.write_json("config.json", {"algorithm": name, **cfg_dict})
    t0 = time.time()
    pieces = pieces or algo.build(cfg)
    phases = algo.make_phases(cfg, pieces)
    state, rows = run_phases(
        run,
        phases,
        algo.initial_state(cfg, pieces),
        cfg.seed,
        resume,
        progress,
        stop_after,
        None if max_minutes is None else 60.0 * max_minutes,
    )
    if len(rows) < sum(p.num_chunks for p in phases):
        return {"stopped_after": len(rows), "state": state}
    if run.lead:
        report.write_run_plots(run.path, rows, state, phases)
    spent = spent_episodes(rows, phases)
    summary = {
        "algorithm": name,
        "device": jax.devices()[0].device_kind,  # read as a string by tables and reports
        "machine": machine(),  # the CPU and accelerator behind wall_seconds
        **({"processes": jax.process_count()} if jax.process_count() > 1 else {}),
        "wall_seconds": round(time.time() - t0, 1),
        "episodes": {
            **spent,
            "total": sum(spent.values()),
            "nan": sum(int(r.get("nan_episodes") or 0) for r in rows),  # NaN simulations
            "planned": planned_episodes(phases),
            "budget_tg": cfg.tg_episodes,
            "budget_policy": cfg.policy_episodes,
        },
        "episodes_per_second": round(sum(spent.values()) / max(time.time() - t0, 1e-9), 1),
        "final": rows[-1] if rows else {},
    }
    if (fixed := fixed_eval.cost(rows)) is not None:  # episodes outside the budget, said
        summary["fixed_eval"] = fixed
    if isinstance(state, GridPolicyState):
        fitness = np.asarray(state.me.repertoire.fitnesses)
        summary["elite_fitness"] = [float(f) if np.isfinite(f) else None for f in fitness]
        summary["map_elites"] = {
            **[r for r in rows if r.get("qd/qd_score", "") != ""][-1],
            "generations": int(state.me.generation),
        }
    if evaluate:
        stages = Stages("evaluate", enabled=progress)
        summary["evaluation"] = evaluate_run(
            run.path, cfg=cfg, pieces=pieces, state=state, status=stages.stage
        )
        if isinstance(state, GridPolicyState):
            stages.stage("each elite in its own cell (elite walk check)")
            summary["elite_walk"] = elite_walk_check(
                pieces.env,
                state.me.repertoire.genotypes,
                state.me.repertoire.fitnesses,
                seed=cfg.seed,
                num_devices=cfg.num_devices,
            )
            ev = summary["evaluation"]
            summary["policy_beats_tg"] = policy_beats_tg(
                ev["median_return"], ev["median_return_tg_only"]
            )
        stages.close()
    run.write_json("summary.json", summary)
    return {**summary, "state": state}


def read_config_json(path: Path) -> dict:
    """A run's config.json as a dict, or ValueError naming the file and what to do."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} not found: {path.parent} is not a run directory (written by eetg or baselines)"
        )
    try:
        saved = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(
            f"{path} is damaged (not JSON: {e}); restore it from a copy, or train the run again "
            "in a new --run-dir"
        ) from None
    if not isinstance(saved, dict):
        raise ValueError(
            f"{path} is damaged (not a JSON object); restore it, or train the run again"
        )
    env = saved.get("env")
    if isinstance(env, dict) and "backend" not in env:
        env["backend"] = "mjx"  # saved before env.backend existed: MJX was the only engine
    return saved


def load_run_config(run_path: Path):
    """(algorithm name, its config) from a run's config.json."""
    path = Path(run_path) / "config.json"
    saved = multihost.lead_value(lambda: read_config_json(path))  # process 0 reads the run
    name = saved.pop("algorithm", None)
    if name not in ALGORITHMS:
        raise ValueError(
            f"{path}: algorithm {name!r} is not one of {', '.join(ALGORITHMS)}; "
            "the file is damaged or from another program"
        )
    try:
        return name, cfgmod.from_dict(ALGORITHMS[name].config_cls, saved)
    except (KeyError, ValueError, TypeError) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        raise ValueError(f"{path} is not a valid {name} configuration: {msg}") from None


def restore_state(run_path, cfg, pieces, name: str):
    """The latest checkpointed run state of a run directory."""
    restored = RunDir(run_path, resume=True).restore(ALGORITHMS[name].initial_state(cfg, pieces))
    if restored is None:
        raise FileNotFoundError(
            f"no checkpoint in {Path(run_path) / 'checkpoints'}: the run never finished a chunk; "
            "train it again (eetg / baselines --resume)"
        )
    return restored[0]


def evaluate_run(
    run_path,
    replications: int | None = None,
    cfg=None,
    pieces=None,
    state: Any = None,
    num_devices: int | None = None,
    tag: str = "",
    status: Callable[..., None] | None = None,
) -> dict:
    """Deploys a run's final TG(s)/policy(ies) (80 cells, noise, R replications);
    writes evaluation{tag}.npz (returns [80, R]) and evaluation{tag}.json into the run.
    ``num_devices`` overrides the run's own (e.g. a run trained on 8 GPUs evaluated on 1);
    a ``cfg`` with other env settings re-scores it (sim_to_sim.py, with a tag);
    ``status(text)`` hears of each stage (a progress line)."""
    status = status or (lambda *a, **k: None)
    run_path = Path(run_path)
    name, saved_cfg = load_run_config(run_path)
    cfg = cfg or saved_cfg
    if num_devices is not None:
        cfg = dataclasses.replace(cfg, num_devices=num_devices)
    algo = ALGORITHMS[name]
    pieces = pieces or algo.build(cfg)
    if state is None:  # no progress line before this: its errors are one line
        state = restore_state(run_path, cfg, pieces, name)
    reps = replications or cfg.eval_replications
    status(f"deploying in 80 cells x {reps} replications (compiles first)")
    deployed = algo.deploy(cfg, pieces, state, reps, extras=True)
    arrays = {k: deployed[k] for k in ("returns", "distance_x", "fell", "nan")}
    if algo.tg_only_evaluation:  # EETG variants: the elite TGs alone on the same noise draws
        status(f"the TGs alone, 80 cells x {reps} replications")
        alone = algo.deploy(cfg, pieces, state, reps, with_policy=False, extras=True)
        arrays.update(
            tg_only=alone["returns"],
            tg_only_distance_x=alone["distance_x"],
            tg_only_fell=alone["fell"],
            tg_only_nan=alone["nan"],
        )
    if multihost.is_lead():  # every process has the arrays; one writes them
        np.savez(run_path / f"evaluation{tag}.npz", **arrays)
    out = {
        "algorithm": name,
        "replications": reps,
        "machine": machine(),  # may differ from training's (a re-scoring elsewhere)
        "median_return": per_type_medians(arrays["returns"]),
        "mean_return_per_cell": scored_returns(arrays["returns"]).mean(axis=1).tolist(),
        "nan_episodes": nan_counts(arrays["returns"]),  # scored the type floor above
    }
    out["median_distance_x"] = per_type_medians(arrays["distance_x"])
    out["fall_rate"] = per_type_means(arrays["fell"])
    if "tg_only" in arrays:
        out["median_return_tg_only"] = per_type_medians(arrays["tg_only"])
        out["fall_rate_tg_only"] = per_type_means(arrays["tg_only_fell"])
        out["nan_episodes_tg_only"] = nan_counts(arrays["tg_only"])
    if multihost.is_lead():
        (run_path / f"evaluation{tag}.json").write_text(json.dumps(out, indent=2))
    return {
        k: out[k]
        for k in (
            "replications",
            "median_return",
            "median_return_tg_only",
            "median_distance_x",
            "fall_rate",
            "nan_episodes",
        )
        if k in out
    }


def run_budget_scale(name: str, cfg) -> float:
    """A run's Table I scale: its configured episodes over the paper's (base.PAPER_BUDGETS)."""
    return (cfg.tg_episodes + cfg.policy_episodes) / sum(base.PAPER_BUDGETS[name])


def _refuse_mixed(runs_root, lengths: dict, seeds: dict) -> None:
    """One-line errors for runs that cannot share one Table I, naming the runs."""
    if len(set(lengths.values())) > 1:
        # Returns grow with the episode and differ by reward: a table mixing them ranks
        # algorithms by their settings, not their learning.
        runs = ", ".join(
            f"{r}: {s} s, reward {json.loads(w).get('form', 'tent')}"
            for r, (s, w) in lengths.items()
        )
        raise ValueError(
            f"runs under {runs_root} differ in env.episode_seconds or env.reward ({runs}); "
            "Table I compares equal episodes: train them alike (--set env.episode_seconds=...) "
            "or put them under different --runs-root"
        )
    for (name, seed), runs in seeds.items():
        if len(runs) > 1:
            raise ValueError(
                f"runs {', '.join(runs)} are all {name} seed {seed}: a seed counts once; "
                "remove the duplicates or give them other --seed values"
            )


BUDGET_SCALE_RTOL = 0.02  # configured budgets round to whole ME batches / ARS iterations


def select_runs(runs_root) -> tuple[list[Path], str | None]:
    """The finished runs under ``runs_root`` that make one Table I, and a sentence naming
    the runs left out (None when none is).

    Table I's ratios between algorithms hold at one scale of all budgets. When the runs
    span several (``make eetg``'s preset beside ``make baselines``' x 0.0002), the scale
    whose runs cover the most algorithms (then: the most runs) makes the table and the
    others are left out; a tie is a ValueError naming every run and its scale. Among the
    runs taken, different episode lengths or rewards, or two runs of one algorithm and
    seed, are refused (ValueError naming them). Reads config.json files only: nothing is
    evaluated before every check has passed."""
    groups: list[list[dict]] = []  # runs within BUDGET_SCALE_RTOL of each group's first
    for run in sorted(p for p in Path(runs_root).glob("*") if (p / "summary.json").exists()):
        name = read_summary(run).get("algorithm")
        if name not in ALGORITHMS:
            continue
        _, cfg = load_run_config(run)
        r = {"run": run, "name": name, "cfg": cfg, "scale": run_budget_scale(name, cfg)}
        for g in groups:
            if abs(r["scale"] - g[0]["scale"]) <= BUDGET_SCALE_RTOL * g[0]["scale"]:
                g.append(r)
                break
        else:
            groups.append([r])

    def size(g):  # (algorithms, runs)
        return len({r["name"] for r in g}), len(g)

    groups.sort(key=size, reverse=True)
    if len(groups) > 1 and size(groups[0]) == size(groups[1]):
        runs = ", ".join(f"{r['run'].name}: x{r['scale']:.3g}" for g in groups for r in g)
        raise ValueError(
            f"runs under {runs_root} differ in budget scale (episodes over Table I's: {runs}); "
            "train them with one --budget-scale or put them under different --runs-root"
        )
    chosen = groups[0] if groups else []
    lengths: dict[str, tuple] = {}  # run -> (episode seconds, reward config as JSON)
    seeds: dict[tuple, list[str]] = {}
    for r in chosen:
        env_cfg = json.loads((r["run"] / "config.json").read_text()).get("env", {})
        reward = json.dumps(env_cfg.get("reward", {}), sort_keys=True)
        lengths[r["run"].name] = (env_cfg.get("episode_seconds"), reward)
        seeds.setdefault((r["name"], r["cfg"].seed), []).append(r["run"].name)
    _refuse_mixed(runs_root, lengths, seeds)
    left = [r for g in groups[1:] for r in g]
    note = None
    if left:
        algos, runs = size(chosen)
        note = (
            f"Table I of the {runs} runs ({algos} algorithms) under {runs_root} at "
            f"Table I x {chosen[0]['scale']:.3g}; left out at other budget scales: "
            + ", ".join(f"{r['run'].name} (x{r['scale']:.3g})" for r in left)
            + " (a table of theirs: put them under another --runs-root)"
        )
    return [r["run"] for r in chosen], note


def collect(
    runs_root: Path,
    replications: int | None = None,
    num_devices: int | None = None,
    status: Callable[..., None] | None = None,
    runs: list[Path] | None = None,
) -> dict[str, dict]:
    """Per algorithm: returns [80, R x seeds], ``seed_returns`` [seeds, 80, R] (seeds
    keyed by cfg.seed, in order), ``seed_ids``, the episodes of its first run and
    ``max_episode_return``; finished runs without an evaluation are evaluated first.
    The runs are ``runs`` (default: ``select_runs(runs_root)``, which refuses runs of
    different episode length or reward, or two of one algorithm and seed, and takes one
    budget scale). ``status(text, done, total)`` hears of each run."""
    status = status or (lambda *a, **k: None)
    out: dict[str, dict] = {}
    runs = select_runs(runs_root)[0] if runs is None else runs
    for i, run in enumerate(runs):
        status(f"{run.name}", i, len(runs))
        summary = read_summary(run)
        name = summary["algorithm"]
        _, cfg = load_run_config(run)
        if not (run / "evaluation.npz").exists():
            evaluate_run(
                run,
                replications,
                num_devices=num_devices,
                status=lambda text, run=run, i=i: status(f"{run.name}: {text}", i, len(runs)),
            )
        data = np.load(run / "evaluation.npz")
        returns = data["returns"] if "returns" in data else data["policy"]
        entry = out.setdefault(
            name,
            {
                "returns": [],
                "episodes": summary["episodes"],
                "seeds": 0,
                "seed_ids": [],
                "devices": [],
                "distance_x": [],
                "fell": [],
                "max_episode_return": cfg.env.max_episode_reward(),
            },
        )
        if entry["returns"] and returns.shape != entry["returns"][0].shape:
            raise ValueError(
                f"{run.name}: evaluation has {returns.shape[1]} replications, the other {name} "
                f"seeds {entry['returns'][0].shape[1]}; re-evaluate them alike "
                "(evaluate --replications N)"
            )
        entry["returns"].append(returns)
        entry["seed_ids"].append(int(cfg.seed))
        for k in ("distance_x", "fell"):  # evaluations written before these were kept lack them
            entry[k].append(data[k] if k in data else np.full_like(returns, np.nan))
        entry["seeds"] += 1
        if summary.get("device") and summary["device"] not in entry["devices"]:
            entry["devices"].append(summary["device"])
    return {
        k: {
            **v,
            "seed_returns": np.stack([v["returns"][j] for j in np.argsort(v["seed_ids"])]),
            "seed_ids": sorted(v["seed_ids"]),
            **{a: np.concatenate(v[a], axis=1) for a in ("returns", "distance_x", "fell")},
        }
        for k, v in out.items()
    }


def cell_controller(run_path, cell: int):
    """What a finished (or checkpointed) run deploys in one cell: (config, genotype [5],
    policy params ``(flat, normaliser)``, policy network). Grid runs: the cell's elite
    (empty cells: the type's best, as in the evaluation); one-TG runs: their TG; Ind.
    runs: the cell's own TG and policy."""
    cfg, genotypes, params, net, _ = grid_controllers(run_path)
    return cfg, genotypes[cell], jax.tree.map(lambda a: a[cell], params), net


def grid_controllers(run_path):
    """cell_controller of all 80 cells at once: (config, genotypes [80, 5], policy params
    ``(flat [80, P], normaliser stacked [80])``, policy network, run state)."""
    import jax.numpy as jnp

    from eetg_jax.evaluation import fill_empty

    run_path = Path(run_path)
    name, cfg = load_run_config(run_path)
    pieces = ALGORITHMS[name].build(cfg)
    state = restore_state(run_path, cfg, pieces, name)
    n = NUM_CELLS
    if isinstance(state, GridPolicyState):
        rep = state.me.repertoire
        genotypes = fill_empty(np.asarray(rep.genotypes), np.asarray(rep.fitnesses))
    else:
        genotypes = np.broadcast_to(np.asarray(state.tg), (n, np.shape(state.tg)[-1]))
    ars_state = state.ars
    if np.ndim(ars_state.policy_params) == 1:  # one shared policy: a copy per cell
        ars_state = jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + jnp.shape(a)), ars_state)
    params = (ars_state.policy_params, ars_state.normalizer)
    return cfg, jnp.asarray(genotypes), params, cfg.policy.network(pieces.env), state
