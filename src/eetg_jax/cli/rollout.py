"""``rollout``: one TG episode in one environment, as a table or one JSON object."""

from __future__ import annotations

import json
import time

import numpy as np

from eetg_jax.cli.common import (
    Parser,
    add_world_args,
    check_world_args,
    env_from_args,
    single_world,
)


def main(argv):
    p = Parser(prog="eetg_jax rollout", description="Run one open-loop TG episode.")
    add_world_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    check_world_args(args)
    import jax

    from eetg_jax import rollout as R

    x, tasks, keys, cells = single_world(args)
    env = env_from_args(args)
    t0 = time.time()
    res = jax.tree.map(np.asarray, R.make_rollout(env)(x, tasks, keys, cells))
    out = {
        "env": args.env,
        "param": float(tasks.param[0]),
        "tg": args.tg,
        "return": float(res.ret[0]),
        "distance_x": float(res.distance_x[0]),
        "mean_vx": float(res.mean_vx[0]),
        "fell": bool(res.fell[0]),
        "nan": bool(res.nan[0]),
        "steps": int(res.steps[0]),
        "seconds": float(res.steps[0] * env.config.ctrl_dt),
        "reward_terms": {k: float(v[0]) for k, v in res.terms.items()},
        "wall_seconds": round(time.time() - t0, 3),
    }
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:>14}: {v}")
