"""The budget rule's analogues for the Ind. baselines' per-cell ARS and for the CMA-ES of
CMAES-PMTG: how much of a step is shared signal (docs/choices.md, "ARS: the budget rule").

ARS's rule (es/ars.py: BudgetRule) counts the standard deviations of shared gradient in one
step, sqrt(N rho / (1 + rho)) for N directions, rho the correlation of the antithetic
differences d_k = r(theta + nu delta_k) - r(theta - nu delta_k) of the same directions on two
sets of episodes that share only what the step should follow (experiments/ars_signal.py: two
disjoint halves of the grid, for the one shared policy). Here the same count for the two
optimisers whose objective is not the whole grid's:

  * **per-cell ARS** (PMTG (Ind.), CMAES-PMTG (Ind.)): each of the 80 policies follows its own
    cell's return. For every cell, ``--directions`` deltas of that cell's policy (its own
    parameters, normaliser and TG, as the run trains it) are rolled out + and - in that cell
    on two sets of episodes with other parameter-noise and terrain keys (A and C);
    rho_cell = corr(d^A, d^C), pooled over all cells' directions (Pearson, 95 % Fisher-z
    interval), and per terrain type.
  * **CMA-ES** (CMAES-PMTG (Enc.) and (Ind.)): its mean moves along a rank-weighted sum of its
    candidates' steps, a gradient estimate from lambda candidates as ARS's from N directions.
    ``--candidates`` candidates are drawn from the state's search distribution (mean + std
    B D z, as evosax's ask) and each is scored twice as training scores it, on other keys:
    Enc. its mean open-loop return over ``cma.cells_per_candidate`` uniformly drawn cells
    (the two scores on other cells: what they share is the candidate's return over the
    grid), Ind. its return in its own cell (per cell, ``--candidates`` each).
    rho_fit = corr(f^A, f^C); lambda candidates then carry sqrt(lambda rho / (1 + rho)) SD.

For each, the fewest directions or candidates that give 4 SD (the rule's floor) are reported.
Points: ``start`` (as the run's own key starts the phase: per-cell ARS from the network's
initial parameters, the TG alone; CMA-ES at the centre of the box, std_init) and ``last`` (the
newest checkpoint).

    python experiments/cell_signal.py RUN_DIR [RUN_DIR ...] \\
        --points start,last --json out.json --md out.md

The run directory is read, never written; the physics is its config.json's unless ``--set``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from eetg_jax import config as cfgmod
from eetg_jax import driver, scoring
from eetg_jax import rollout as R
from eetg_jax.algorithms.base import CMAPolicyState
from eetg_jax.algorithms.policy_stages import ars_start
from eetg_jax.algorithms.registry import ALGORITHMS
from eetg_jax.algorithms.tg_stages import decode_unit
from eetg_jax.envs.a1 import terrain
from eetg_jax.es import ars, cma_es
from eetg_jax.run_io import POLICY_OPTIMISATION, TG_OPTIMISATION, RunDir, _as_fresh, phase_keys
from eetg_jax.utils import enable_compile_cache, machine

sys.path.insert(0, str(Path(__file__).parent))
from ars_signal import dumps, pearson  # noqa: E402  (the grid study's interval and JSON)

NUM_CELLS = terrain.NUM_CELLS


def corr_summary(
    x: np.ndarray, y: np.ndarray, cells: np.ndarray, preset_n: int, cma: bool = False
) -> dict:
    """Pooled and per-type Pearson r of (x, y), with what it makes of the preset's N: by
    the library's rules at that rho, ARS's (ars.BudgetRule) or CMA-ES's
    (cma_es.CMABudgetRule, ``cma``: its weighted top half), 4 SD their floor."""
    pooled = pearson(x, y)
    types = cells // terrain.NUM_VARIANTS

    def rule(rho):
        if rho is None or rho <= 0:
            return None
        return cma_es.CMABudgetRule(rho=float(rho)) if cma else ars.BudgetRule(rho=float(rho))

    def sd(n, rho):
        return None if (r := rule(rho)) is None else r.signal_sd(int(n))

    def need(rho):
        if (r := rule(rho)) is None:
            return None
        return r.signal_population() if cma else r.signal_directions()

    return {
        "pooled": pooled,
        "per_type": {
            terrain.ENV_TYPES[t]: pearson(x[types == t], y[types == t])
            for t in range(len(terrain.ENV_TYPES))
        },
        "preset_n": preset_n,
        "signal_sd_at_preset": sd(preset_n, pooled["r"]),
        "needed_for_4sd": need(pooled["r"]),
        "needed_for_4sd_at_lower": need(pooled["lo"]),
        "std_a": float(np.nanstd(x)),
        "mean_a": float(np.nanmean(x)),
        "nan": int(np.sum(~np.isfinite(x) | ~np.isfinite(y))),
    }


# ------------------------------------------------------------------ per-cell ARS
def make_cell_pair_fn(env, net, noise: bool):
    """``pairs(thetas [G, P], normalizers (stacked [G]), deltas [G n, P], nu, genotypes
    [G, 5], cells [G], keys [2]) -> d [2, G n]``: cell g's direction k rolls its own policy
    +- nu delta out in that cell with its own normaliser and TG; set s draws the parameter
    noise and terrain keys from keys[s], shared by the + and - rollouts."""
    ro = R.make_rollout(env, None, scoring.policy_fn(net), params_axis=(0, 0))

    def pairs(thetas, normalizers, deltas, nu, genotypes, cells, keys):
        n = deltas.shape[0] // cells.shape[0]
        rows = jnp.repeat(jnp.arange(cells.shape[0]), n)
        e = rows.shape[0]
        tasks, tkeys = jax.vmap(lambda k: R.cell_batch(cells[rows], k, noise))(keys)  # [2, e]

        def flat4(a):  # [2, e, ...] -> [4 e]: set A +, A -, C +, C -
            return jnp.concatenate([a[0], a[0], a[1], a[1]], axis=0)

        step = nu * deltas
        th = thetas[rows]
        params = jnp.concatenate([th + step, th - step, th + step, th - step], axis=0)
        norm = jax.tree.map(lambda x: jnp.tile(x[rows], (4,) + (1,) * (x.ndim - 1)), normalizers)
        res = ro(
            jnp.tile(genotypes[rows], (4, 1)),
            jax.tree.map(flat4, tasks),
            flat4(tkeys),
            jnp.tile(cells[rows], 4),
            (params, norm),
        )
        r = res.ret.reshape(4, e)
        return jnp.stack([r[0] - r[1], r[2] - r[3]])

    return jax.jit(pairs)


def cell_pairs(pair_fn, ars_state, genotypes, deltas, nu, key, group: int) -> tuple:
    """(d [2, 80 n], cells [80 n]) of all 80 cells, ``group`` cells a rollout call (the C
    path's memory grows with the batch: 8.7 GB at 1,280 episodes); group i's keys are
    fold_in(key, i)."""
    n = deltas.shape[0] // NUM_CELLS
    out = []
    for i, lo in enumerate(range(0, NUM_CELLS, group)):
        g = jnp.arange(lo, min(lo + group, NUM_CELLS))
        out.append(
            pair_fn(
                ars_state.policy_params[g],
                jax.tree.map(lambda x, g=g: x[g], ars_state.normalizer),
                deltas[lo * n : (lo + g.shape[0]) * n],
                nu,
                genotypes[g],
                g.astype(jnp.int32),
                jax.random.split(jax.random.fold_in(key, i), 2),
            )
        )
    d = np.concatenate([np.asarray(x, np.float64) for x in out], axis=1)
    return d, np.repeat(np.arange(NUM_CELLS), n)


# ------------------------------------------------------------------ CMA-ES
def sample_candidates(key, cma, num: int) -> jax.Array:
    """[num, D] draws from a CMA-ES state's search distribution, as evosax's ask (Eq. 38-40):
    mean + std (z diag(D)) B^T, with B, D from C's eigendecomposition."""
    d, b = jnp.linalg.eigh(cma.C)
    z = jax.random.normal(key, (num, cma.mean.shape[-1]))
    return cma.mean + cma.std * (z * jnp.sqrt(jnp.maximum(d, 0.0))) @ b.T


def make_cma_fitness_fn(env, cells_per_candidate: int, independent: bool):
    """``fitness(u [M, 5], cells [M] (Ind.: each candidate's own), keys [2]) -> (f [2, M],
    cells [M])``: the candidates scored as cma_scan scores them (Enc.: mean over
    ``cells_per_candidate`` uniformly drawn cells, ``cells`` ignored and set A's first
    returned; Ind.: once in its own cell), twice, on the two keys."""
    score = scoring.make_tg_scoring_fn(env, noise=False)

    def fitness(u, cells, keys):
        if independent:
            return jax.vmap(lambda k: score(k, decode_unit(u), cells)[0])(keys), cells
        m = cells_per_candidate
        genos = jnp.repeat(decode_unit(u), m, axis=0)

        def one(k):
            k_cells, k_score = jax.random.split(k)
            c = jax.random.randint(k_cells, (genos.shape[0],), 0, NUM_CELLS)
            return jnp.mean(score(k_score, genos, c)[0].reshape(-1, m), axis=1), c[::m]

        f, c = jax.vmap(one)(keys)
        return f, c[0]

    return jax.jit(fitness)


def cma_scores(fit_fn, u, cells, key, batch: int) -> tuple:
    """(f [2, M], cells [M]) of all M candidates, ``batch`` a call (memory, as cell_pairs);
    batch i's keys are fold_in(key, i)."""
    out = [
        fit_fn(
            u[lo : lo + batch],
            cells[lo : lo + batch],
            jax.random.split(jax.random.fold_in(key, i), 2),
        )
        for i, lo in enumerate(range(0, u.shape[0], batch))
    ]
    f = np.concatenate([np.asarray(x[0], np.float64) for x in out], axis=1)
    return f, np.concatenate([np.asarray(x[1]) for x in out])


# ------------------------------------------------------------------ the run's points
def load(run_path: Path, point: str, cfg, pieces, name: str):
    """(state at ``point``, description): "start" (the ARS and CMA-ES starts as the run's
    own phase keys make them, the TGs of the newest checkpoint) or "last"."""
    algo = ALGORITHMS[name]
    template = algo.initial_state(cfg, pieces)
    run = RunDir(run_path, resume=True)
    step = sorted(run.ckpt.all_steps())[-1]
    restored = run.ckpt.restore(
        step,
        args=ocp.args.Composite(
            state=ocp.args.StandardRestore(jax.tree.map(ocp.utils.to_shape_dtype_struct, template)),
            meta=ocp.args.JsonRestore(),
        ),
    )
    state = jax.tree.map(_as_fresh, restored["state"], template)
    if point == "last":
        return state, {"point": "last", "checkpoint_step": int(step)}
    if point != "start":
        raise ValueError(f"point {point!r}: start or last")
    phases = algo.make_phases(cfg, pieces)
    kinds = [p.kind for p in phases]
    a = ars_start(
        phase_keys(cfg.seed, kinds.index(POLICY_OPTIMISATION))[1],
        pieces.env,
        pieces.policy.net,
        cfg.ars,
        independent=cfg.independent,
    )
    state = state.replace(ars=a)
    if isinstance(state, CMAPolicyState):
        state = state.replace(
            cma=pieces.cma.start(phase_keys(cfg.seed, kinds.index(TG_OPTIMISATION))[1])
        )
    return state, {"point": "start", "checkpoint_step": None}


def run_cell_signal(
    run_path,
    points,
    directions,
    candidates,
    cell_candidates,
    seed=0,
    overrides=(),
    group=4,
    optimisers=("ars", "cma"),
) -> dict:
    run_path = Path(run_path)
    name, saved = driver.load_run_config(run_path)
    cfg = dataclasses.replace(cfgmod.apply_overrides(saved, list(overrides)), num_devices=1)
    pieces = ALGORITHMS[name].build(cfg)
    env, net = pieces.env, pieces.policy.net
    has_cma = hasattr(cfg, "cma")
    out = {
        "run": str(run_path),
        "algorithm": name,
        "overrides": list(overrides),
        "env": {
            k: getattr(env.config, k)
            for k in ("backend", "solver_iterations", "ls_iterations", "episode_seconds")
        },
        "ars": dataclasses.asdict(cfg.ars),
        "cma": dataclasses.asdict(cfg.cma) if has_cma else None,
        "independent": bool(cfg.independent),
        "num_params": int(net.num_params),
        "directions_per_cell": directions,
        "candidates": cell_candidates if cfg.independent else candidates,
        "seed": seed,
        "device": jax.devices()[0].device_kind,
        "machine": machine(),
        "points": [],
    }
    # (a run trained with policy_episodes=0 has no ARS to measure: optimisers=("cma",))
    pair_fn = (
        make_cell_pair_fn(env, net, cfg.ars_noise)
        if cfg.independent and "ars" in optimisers
        else None
    )
    fit_fn = (
        make_cma_fitness_fn(env, cfg.cma.cells_per_candidate, cfg.independent)
        if has_cma and "cma" in optimisers
        else None
    )
    for point in points:
        state, desc = load(run_path, point, cfg, pieces, name)
        # The same deltas, candidates' z and keys at every point (common random numbers).
        k_delta, k_keys, k_cand, k_fit = jax.random.split(jax.random.key(seed), 4)
        row = dict(desc)
        if pair_fn is not None:
            t0 = time.time()
            deltas = jax.random.normal(k_delta, (NUM_CELLS * directions, net.num_params))
            d, cells = cell_pairs(
                pair_fn,
                state.ars,
                jnp.asarray(state.tg),
                deltas,
                jnp.float32(cfg.ars.noise_std),
                k_keys,
                group,
            )
            row["per_cell_ars"] = {
                "episodes": int(4 * d.shape[1]),
                "seconds": round(time.time() - t0, 1),
                "ars_iterations": int(np.max(np.asarray(state.ars.iteration))),
                **corr_summary(d[0], d[1], cells, cfg.ars.num_directions),
                "raw": {"cells": cells.tolist(), "d_a": d[0].tolist(), "d_c": d[1].tolist()},
            }
            print(
                f"[{run_path.name}] {point} per-cell ARS: {_brief(row['per_cell_ars'])}",
                file=sys.stderr,
            )
        if fit_fn is not None:
            t0 = time.time()
            per = 1 if cfg.independent else cfg.cma.cells_per_candidate
            if cfg.independent:
                u = jax.vmap(lambda k, s: sample_candidates(k, s, cell_candidates))(
                    jax.random.split(k_cand, NUM_CELLS), state.cma
                ).reshape(-1, state.cma.mean.shape[-1])
                own = jnp.repeat(jnp.arange(NUM_CELLS, dtype=jnp.int32), cell_candidates)
            else:
                u = sample_candidates(k_cand, state.cma, candidates)
                own = jnp.zeros(candidates, jnp.int32)
            # about 256 episodes a call and set, as the per-cell ARS's groups
            f, cells = cma_scores(fit_fn, u, own, k_fit, max(1, 256 // per))
            row["cma"] = {
                "episodes": int(2 * f.shape[1] * per),
                "seconds": round(time.time() - t0, 1),
                "std": float(np.mean(np.asarray(state.cma.std))),
                **corr_summary(f[0], f[1], cells, cfg.cma.population_size, cma=True),
                "raw": {"cells": cells.tolist(), "f_a": f[0].tolist(), "f_c": f[1].tolist()},
            }
            print(f"[{run_path.name}] {point} CMA-ES: {_brief(row['cma'])}", file=sys.stderr)
        out["points"].append(row)
    return out


def _f(x, digits=2) -> str:
    return "-" if x is None else f"{x:+.{digits}f}"


def _brief(s: dict) -> str:
    p = s["pooled"]
    return (
        f"rho {_f(p['r'])} [{_f(p['lo'])}, {_f(p['hi'])}] (n {p['n']}), "
        f"{_f(s['signal_sd_at_preset'], 1)} SD at the preset's {s['preset_n']}, "
        f"4 SD needs {s['needed_for_4sd']} ({s['needed_for_4sd_at_lower']} at the lower end) "
        f"({s['seconds']} s)"
    )


def markdown(results: list[dict]) -> str:
    head = (
        "| run | point | optimiser | rho [95 %] (n) | per type: slope / stairs / uneven / beam "
        "| SD a step at the preset's N | N for 4 SD (at the lower end) |\n"
        "|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for r in results:
        for p in r["points"]:
            for what, label in (("per_cell_ars", "per-cell ARS"), ("cma", "CMA-ES")):
                if what not in p:
                    continue
                s, q = p[what], p[what]["pooled"]
                types = " / ".join(_f(s["per_type"][t]["r"]) for t in terrain.ENV_TYPES)
                rows.append(
                    f"| {Path(r['run']).name} | {p['point']} | {label} | {_f(q['r'])} "
                    f"[{_f(q['lo'])}, {_f(q['hi'])}] ({q['n']}) | {types} | "
                    f"{_f(s['signal_sd_at_preset'], 1)} at {s['preset_n']} | "
                    f"{s['needed_for_4sd']} ({s['needed_for_4sd_at_lower']}) |"
                )
    return head + "\n".join(rows) + "\n"


def rescore(results: list[dict]) -> list[dict]:
    """Every point's statistics recomputed from its raw numbers (after a change to how
    they are summarised; the episodes are not rerun)."""
    for r in results:
        for p in r["points"]:
            for what, (a, b) in (("per_cell_ars", ("d_a", "d_c")), ("cma", ("f_a", "f_c"))):
                if what in p:
                    raw = p[what]["raw"]
                    p[what].update(
                        corr_summary(
                            np.asarray(raw[a], np.float64),
                            np.asarray(raw[b], np.float64),
                            np.asarray(raw["cells"]),
                            p[what]["preset_n"],
                            cma=what == "cma",
                        )
                    )
                    p[what]["raw"] = raw
    return results


def main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(prog="cell_signal.py", description=__doc__.splitlines()[0])
    p.add_argument("run_dirs", nargs="+", type=Path)
    p.add_argument("--points", default="start,last", help="start, last (comma list)")
    p.add_argument("--directions", type=int, default=16, help="per cell (per-cell ARS)")
    p.add_argument("--candidates", type=int, default=256, help="CMA-ES (Enc.)")
    p.add_argument("--cell-candidates", type=int, default=16, help="CMA-ES per cell (Ind.)")
    p.add_argument("--group", type=int, default=4, help="cells a per-cell rollout call")
    p.add_argument("--optimisers", default="ars,cma", help="what to measure: ars, cma")
    p.add_argument("--seed", type=int, default=0, help="the deltas', candidates' and keys' seed")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--rescore", action="store_true", help="run_dirs are JSON files to re-summarise")
    p.add_argument("--json", type=Path)
    p.add_argument("--md", type=Path)
    args = p.parse_args(argv)
    enable_compile_cache()
    points = [s for s in args.points.split(",") if s]
    if args.rescore:
        results = rescore([r for f in args.run_dirs for r in json.loads(f.read_text())])
    else:
        results = [
            run_cell_signal(
                r,
                points,
                args.directions,
                args.candidates,
                args.cell_candidates,
                args.seed,
                args.set,
                args.group,
                tuple(args.optimisers.split(",")),
            )
            for r in args.run_dirs
        ]
    table = markdown(results)
    if args.json:
        args.json.write_text(dumps(results) + "\n")
    if args.md:
        args.md.write_text(table)
    print(table)


if __name__ == "__main__":
    main(sys.argv[1:])
