"""Run directories, orbax checkpoints, history.csv and the progress line (driver side).

A run is a list of phases, each a number of jitted chunks ``chunk(key, carry) -> (carry,
row)``. The key of chunk c of phase p is ``fold_in(fold_in(key(seed), p), c)``, so a run
resumed from the checkpoint after any chunk ends exactly where an uninterrupted run ends.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from eetg_jax import multihost
from eetg_jax.utils import StatusLine, bar

TG_OPTIMISATION = "tg_optimisation"
POLICY_OPTIMISATION = "policy_optimisation"
PHASE_KINDS = (TG_OPTIMISATION, POLICY_OPTIMISATION)

# Metric keys are namespaced by the component that logs them: qd/ (MAP-Elites), ars/
# (ARS), cma/ (CMA-ES); phase, chunk, evaluations, nan_episodes (the chunk's episodes
# whose simulation produced NaN) and wall_seconds are the run's own.
HISTORY_COLUMNS = [
    "phase",
    "chunk",
    "evaluations",
    "nan_episodes",
    "qd/qd_score",
    "qd/coverage",
    "qd/max_fitness",
    "ars/mean_return",
    "ars/max_return",
    "wall_seconds",
]
BEST_KEYS = ("qd/max_fitness", "ars/max_return", "cma/max_return")  # the progress line's best

# Runs written before the keys were namespaced (history.csv, checkpoint rows,
# summary.json) name them without a prefix; upgrade_row maps them on read. mean_return,
# max_return were logged by both ARS and CMA-ES: the phase says which.
_OLD_QD_KEYS = (
    "qd_score",
    "coverage",
    "max_fitness",
    "mean_fitness",
    "num_filled",
    "total_evaluations",
    "generation",
    "failed_evaluations",
    "batch_max_fitness",
    "type_mean_0",
    "type_mean_1",
    "type_mean_2",
    "type_mean_3",
)
_OLD_ARS_KEYS = ("sigma_r", "update_norm", "num_nan_directions", "num_selected")
OLD_KEYS = {
    **{k: f"qd/{k}" for k in _OLD_QD_KEYS},
    **{k: f"ars/{k}" for k in _OLD_ARS_KEYS},
    "std": "cma/std",
}
CMA_PHASE = "cma_es"  # the one phase whose mean_return / max_return were CMA-ES's


def upgrade_row(row: dict) -> dict:
    """A history row (or summary entry) with old metric names mapped to today's; rows
    already in today's names come back unchanged (a copy). Values are kept as they are."""
    returns = "cma/" if row.get("phase") == CMA_PHASE else "ars/"
    out = {}
    for k, v in row.items():
        if k in OLD_KEYS:
            k = OLD_KEYS[k]
        elif k in ("mean_return", "max_return"):
            k = returns + k
        elif k.startswith("extras/"):
            k = "qd/" + k
        out[k] = v
    return out


def read_summary(run_path: str | os.PathLike) -> dict:
    """A run's summary.json, its "final" and "map_elites" rows in today's metric names."""
    summary = json.loads((Path(run_path) / "summary.json").read_text())
    for k in ("final", "map_elites"):
        if isinstance(summary.get(k), dict):
            summary[k] = upgrade_row(summary[k])
    return summary


@dataclasses.dataclass(frozen=True)
class Phase:
    """One phase of a run.

    Attributes:
      name: e.g. "map_elites", "ars" (the history's ``phase`` column).
      kind: TG_OPTIMISATION or POLICY_OPTIMISATION: which budget of Table I it spends.
      num_chunks: chunks to run.
      start: ``start(key, carry) -> carry`` run once before the first chunk (e.g.
        me_init, or ARS initialised from the repertoire).
      chunk: ``chunk(key, carry) -> (carry, row)``; row is a dict of scalars with at
        least "evaluations" (episodes this chunk).
      chunk_evaluations: episodes spent by one chunk.
      start_evaluations: episodes spent by ``start``.
      after_chunk: ``after_chunk(c, carry) -> columns`` added to chunk ``c``'s row and
        timed with it (the fixed evaluation; it changes nothing of the run), or None.
    """

    name: str
    kind: str
    num_chunks: int
    start: Callable[[jax.Array, Any], Any]
    chunk: Callable[[jax.Array, Any], tuple[Any, dict]]
    chunk_evaluations: int
    start_evaluations: int = 0
    after_chunk: Callable[[int, Any], dict] | None = None

    def __post_init__(self):
        if self.kind not in PHASE_KINDS:
            raise ValueError(f"phase kind {self.kind!r}; allowed: {', '.join(PHASE_KINDS)}")

    @property
    def planned_evaluations(self) -> int:
        return self.start_evaluations + self.num_chunks * self.chunk_evaluations


