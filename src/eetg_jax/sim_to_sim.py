"""Sim-to-sim re-evaluation: a finished run's final TG(s) / policy(ies) re-scored under
other physics (e.g. MuJoCo C with a converged solver), beside the run's own evaluation.

``python -m eetg_jax evaluate RUN_DIR --backend c --set env.solver_iterations=50`` (and
the same flags on ``table``). The re-evaluation uses the run's deployment protocol and
key (so the same cells, noise draws and replications as its own evaluation); it writes
``evaluation-<tag>.{npz,json}`` and a ``sim_to_sim`` entry in summary.json with both
per-type medians and the gap (re-evaluated - original) per type.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np

from eetg_jax import config as cfgmod
from eetg_jax.envs.a1 import terrain
from eetg_jax.evaluation import per_type_medians
from eetg_jax.utils import machine


def tag_of(backend: str | None, overrides: list[str]) -> str:
    """A file-name-safe tag naming the re-evaluation's settings, e.g. c-solver_iterations50."""
    parts = ([backend] if backend else []) + [o.removeprefix("env.") for o in overrides]
    return re.sub(r"[^A-Za-z0-9_.-]+", "", "-".join(p.replace("=", "") for p in parts)) or "default"


SOLVER_KEYS = ("env.solver_iterations", "env.ls_iterations")


def settings(backend: str | None, overrides: list[str]) -> list[str]:
    """The dotted overrides of the run config: backend first, then ``--set`` items. Another
    engine re-scores at its own solver (config.ENGINE_SOLVER: a GPU run trained MJX at
    6 / 12 is re-scored in C at 10 / 20) unless ``--set`` names one."""
    if not backend:
        return list(overrides)
    named = {o.split("=", 1)[0] for o in overrides}
    own = [f"{k}=0" for k in SOLVER_KEYS if k not in named]
    return [f"env.backend={backend}", *own, *overrides]


def gaps(original: dict[str, float], other: dict[str, float]) -> dict[str, float]:
    return {t: other[t] - original[t] for t in terrain.ENV_TYPES}


def reevaluate(
    run_path, backend: str | None, overrides: list[str], replications: int | None = None
) -> dict:
    """Re-scores a run under ``backend`` / ``overrides``; returns (and stores in
    summary.json under "sim_to_sim"[tag]) both per-type medians and their gap."""
    from eetg_jax import driver

    run_path = Path(run_path)
    name, saved = driver.load_run_config(run_path)
    sets = settings(backend, overrides)
    cfg = cfgmod.apply_overrides(saved, sets)
    if cfg.env.backend == "c" and cfg.num_devices > 1:
        # MuJoCo C runs on CPU threads, not devices: a run trained on several devices is
        # re-scored in C on one (its checkpoint restores there, as evaluate_run allows).
        cfg = dataclasses.replace(cfg, num_devices=1)
    if not (run_path / "evaluation.npz").exists():
        driver.evaluate_run(run_path, replications)
    base = np.load(run_path / "evaluation.npz")
    reps = replications or int(base["returns"].shape[1])
    tag = tag_of(backend, overrides)
    driver.evaluate_run(run_path, reps, cfg=cfg, tag=f"-{tag}")
    new = np.load(run_path / f"evaluation-{tag}.npz")
    out = {
        "settings": sets,
        "replications": reps,
        # where the re-scoring ran: often not the machine that trained (summary.json's own)
        "machine": machine(),
        "median_return": per_type_medians(base["returns"]),
        "median_return_reevaluated": per_type_medians(new["returns"]),
    }
    out["gap"] = gaps(out["median_return"], out["median_return_reevaluated"])
    if "tg_only" in base and "tg_only" in new:
        out["median_return_tg_only"] = per_type_medians(base["tg_only"])
        out["median_return_tg_only_reevaluated"] = per_type_medians(new["tg_only"])
        out["gap_tg_only"] = gaps(
            out["median_return_tg_only"], out["median_return_tg_only_reevaluated"]
        )
    summary_path = run_path / "summary.json"
    if summary_path.exists():
        summary = json.loads(summary_path.read_text())
        summary.setdefault("sim_to_sim", {})[tag] = out
        summary_path.write_text(json.dumps(summary, indent=2))
    return {"tag": tag, **out}
