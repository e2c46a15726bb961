"""ARS settings on a fixed repertoire: can any make the small preset's policy beat the elite
TGs alone on every type (docs/choices.md, "ARS settings at the small budget")? The ARS phase
of a finished EETG run is rerun from its start with other `ars.*` / `policy.*` /
`policy_episodes` settings, on the same repertoire, and evaluated as `evaluate` does (80
cells x the run's replications, policy vs the elite TGs alone on the same noise draws).

    python experiments/ars_small_sweep.py runs/eetg-small-s0 base "" \
        step2 "ars.step_size=0.0025" dirs8 "ars.num_directions=8,ars.top_directions=4"

Variant ARS seeds: `seed=N` in a variant's overrides changes the ARS keys only (the
repertoire is the run's). The run directory is read, never written. One JSON line per
variant on stdout (per-type medians, policy and TG alone).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import jax
import numpy as np

from eetg_jax import config as cfgmod
from eetg_jax import driver
from eetg_jax.algorithms import eetg
from eetg_jax.evaluation import per_type_means, per_type_medians
from eetg_jax.run_io import phase_keys
from eetg_jax.utils import enable_compile_cache, machine


def main(argv: list[str]) -> None:
    enable_compile_cache()
    run, pairs = argv[0], argv[1:]
    name, base_cfg = driver.load_run_config(run)
    assert name == "eetg", name
    base_pieces = eetg.build(base_cfg)
    state = driver.restore_state(run, base_cfg, base_pieces, name)
    tg = eetg.deploy(base_cfg, base_pieces, state, base_cfg.eval_replications, False, True)
    # the machine on the first line: the physics, and ars_seconds, depend on it
    print(json.dumps({"variant": "tg_alone", **_summary(tg), "machine": machine()}), flush=True)
    for label, sets in zip(pairs[::2], pairs[1::2], strict=True):
        cfg = cfgmod.apply_overrides(base_cfg, [s for s in sets.split(",") if s])
        pieces = eetg.build(cfg)
        ars_phase = eetg.make_phases(cfg, pieces)[1]
        # run_phases' keys for phase 1, so "base" reproduces the run's own ARS phase.
        key_p, key_start = phase_keys(cfg.seed, 1)
        carry = ars_phase.start(key_start, state)
        t0, means = time.time(), []
        for c in range(ars_phase.num_chunks):
            carry, row = ars_phase.chunk(jax.random.fold_in(key_p, c), carry)
            means.append(round(float(row["ars/mean_return"]), 3))
        carry = jax.block_until_ready(carry)
        wall = time.time() - t0
        # The run's own evaluation seed: the same noise draws as the TGs alone above.
        same_draws = dataclasses.replace(cfg, seed=base_cfg.seed)
        dep = eetg.deploy(same_draws, pieces, carry, base_cfg.eval_replications, True, True)
        out = {"variant": label, "sets": sets, "ars_seconds": round(wall, 1), "curve": means}
        print(json.dumps({**out, **_summary(dep), "tg_alone": _summary(tg)["median"]}), flush=True)


def _summary(dep: dict) -> dict:
    r = np.where(np.isfinite(dep["returns"]), dep["returns"], 0.0)
    return {
        "median": {k: round(v, 2) for k, v in per_type_medians(r).items()},
        "all": round(float(np.median(r)), 2),
        "fall_rate": {k: round(v, 2) for k, v in per_type_means(dep["fell"]).items()},
    }


if __name__ == "__main__":
    main(sys.argv[1:])