def _scalar(v) -> float | str:
    a = np.asarray(v)
    if a.size != 1:
        return ""
    f = float(a.reshape(()))
    return "" if math.isnan(f) else f


class RunDir:
    """runs/<name>/: config.json, history.csv, summary.json, checkpoints/, plots.

    In a multi-process run only process 0 touches the directory (``multihost``): it
    checks and creates it, writes every file and checkpoint and reads the checkpoint on
    resume, which it hands to the others (``restore``), so the other processes need the
    directory neither shared nor at all. Opening, ``save`` and ``restore`` are then
    collectives: every process calls them, in the same order; an error of process 0's
    (a directory that exists, no checkpoint) is raised on every process.
    """

    def __init__(self, path: str | os.PathLike, resume: bool = False):
        self.path = Path(path).resolve()
        self.lead = multihost.is_lead()
        self.ckpt = None
        multihost.lead_value(lambda: self._open(resume))
        if self.lead:
            many = multihost.process_count() > 1
            # Several processes: the manager is process 0's alone (no barrier with the others).
            # One process: orbax's default options (CheckpointManagerOptions' own default).
            procs = (
                ocp.options.MultiprocessingOptions(primary_host=0, active_processes={0})
                if many
                else ocp.options.MultiprocessingOptions()
            )
            self.ckpt = ocp.CheckpointManager(
                self.path / "checkpoints",
                options=ocp.CheckpointManagerOptions(
                    max_to_keep=2, create=True, multiprocessing_options=procs
                ),
            )

    def _open(self, resume: bool) -> None:
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(
                f"run directory {self.path} is an existing file, not a directory; give a new one"
            )
        if self.path.exists() and any(self.path.iterdir()) and not resume:
            raise FileExistsError(
                f"run directory {self.path} already exists; "
                "use --resume to continue it or --run-dir for a new one"
            )
        if resume and not (self.path / "checkpoints").exists():
            raise FileNotFoundError(f"no checkpoint to resume in {self.path / 'checkpoints'}")
        self.path.mkdir(parents=True, exist_ok=True)

    def write_json(self, name: str, obj: dict) -> None:
        if not self.lead:
            return
        tmp = self.path / (name + ".tmp")
        tmp.write_text(json.dumps(obj, indent=2, default=_json_default))
        tmp.replace(self.path / name)  # never leaves a half-written file behind

    def write_history(self, rows: list[dict]) -> None:
        if not self.lead:
            return
        cols = HISTORY_COLUMNS + sorted({k for r in rows for k in r} - set(HISTORY_COLUMNS))
        tmp = self.path / "history.csv.tmp"
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols, restval="")
            w.writeheader()
            w.writerows(rows)
        tmp.replace(self.path / "history.csv")

    def repair_history(self, rows: list[dict]) -> None:
        """On resume: a history.csv that is missing, torn or corrupt is rewritten from
        the checkpoint's rows (the damaged file is kept beside it), with a note on stderr."""
        if not self.lead:
            return
        path = self.path / "history.csv"
        try:
            note = parse_history(path)[1]
        except (FileNotFoundError, ValueError) as e:
            note = str(e)
        if note is None:
            return
        if path.exists():
            aside = path.with_name(f"history.csv.damaged-{time.strftime('%Y%m%d-%H%M%S')}")
            path.replace(aside)
            note += f"; the damaged file is kept as {aside.name}"
        self.write_history(rows)
        sys.stderr.write(f"warning: {note}; rewrote it from the checkpoint ({len(rows)} rows)\n")

    def save(self, step: int, carry: Any, meta: dict) -> None:
        if multihost.process_count() > 1:
            carry = _host_tree(carry)  # process 0's orbax saves host arrays only
        if self.ckpt is None:
            return
        self.ckpt.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(carry), meta=ocp.args.JsonSave(meta)
            ),
        )
        self.ckpt.wait_until_finished()

    def restore(self, template: Any) -> tuple[Any, dict] | None:
        """(state, meta) of the newest checkpoint that restores, or None when there is
        none. A checkpoint that fails (a run killed while saving it, damaged files) is
        moved to ``unusable_checkpoints/`` with a message on stderr, and the one before
        it is used (the manager keeps two); ValueError when none restores. Several
        processes: process 0 restores, every process gets its state and meta."""
        if multihost.process_count() == 1:
            return self._restore(template)
        found: list = []

        def lead():
            out = self._restore(_host_zeros(template), host=True)
            found.append(out)
            return None if out is None else out[1]

        meta = multihost.lead_value(lead)
        if meta is None:
            return None
        paths, treedef = jax.tree_util.tree_flatten_with_path(template)
        saved = found[0][0] if found else _host_zeros(template)
        leaves = multihost.broadcast([_at(saved, _names(p)) for p, _ in paths])
        state = jax.tree_util.tree_unflatten(treedef, leaves)
        return jax.tree.map(_as_fresh, state, template), meta

    def _restore(self, template: Any, host: bool = False) -> tuple[Any, dict] | None:
        """``restore`` of this process (``host``: into host arrays by field name, as
        ``_host_zeros`` lays them out, not made fresh)."""
        assert self.ckpt is not None, "process 0 restores"
        steps = sorted(self.ckpt.all_steps(), reverse=True)
        if not steps:
            return None
        abstract = jax.tree.map(_abstract, template)
        args = ocp.args.Composite(
            state=ocp.args.StandardRestore(abstract), meta=ocp.args.JsonRestore()
        )
        for step in steps:
            try:
                out = self.ckpt.restore(step, args=args)
                if not isinstance(out["meta"], dict):
                    raise ValueError("its metadata is not a JSON object")
            except Exception as e:  # orbax raises many types for damaged files
                reason = str(e).splitlines()[0][:200] if str(e) else type(e).__name__
                self._set_aside(step)
                sys.stderr.write(
                    f"warning: checkpoint {step} in {self.path / 'checkpoints'} "
                    f"is unusable ({reason}); "
                    f"moved to unusable_checkpoints/, "
                    + ("resuming from the one before\n" if step != steps[-1] else "none left\n")
                )
                continue
            # Outside the try: only a damaged checkpoint is set aside.
            if host:
                return out["state"], out["meta"]
            return jax.tree.map(_as_fresh, out["state"], template), out["meta"]
        raise ValueError(
            f"no usable checkpoint in {self.path / 'checkpoints'} (the damaged ones are in "
            f"{self.path / 'unusable_checkpoints'}); start the run again without --resume "
            "in a new --run-dir"
        )

    def _set_aside(self, step: int) -> None:
        assert self.ckpt is not None, "process 0 sets checkpoints aside"
        aside = self.path / "unusable_checkpoints"
        aside.mkdir(exist_ok=True)
        src = self.path / "checkpoints" / str(step)
        if src.exists():
            src.replace(aside / f"{step}-{time.strftime('%Y%m%d-%H%M%S')}")
        self.ckpt.reload()


