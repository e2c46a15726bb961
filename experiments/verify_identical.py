"""Checks that a change of the source tree leaves every number of every algorithm as it was.

Two modes:

  run: trains each of the seven algorithms of algorithms/registry.py at a tiny budget
  (0.25 s episodes, a few chunks per phase, one evaluation replication) into
  OUT/<algorithm>, under whichever eetg_jax is first on PYTHONPATH::

      PYTHONPATH=/tmp/old/src python experiments/verify_identical.py run /tmp/runs_old
      PYTHONPATH=$PWD/src python experiments/verify_identical.py run /tmp/runs_new

  compare: compares two such directories exactly (np.array_equal, NaN equal to NaN):
  history.csv values (old column names mapped to the new ones with run_io.upgrade_row
  when the tree running the comparison has it), summary.json (wall times aside),
  evaluation.npz arrays and every leaf of every checkpoint::

      PYTHONPATH=$PWD/src python experiments/verify_identical.py compare /tmp/runs_old /tmp/runs_new

  Columns, keys or arrays only the second directory has are listed, not compared.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import sys
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np

ALGORITHMS = (
    "eetg",
    "pmtg_enc",
    "pmtg_ind",
    "cmaes_pmtg_enc",
    "cmaes_pmtg_ind",
    "eetg_itr",
    "eetg_itr_policy",
)
TIMING_KEYS = {"wall_seconds", "episodes_per_second"}


def tiny_config(name: str, backend: str):
    """The small preset cut to a few chunks per phase (as tests/test_baselines.py)."""
    from eetg_jax import driver
    from eetg_jax.es import ars, cma_es

    cfg = driver.resolve_config(
        name, "small", overrides=("env.episode_seconds=0.25", f"env.backend={backend}")
    )
    tiny_ars = ars.ARSConfig(num_directions=2, top_directions=1)
    common = dict(ars=tiny_ars, ars_chunk=1, eval_replications=1, eval_batch=80)
    if name == "eetg":  # 40 random cells (init_fraction 0.5) + 3 chunks of 8; 3 ARS chunks
        me = dataclasses.replace(cfg.me, batch_size=8)
        return dataclasses.replace(
            cfg, me=me, me_chunk=1, tg_episodes=40 + 3 * 8, policy_episodes=3 * 4, **common
        )
    if name.startswith("eetg_itr"):  # 8 random + 2 iterations x 2 chunks of 8; 2 x 2 ARS
        me = dataclasses.replace(cfg.me, batch_size=8)
        return dataclasses.replace(
            cfg, me=me, me_chunk=1, tg_episodes=8 + 4 * 8, policy_episodes=4 * 4, **common
        )
    if name == "pmtg_enc":
        return dataclasses.replace(cfg, tg_episodes=0, policy_episodes=3 * 4, **common)
    if name == "pmtg_ind":  # one iteration of 80 cells x 4 rollouts per chunk
        return dataclasses.replace(cfg, tg_episodes=0, policy_episodes=2 * 320, **common)
    cma = cma_es.CMAConfig(population_size=4 if "enc" in name else 3, cells_per_candidate=2)
    if name == "cmaes_pmtg_enc":  # 3 generations x 4 candidates x 2 cells
        return dataclasses.replace(
            cfg, cma=cma, cma_chunk=1, tg_episodes=3 * 8, policy_episodes=3 * 4, **common
        )
    # cmaes_pmtg_ind: 2 generations x 80 cells x 3 candidates; 2 ARS chunks of 320
    return dataclasses.replace(
        cfg, cma=cma, cma_chunk=1, tg_episodes=2 * 240, policy_episodes=2 * 320, **common
    )


def run_all(out: Path, names: list[str], backend: str) -> None:
    import eetg_jax
    from eetg_jax import driver
    from eetg_jax.utils import enable_compile_cache

    enable_compile_cache(os.environ.get("EETG_COMPILE_CACHE_DIR", "/tmp/verify_identical_cache"))
    print(f"eetg_jax from {eetg_jax.__file__}", flush=True)
    for name in names:
        cfg = tiny_config(name, backend)
        driver.run_algorithm(name, cfg, str(out / name), progress=False)
        print(f"{name}: done", flush=True)


# ------------------------------------------------------------------ comparison
def _upgrade():
    try:
        from eetg_jax.run_io import upgrade_row
    except ImportError:  # a tree from before the metric keys were namespaced
        return lambda row: dict(row)
    return upgrade_row


def _same(a, b) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return set(a) == set(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def _rows(path: Path) -> list[dict]:
    with open(path / "history.csv", newline="") as f:
        return list(csv.DictReader(f))


def compare_history(a: Path, b: Path, upgrade, notes: list[str]) -> list[str]:
    ra, rb = [upgrade(r) for r in _rows(a)], [upgrade(r) for r in _rows(b)]
    if len(ra) != len(rb):
        return [f"history.csv: {len(ra)} rows against {len(rb)}"]
    errors = []
    only_b = sorted(set(rb[0]) - set(ra[0])) if rb else []
    if only_b:
        notes.append(f"history.csv: new columns {', '.join(only_b)}")
    for i, (x, y) in enumerate(zip(ra, rb, strict=True)):
        for k in sorted(set(x) - TIMING_KEYS):
            if k not in y:
                errors.append(f"history.csv row {i}: column {k} missing")
            elif x[k] != y[k]:  # csv writes floats with repr: exact round trip
                errors.append(f"history.csv row {i} {k}: {x[k]} != {y[k]}")
    return errors


def _summary(path: Path, upgrade) -> dict:
    s = json.loads((path / "summary.json").read_text())
    for k in TIMING_KEYS:
        s.pop(k, None)
    for k in ("final", "map_elites"):
        if k in s:
            s[k] = {c: v for c, v in upgrade(s[k]).items() if c not in TIMING_KEYS}
    return s


def compare_summary(a: Path, b: Path, upgrade, notes: list[str]) -> list[str]:
    sa, sb = _summary(a, upgrade), _summary(b, upgrade)
    errors = []
    for k in sorted(set(sa) | set(sb)):
        if k not in sb:
            errors.append(f"summary.json: key {k} missing")
        elif k not in sa:
            notes.append(f"summary.json: new key {k}")
        elif isinstance(sa[k], dict) and isinstance(sb[k], dict):
            extra = sorted(set(sb[k]) - set(sa[k]))
            if extra:
                notes.append(f"summary.json[{k}]: new keys {', '.join(extra)}")
            bad = [c for c in sa[k] if c not in sb[k] or not _same(sa[k][c], sb[k][c])]
            errors += [f"summary.json[{k}][{c}]: {sa[k][c]} != {sb[k].get(c)}" for c in bad]
        elif not _same(sa[k], sb[k]):
            errors.append(f"summary.json[{k}] differs")
    return errors


def compare_npz(a: Path, b: Path, notes: list[str]) -> list[str]:
    da, db = np.load(a / "evaluation.npz"), np.load(b / "evaluation.npz")
    extra = sorted(set(db.files) - set(da.files))
    if extra:
        notes.append(f"evaluation.npz: new arrays {', '.join(extra)}")
    return [
        f"evaluation.npz[{k}] differs"
        for k in da.files
        if k not in db.files or not np.array_equal(da[k], db[k], equal_nan=True)
    ]


def _leaves(tree, prefix: str = "") -> dict[str, np.ndarray]:
    if isinstance(tree, dict):
        out = {}
        for k, v in tree.items():
            out.update(_leaves(v, f"{prefix}/{k}"))
        return out
    if isinstance(tree, (list, tuple)):
        out = {}
        for i, v in enumerate(tree):
            out.update(_leaves(v, f"{prefix}/{i}"))
        return out
    return {prefix: np.asarray(tree)}


def _checkpoints(path: Path) -> dict[int, tuple[dict, dict]]:
    import orbax.checkpoint as ocp

    out = {}
    root = path / "checkpoints"
    for step_dir in sorted(p for p in root.iterdir() if p.name.isdigit()):
        state = ocp.StandardCheckpointer().restore(step_dir / "state")
        meta = json.loads((step_dir / "meta" / "metadata").read_text())
        out[int(step_dir.name)] = (_leaves(state), meta)
    return out


def _meta_rows(meta: dict, upgrade) -> list[dict]:
    return [{c: v for c, v in upgrade(r).items() if c not in TIMING_KEYS} for r in meta["rows"]]


def compare_checkpoints(a: Path, b: Path, upgrade) -> tuple[list[str], int]:
    ca, cb = _checkpoints(a), _checkpoints(b)
    if set(ca) != set(cb):
        return [f"checkpoint steps {sorted(ca)} against {sorted(cb)}"], 0
    errors, leaves = [], 0
    for step, (la, ma) in ca.items():
        lb, mb = cb[step]
        if set(la) != set(lb):
            errors.append(f"checkpoint {step}: leaves {sorted(set(la) ^ set(lb))} differ in name")
        for k in sorted(set(la) & set(lb)):
            leaves += 1
            if la[k].dtype != lb[k].dtype or not np.array_equal(la[k], lb[k], equal_nan=True):
                errors.append(f"checkpoint {step} leaf {k} differs")
        ra, rb = _meta_rows(ma, upgrade), _meta_rows(mb, upgrade)
        if len(ra) != len(rb) or not all(
            _same(x, {c: y.get(c) for c in x}) for x, y in zip(ra, rb, strict=True)
        ):
            errors.append(f"checkpoint {step}: metadata rows differ")
        if ma["position"] != mb["position"] or ma["evaluations"] != mb["evaluations"]:
            errors.append(f"checkpoint {step}: position / evaluations differ")
    return errors, leaves


def compare_all(a_root: Path, b_root: Path, names: list[str]) -> bool:
    upgrade = _upgrade()
    ok = True
    for name in names:
        a, b = a_root / name, b_root / name
        notes: list[str] = []
        errors = compare_history(a, b, upgrade, notes)
        errors += compare_summary(a, b, upgrade, notes)
        errors += compare_npz(a, b, notes)
        ck_errors, leaves = compare_checkpoints(a, b, upgrade)
        errors += ck_errors
        rows = len(_rows(a))
        verdict = "IDENTICAL" if not errors else f"DIFFERENT ({len(errors)})"
        print(f"{name}: {verdict}: {rows} history rows, {leaves} checkpoint leaves, evaluation.npz")
        for line in errors[:20] + [f"  note: {n}" for n in notes]:
            print(f"  {line}")
        ok &= not errors
    return ok


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="mode", required=True)
    r = sub.add_parser("run", help="train the tiny runs into OUT/<algorithm>")
    r.add_argument("out", type=Path)
    r.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=ALGORITHMS)
    r.add_argument("--backend", default="mjx", choices=("mjx", "c"))
    c = sub.add_parser("compare", help="compare two directories written by run")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    c.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=ALGORITHMS)
    args = p.parse_args(argv)
    if args.mode == "run":
        run_all(args.out, args.algorithms, args.backend)
        return 0
    return 0 if compare_all(args.a, args.b, args.algorithms) else 1


if __name__ == "__main__":
    sys.exit(main())
