"""The study behind ``adapt RUN_DIR`` (its options: cli/adapt.py): transfer map (reused when
its replications match), trial and error on unseen environments with the baselines,
adaptation.{md,csv,png}."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from eetg_jax.adapt import compare, ite, report, transfer
from eetg_jax.adapt.source import load_repertoire
from eetg_jax.envs.a1 import terrain
from eetg_jax.utils import machine


def _same_cells(saved: dict, cells: np.ndarray) -> bool:
    return np.array_equal(saved.get("cells", np.arange(terrain.NUM_CELLS)), cells)


def load_or_make_maps(
    rep,
    player,
    run: Path,
    replications: int,
    recompute: bool,
    open_loop: bool = True,
    cells: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The transfer map over ``cells`` (default all 80; a subset adds each elite in its
    own cell, ``own_policy``), reused from transfer.npz when it matches."""
    cells = (
        np.arange(terrain.NUM_CELLS, dtype=np.int32)
        if cells is None
        else np.asarray(cells, np.int32)
    )
    full = cells.shape[0] == terrain.NUM_CELLS
    path = run / "transfer.npz"
    if path.exists() and not recompute:
        saved = dict(np.load(path))
        if (
            saved["policy"].shape[-1] == replications
            and ("open_loop" in saved or not open_loop)
            and _same_cells(saved, cells)
        ):
            return {"cells": cells, **saved}  # maps saved before subsets were offered: all 80
    key = jax.random.key(rep.seed + 20_000)  # the same worlds with and without the policy
    maps = {
        "cells": cells,
        "policy": transfer.transfer_map(
            player,
            key,
            rep.genotypes,
            replications,
            rep.policy_params,
            cells=cells,
            batch_size=rep.eval_batch,
        ),
    }
    own = None
    if not full:  # the diagonal, in worlds of its own (key + 1)
        batch = min(
            rep.eval_batch, terrain.NUM_CELLS * cells.shape[0] * replications
        )  # the map's: one compile
        own = transfer.own_cell_returns(
            player,
            jax.random.fold_in(key, 1),
            rep.genotypes,
            replications,
            rep.policy_params,
            batch_size=batch,
        )
        maps["own_policy"] = own
    if open_loop:
        maps["open_loop"] = transfer.transfer_map(
            player, key, rep.genotypes, replications, cells=cells, batch_size=rep.eval_batch
        )
    maps.update(
        genotypes=rep.genotypes,
        fitness=rep.fitness,
        prior_own=transfer.prior_mean(maps["policy"], "own", cells, own),
        prior_type=transfer.prior_mean(maps["policy"], "type", cells),
    )
    # numpy's stub lets a ** key reach savez's allow_pickle; the keys here are map names.
    np.savez(path, **maps)  # pyright: ignore[reportArgumentType]
    titles = {"policy": "with the run's policy", "open_loop": "TG alone (open loop)"}
    if full:  # the 80 x 80 picture
        report.plot_transfer(
            {titles[k]: maps[k] for k in titles if k in maps}, run / "transfer.png"
        )
    return maps


def study_cells(seed: int, cells_per_type: int) -> tuple[np.ndarray, np.ndarray | None]:
    """(the transfer map's cells, the unseen worlds' cells or None for all 80): per type,
    cells_per_type random cells each, the worlds' other than the map's where the type has
    enough (cells_per_type <= 10); for cells_per_type >= 20 the full map and every cell."""
    cells = transfer.map_cells(jax.random.key(seed + 50_000), cells_per_type)
    if cells_per_type >= terrain.NUM_VARIANTS:
        return cells, None
    return cells, transfer.map_cells(jax.random.key(seed + 60_000), cells_per_type, exclude=cells)