def _abstract(leaf: Any) -> Any:
    """What orbax restores a leaf as: a host array for a host leaf (process 0 of a
    multi-process run, whose orbax reads host arrays only), else an array's shape."""
    if isinstance(leaf, np.ndarray):
        return leaf
    return ocp.utils.to_shape_dtype_struct(leaf)


def _names(path) -> tuple[str, ...]:
    """A key path's names, as orbax names a checkpoint's entries (field, key, index)."""
    return tuple(
        str(next(getattr(k, a) for a in ("name", "key", "idx") if hasattr(k, a))) for k in path
    )


def _nested(paths_leaves) -> dict:
    out: dict = {}
    for path, leaf in paths_leaves:
        *head, last = _names(path)
        d = out
        for h in head:
            d = d.setdefault(h, {})
        d[last] = leaf
    return out


def _at(d: dict, names: tuple[str, ...]) -> Any:
    for n in names:
        d = d[n]
    return d


def _host_tree(tree: Any) -> dict:
    """The state as host arrays in a nested dict by field name: the checkpoint layout of
    the state itself (so one-process and multi-process runs resume each other's), but
    plain numpy (brax's UInt64 would turn numpy fields back into device arrays). A
    collective (``multihost.to_host``)."""
    paths, _ = jax.tree_util.tree_flatten_with_path(tree)
    host = multihost.to_host([leaf for _, leaf in paths])
    return _nested(zip([p for p, _ in paths], host, strict=True))


def _host_zeros(tree: Any) -> dict:
    """``_host_tree``'s form with zeros: what process 0 restores into."""
    paths, _ = jax.tree_util.tree_flatten_with_path(tree)
    return _nested(
        (p, np.zeros(np.shape(a), a.dtype) if hasattr(a, "dtype") else a) for p, a in paths
    )


