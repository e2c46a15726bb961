"""EETG gives the numbers it gave when the reference was written (refactors must not
change them).

tests/data/eetg_tiny_reference.json holds the history rows and the final elite fitnesses
of a tiny EETG run (MuJoCo C backend: no MJX compile, so the test stays cheap). First
written by the code of commit 797f97c (before the rebuild into stages, typed run states and
one CLI package); rewritten for the corrected (column) contact, for the 10 / 20 solver
(docs/choices.md, "Contact"), and for the observation clip at +-5 (es/ars.py, OBS_CLIP: the
ARS rows from the first policy rollout under a learned normaliser on; the MAP-Elites rows
and the elites unchanged) (the commit is in the file's "commit" field), with::

    PYTHONPATH=<that tree>/src python tests/test_reference_numbers.py

Its rows keep the column names of that code; run_io.upgrade_row maps them to today's,
so the test also checks the mapping that lets old run directories be read. The run is
compiled as users compile it, in a subprocess without the suite's -O0 (conftest.py), which
rounds differently (measured: up to 5e-5 relative after a few chunks).

The tolerance is relative 1e-3 (``REL_TOL``): the reference was written on one CPU, and
XLA compiles for the CPU it runs on (vector width, FMA). Capped at AVX or SSE4.2
(``XLA_FLAGS=--xla_cpu_max_isa=AVX``, a CPU without AVX2/FMA) this run differs from the
reference by up to 1.4e-4 relative (ars/sigma_r, a spread of returns; qd/type_mean_3 4.5e-5;
2026-12-17, AMD EPYC with AVX2). A refactor that changes keys, order or physics moves
these numbers by far more than 1e-3.
"""

import csv
import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from eetg_jax import driver
from eetg_jax.es import ars

REFERENCE = Path(__file__).parent / "data" / "eetg_tiny_reference.json"
TIMING = {"wall_seconds"}
REL_TOL = 1e-3  # another x86 CPU rounds like another compile: see the module docstring


def tiny_config():
    cfg = driver.resolve_config(
        "eetg", "small", overrides=("env.episode_seconds=0.25", "env.backend=c")
    )
    me = dataclasses.replace(cfg.me, batch_size=8, init_fraction=0.1)
    return dataclasses.replace(
        cfg,
        me=me,
        me_chunk=1,
        tg_episodes=8 + 3 * 8,  # 8 random cells + 3 chunks of 8
        ars=ars.ARSConfig(num_directions=2, top_directions=1, step_size=0.005, noise_std=0.005),
        ars_chunk=1,
        policy_episodes=3 * 4,  # 3 chunks of one iteration
        fixed_eval_every=1,  # the reference logs the fixed set after every chunk
    )


def _history(run_dir: Path) -> list[dict]:
    """history.csv rows as written (floats; None where a row has no such metric; phase
    as text), wall times aside."""
    with open(run_dir / "history.csv", newline="") as f:
        return [
            {
                k: v if k == "phase" else (float(v) if v != "" else None)
                for k, v in r.items()
                if k not in TIMING
            }
            for r in csv.DictReader(f)
        ]