def adapt(
    run_dir,
    trials: int = 10,
    replications: int = transfer.MIN_REPLICATIONS,
    envs_per_cell: int = 1,
    prior: str = "own",
    kappa: float = ite.ITEConfig.kappa,
    alpha: float = ite.ITEConfig.alpha,
    lengthscale: float = ite.ITEConfig.lengthscale,
    seed: int = 0,
    recompute: bool = False,
    open_loop: bool = True,
    cells_per_type: int = terrain.NUM_VARIANTS,
    status=None,
) -> dict:
    """Runs the whole study on a finished run and writes its files; returns the summary.
    ``status(text)`` hears of each stage (a progress line)."""
    status = status or (lambda *a, **k: None)
    if trials <= 0 or replications <= 0 or envs_per_cell <= 0:
        raise ValueError(
            f"trials, replications and envs-per-cell must be > 0 (got {trials}, {replications}, "
            f"{envs_per_cell})"
        )
    if replications < transfer.MIN_REPLICATIONS:
        raise ValueError(
            f"replications {replications}: the GP noise is measured from the transfer map's "
            f"replications; allowed: >= {transfer.MIN_REPLICATIONS}"
        )
    if prior not in transfer.PRIORS:
        raise ValueError(f"unknown prior {prior!r}; allowed: {', '.join(transfer.PRIORS)}")
    run = Path(run_dir)
    rep = load_repertoire(run)  # a run without one is a one-line error before any progress
    player = transfer.Player(rep.env, rep.policy_fn)
    if cells_per_type <= 0:
        raise ValueError(f"cells-per-type must be > 0, got {cells_per_type}")
    map_cells, env_cells = study_cells(seed, cells_per_type)
    status(f"transfer map over {map_cells.shape[0]} cells (reused when it matches)")
    maps = load_or_make_maps(rep, player, run, replications, recompute, open_loop, map_cells)
    cfg = ite.ITEConfig(max_trials=trials, kappa=kappa, alpha=alpha, lengthscale=lengthscale)
    pmean = maps[f"prior_{prior}"]
    valid = rep.filled & np.isfinite(pmean)
    if trials > int(valid.sum()):
        raise ValueError(
            f"trials {trials}: a search never tries an elite twice; allowed: <= {int(valid.sum())} "
            "(the filled elites)"
        )
    amp, noise, floor = transfer.gp_scales(maps["policy"], np.nan_to_num(pmean), valid)
    params = ite.make_params(
        rep.genotypes, np.where(valid, pmean, floor), valid, amp, noise, floor, cfg
    )
    cells, envs = compare.unseen_envs(
        jax.random.key(seed + 30_000), envs_per_cell, env_cells
    )  # never the map's worlds
    choices = compare.fixed_choices(maps["policy"], valid, np.asarray(cells), maps["cells"])
    status(
        f"every elite in {cells.shape[0]} unseen worlds ({cells.shape[0] * terrain.NUM_CELLS} "
        "episodes: the trials' returns and the hindsight oracle)"
    )
    table = transfer.world_returns(
        player, rep.genotypes, envs, rep.policy_params, batch_size=rep.eval_batch
    )
    status(f"trial and error in {cells.shape[0]} unseen worlds, up to {trials} trials")
    out = compare.make_adaptation(cfg)(
        jax.random.key(seed + 40_000),
        params,
        jnp.asarray(table),
        jnp.asarray(np.stack([choices[k] for k in compare.FIXED])),
    )
    results = {k: np.asarray(v) for k, v in out.items()}
    types = np.asarray(cells) // terrain.NUM_VARIANTS
    pct = compare.percent_of_oracle(types, results)
    stops = compare.stop_rule(types, results)
    errors = compare.prior_error(types, table, np.where(valid, pmean, floor), valid)
    info = {
        "run": str(run),
        "envs": int(cells.shape[0]),
        "seed": seed,  # adapt's: it draws the cells and worlds (not the run's seed)
        "envs_per_cell": envs_per_cell,
        "map_cells": int(maps["cells"].shape[0]),
        "env_cells": terrain.NUM_CELLS if env_cells is None else int(env_cells.shape[0]),
        "prior": prior,
        "replications": int(maps["policy"].shape[-1]),
        "device": jax.devices()[0].device_kind,  # adaptation.md quotes it
        "machine": machine(),
        "mean_trials": float(results["ite_stop_trials"].mean()),
        "noise": noise,
        "alpha": alpha,
    }
    report.write_csv(pct, run / "adaptation.csv")
    (run / "adaptation.md").write_text(report.markdown(pct, info, stops=stops, errors=errors))
    report.plot_adaptation(pct, run / "adaptation.png")
    arrays = {"cells": np.asarray(cells), "world_returns": table, **results}
    np.savez(run / "adaptation.npz", **arrays)  # pyright: ignore[reportArgumentType]
    g = compare.goal(pct)
    summary = {
        "gp": {
            "amplitude": amp,
            "noise": noise,
            "floor": floor,
            "kappa": kappa,
            "alpha": alpha,
            "lengthscale": lengthscale,
        },
        **info,
        "goal": g,
        "stop_rule": stops,
        "prior_error": errors,
        "pct_of_hindsight": {
            t: {
                m: {
                    part: np.round(v, 1).tolist()
                    for part, v in zip(("point", "lower", "upper"), r[m], strict=True)
                }
                for m in compare.METHODS
            }
            | {"hindsight_median": r["hindsight_median"]}
            for t, r in pct.items()
        },
    }
    (run / "adaptation.json").write_text(json.dumps(summary, indent=2))
    return summary