def parse_history(path: str | os.PathLike) -> tuple[list[dict], str | None]:
    """(rows, note) of a history.csv: numbers as floats, "" for empty cells, metric names
    in today's form whenever the run was written (``upgrade_row``).

    The note is None for a whole file, or says that a torn last line (a run killed while
    writing it) was dropped; every whole row is kept. FileNotFoundError when missing,
    ValueError naming the file for anything else (no header, a bad row before the last).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError(f"{path} is damaged (not text)") from None
    lines = list(csv.reader(text.splitlines()))
    header = lines[0] if lines else []
    if "phase" not in header or "evaluations" not in header:
        raise ValueError(f"{path} is damaged (no header with phase and evaluations)")
    rows, note = [], None
    for i, fields in enumerate(lines[1:], start=2):
        row = _history_row(header, fields)
        last = i == len(lines)
        if row is None or (last and not text.endswith("\n")):
            if not last:
                raise ValueError(f"{path} is damaged at line {i}")
            note = f"{path}: dropped a torn last line (line {i}); {len(rows)} whole rows kept"
            break
        rows.append(upgrade_row(row))
    return rows, note


def read_history(run_path: str | os.PathLike) -> list[dict]:
    """A run's history rows in today's metric names, for reading (report, tables), never
    writing: history.csv, a torn
    last line dropped (note on stderr); a damaged or missing file falls back on the newest
    checkpoint's rows (note on stderr). [] when the run has neither; ValueError naming
    the file when it is damaged and no checkpoint holds the rows."""
    path = Path(run_path) / "history.csv"
    try:
        rows, note = parse_history(path)
    except (FileNotFoundError, ValueError) as e:
        rows, note = None, str(e)
    if rows is not None:
        if note:
            sys.stderr.write(f"warning: {note}\n")
        return rows
    ckpt_dir = path.parent / "checkpoints"
    if ckpt_dir.is_dir():
        mgr = ocp.CheckpointManager(
            ckpt_dir.resolve(), options=ocp.CheckpointManagerOptions(create=False, read_only=True)
        )
        for step in sorted(mgr.all_steps(), reverse=True):
            try:
                meta = mgr.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
                ckpt_rows = [upgrade_row(r) for r in meta["meta"]["rows"]]
            except Exception:  # a damaged checkpoint (orbax raises many types): the one before
                continue
            sys.stderr.write(
                f"warning: {note}; using the {len(ckpt_rows)} rows of checkpoint {step} "
                "(train with --resume to rewrite history.csv)\n"
            )
            return ckpt_rows
    if path.exists():
        raise ValueError(f"{note}, and no checkpoint holds its rows; train the run again")
    return []


def _history_row(header: list[str], fields: list[str]) -> dict | None:
    """One parsed row, or None when it is not whole (wrong width, bad number)."""
    if len(fields) != len(header):
        return None
    row: dict[str, Any] = {}
    for k, v in zip(header, fields, strict=True):
        if k == "phase":
            if not v:
                return None
            row[k] = v
            continue
        try:
            row[k] = float(v) if v != "" else ""
        except ValueError:
            return None
    return row if row.get("evaluations", "") != "" else None


def history_value(row: dict, name: str, default: Any = "") -> Any:
    """Column ``name`` of a history row, bare (``coverage``) or namespaced (``qd/coverage``,
    ``ars/mean_return``, ``cma/...``): runs of either naming read the same."""
    for k, v in row.items():  # the bare column may be there but empty (HISTORY_COLUMNS)
        if (k == name or ("/" in k and k.rpartition("/")[2] == name)) and v not in ("", None):
            return v
    return default


def _json_default(o):
    if isinstance(o, (np.ndarray, jax.Array)):
        return np.asarray(o).tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o)}")


class Progress:
    """One status line on stderr: phase, evaluations / budget, evals/s, current best
    (utils.StatusLine: off under --quiet)."""

    def __init__(self, total: int, enabled: bool = True):
        self.total, self.line = total, StatusLine(enabled)
        self.enabled = self.line.enabled

    def update(self, phase: str, done: int, rate: float, best: float, nan: int = 0) -> None:
        self.line.show(
            f"{bar(done, self.total)} {phase:<11} {done:>9}/{self.total} episodes  "
            f"{rate:8.1f} ep/s  best {best:8.3f}" + (f"  {nan} NaN this chunk" if nan else "")
        )

    def close(self) -> None:
        self.line.close()


def _as_fresh(restored: Any, template: Any) -> Any:
    """A restored leaf in the form of the fresh run's leaf. Orbax hands back arrays
    committed to a device and strongly typed, while a fresh run's state is uncommitted and
    partly weakly typed, and jit keys its compiled programs on both: without this a
    resumed run compiled every chunk function again, twice (the first chunk's inputs are
    partly committed, its outputs all), and missed the persistent compile cache."""
    if not isinstance(template, jax.Array) or template.committed:  # e.g. replicated params
        return restored
    if jnp.issubdtype(template.dtype, jax.dtypes.prng_key):
        data = jnp.asarray(np.asarray(jax.random.key_data(restored)))
        return jax.random.wrap_key_data(data, impl=jax.random.key_impl(template))
    value = np.asarray(restored)
    return template.at[...].set(value) if template.weak_type else jnp.asarray(value)


def phase_keys(seed: int, p_idx: int) -> tuple[jax.Array, jax.Array]:
    """(phase ``p_idx``'s key, its ``start``'s key) as ``run_phases`` derives them from the
    run's seed; chunk ``c`` takes ``fold_in(phase key, c)``. Scripts that rerun a phase
    (experiments/ars_*.py) take them from here to reproduce the run's own draws."""
    key_p = jax.random.fold_in(jax.random.key(seed), p_idx)
    return key_p, jax.random.fold_in(key_p, 1_000_000)