def numbers(run_dir: Path, **kw) -> dict:
    """The history rows and the final elite fitnesses (None for an empty cell) of a
    tiny run trained (or resumed) into run_dir."""
    out = driver.run_algorithm(
        "eetg", tiny_config(), str(run_dir), progress=False, evaluate=False, **kw
    )
    return {"rows": _history(run_dir), "elite_fitness": out.get("elite_fitness")}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The tiny run in this process (the suite's compile flags)."""
    return numbers(tmp_path_factory.mktemp("reference") / "run")


SUITE_ONLY_FLAGS = ("--xla_backend_optimization_level", "--xla_llvm_disable_expensive_passes")


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    """The tiny run compiled as a user's is: a subprocess without conftest.py's flags."""
    out = tmp_path_factory.mktemp("reference") / "numbers.json"
    flags = [
        f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(SUITE_ONLY_FLAGS)
    ]
    proc = subprocess.run(
        [sys.executable, __file__, "--numbers", str(out)],
        env={**os.environ, "XLA_FLAGS": " ".join(flags)},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(out.read_text())


def _close(a, b) -> bool:
    if a is None or b is None:
        return a is b
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    if math.isinf(a) or math.isinf(b):
        return a == b
    return math.isclose(a, b, rel_tol=REL_TOL, abs_tol=1e-6)


@pytest.mark.slow  # a tiny EETG run: about a minute
def test_eetg_tiny_run_matches_the_reference(reference_run):
    from eetg_jax.run_io import upgrade_row

    ref = json.loads(REFERENCE.read_text())
    got = reference_run
    assert len(got["rows"]) == len(ref["rows"])
    for i, (old, new) in enumerate(zip(ref["rows"], got["rows"], strict=True)):
        old = upgrade_row(old)
        missing = sorted(set(old) - set(new))
        assert not missing, f"row {i}: columns {missing} not logged any more"
        bad = {k: (old[k], new[k]) for k in old if not _close(old[k], new[k])}
        assert not bad, f"row {i} differs from the reference: {bad}"
    assert len(got["elite_fitness"]) == len(ref["elite_fitness"])
    bad = [
        (c, a, b)
        for c, (a, b) in enumerate(zip(ref["elite_fitness"], got["elite_fitness"], strict=True))
        if not _close(a, b)
    ]
    assert not bad, f"elite fitnesses differ (cell, reference, now): {bad}"


NEW_COLUMNS = {"nan_episodes"}  # logged since the NaN sentinel (env.nan_return) went


def _without_new(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in NEW_COLUMNS} for r in rows]


def _old_name(key: str) -> str:
    """The name a run written before the namespaced keys gives a metric."""
    for prefix in ("qd/", "ars/", "cma/"):
        if key.startswith(prefix):
            return key[len(prefix) :]
    return key


def _make_old(run_dir: Path) -> None:
    """Rewrites a run directory as the code before the namespaced keys and the NaN
    return wrote it: the history.csv header, the rows kept in every checkpoint's
    metadata, and config.json's env.nan_return (a retired key)."""
    cfg = json.loads((run_dir / "config.json").read_text())
    cfg["env"]["nan_return"] = -1000.0
    (run_dir / "config.json").write_text(json.dumps(cfg))
    with open(run_dir / "history.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    with open(run_dir / "history.csv", "w", newline="") as f:
        old = [_old_name(k) for k in rows[0] if k not in NEW_COLUMNS]
        w = csv.DictWriter(f, fieldnames=old)
        w.writeheader()
        w.writerows([{_old_name(k): v for k, v in r.items() if k not in NEW_COLUMNS} for r in rows])
    for meta_file in (run_dir / "checkpoints").glob("*/meta/metadata"):
        meta = json.loads(meta_file.read_text())
        meta["rows"] = [
            {_old_name(k): v for k, v in r.items() if k not in NEW_COLUMNS} for r in meta["rows"]
        ]
        meta_file.write_text(json.dumps(meta))


@pytest.mark.slow  # a tiny EETG run: about a minute
def test_an_old_run_is_read_and_resumed_without_loss(tiny_run, tmp_path):
    """A run killed after 4 of its 6 chunks, with the old metric names and config keys on
    disk: it reads in today's names, and --resume keeps its 4 rows and ends as an
    uninterrupted run."""
    from eetg_jax.run_io import read_history

    d = tmp_path / "old"
    assert numbers(d, stop_after=4)["elite_fitness"] is None  # stopped: no summary yet
    _make_old(d)
    old_header = (d / "history.csv").read_text().splitlines()[0].split(",")
    assert "qd_score" in old_header and "mean_return" in old_header
    read = read_history(d)
    assert len(read) == 4 and read[0]["qd/qd_score"] != "" and read[3]["ars/mean_return"] != ""
    got = numbers(d, resume=True)
    header = (d / "history.csv").read_text().splitlines()[0].split(",")
    assert "qd/qd_score" in header and "qd_score" not in header
    # The 4 old rows kept (without the column they never had), the 2 new ones appended;
    # bitwise: one process, the same programs, resumed from the checkpoint (run_io.py).
    assert [r["nan_episodes"] for r in got["rows"]] == [None] * 4 + [0.0] * 2
    assert _without_new(got["rows"]) == _without_new(tiny_run["rows"])
    assert got["elite_fitness"] == tiny_run["elite_fitness"]


if __name__ == "__main__":
    # `python tests/test_reference_numbers.py [COMMIT]` writes the reference (run it under
    # the tree it records); `--numbers PATH` writes this tree's numbers there (the test).
    import tempfile

    from eetg_jax.utils import enable_compile_cache

    enable_compile_cache()
    with tempfile.TemporaryDirectory() as d:
        data = numbers(Path(d) / "run")
    if sys.argv[1:2] == ["--numbers"]:
        Path(sys.argv[2]).write_text(json.dumps(data))
        sys.exit(0)
    REFERENCE.parent.mkdir(exist_ok=True)
    REFERENCE.write_text(json.dumps({"commit": sys.argv[1] if len(sys.argv) > 1 else "", **data}))
    print(f"wrote {REFERENCE}: {len(data['rows'])} rows")