def run_phases(
    run: RunDir,
    phases: list[Phase],
    carry: Any,
    seed: int,
    resume: bool,
    progress: bool = True,
    stop_after: int | None = None,
    max_seconds: float | None = None,
) -> tuple[Any, list[dict]]:
    """Runs (or resumes) the phases, checkpointing after every chunk.

    Args:
      carry: the full state template (every phase's state), also the initial state.
      stop_after: stop after this many chunks in this call (tests use it to simulate
        a killed run).
      max_seconds: stop cleanly at the last chunk boundary before this many seconds of
        this call (the checkpoint of that chunk is already saved): the next call continues
        with ``resume`` and ends where an uninterrupted run ends. A chunk is not started
        when the longest chunk so far would overrun the limit.

    Returns:
      (final carry, history rows).
    """
    pos, rows, evals = (0, -1), [], 0
    if resume:
        restored = run.restore(carry)
        if restored is not None:
            carry, meta = restored
            pos, evals = tuple(meta["position"]), meta["evaluations"]
            # Rows of a run from before the namespaced keys: the next history.csv (written
            # whole, then renamed over the old one) carries every row in today's names.
            rows = [upgrade_row(r) for r in meta["rows"]]
            run.repair_history(rows)
    total = sum(p.planned_evaluations for p in phases)
    bar = Progress(total, progress and multihost.is_lead())
    done_now, t_call, longest = 0, time.time(), 0.0
    for p_idx, phase in enumerate(phases):
        if p_idx < pos[0]:
            continue
        key_p, key_start = phase_keys(seed, p_idx)
        first = pos[1] + 1 if p_idx == pos[0] else 0
        if first == 0:
            carry = phase.start(key_start, carry)
            evals += phase.start_evaluations
        for c in range(first, phase.num_chunks):
            t0 = time.time()
            carry, row = phase.chunk(jax.random.fold_in(key_p, c), carry)
            if phase.after_chunk is not None:
                row = {**row, **phase.after_chunk(c, carry)}
            row = {k: _scalar(v) for k, v in jax.device_get(row).items()}
            chunk_evals = int(row["evaluations"])
            evals += chunk_evals
            dt = time.time() - t0
            row.update(phase=phase.name, chunk=c, evaluations=evals, wall_seconds=round(dt, 3))
            rows.append(row)
            run.save(len(rows), carry, {"position": [p_idx, c], "rows": rows, "evaluations": evals})
            run.write_history(rows)
            best = next((row[k] for k in BEST_KEYS if row.get(k, "") != ""), "")
            bar.update(
                phase.name,
                evals,
                chunk_evals / max(dt, 1e-9),
                float(best) if best != "" else float("nan"),
                int(row.get("nan_episodes") or 0),
            )
            done_now += 1
            longest = max(longest, dt)
            spent = time.time() - t_call + longest
            # Several processes stop at one chunk: process 0's clock decides for all.
            out_of_time = max_seconds is not None and multihost.lead_value(
                lambda spent=spent: spent > max_seconds
            )
            if (stop_after is not None and done_now >= stop_after) or out_of_time:
                bar.close()
                return carry, rows
    bar.close()
    return carry, rows
