"""A killed run resumes: a damaged latest checkpoint is set aside with a message and the
one before is used (run_io keeps two); SIGKILL in the middle of saves leaves a directory
that restores. Small pytrees, no compiles."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import jax.numpy as jnp
import numpy as np
import pytest

from eetg_jax.run_io import RunDir

TEMPLATE = {"w": jnp.zeros((64, 8)), "n": jnp.zeros((), jnp.int32)}


def _state(i):
    return {"w": jnp.full((64, 8), float(i)), "n": jnp.asarray(i, jnp.int32)}


def _meta(i):
    return {"position": [0, i - 1], "rows": [{"chunk": c} for c in range(i)], "evaluations": 10 * i}


def _damage(step_dir):
    for dirpath, _, files in os.walk(step_dir):
        for f in files:
            with open(os.path.join(dirpath, f), "wb") as fh:
                fh.write(b"\0garbage")


def test_a_damaged_latest_checkpoint_falls_back_to_the_one_before(tmp_path, capsys):
    run = RunDir(tmp_path / "run")
    for i in (1, 2, 3):
        run.save(i, _state(i), _meta(i))
    assert sorted(run.ckpt.all_steps()) == [2, 3]  # the last two are kept
    _damage(tmp_path / "run" / "checkpoints" / "3")
    state, meta = RunDir(tmp_path / "run", resume=True).restore(TEMPLATE)
    assert int(state["n"]) == 2 and meta["evaluations"] == _meta(2)["evaluations"]
    err = capsys.readouterr().err
    assert "checkpoint 3" in err and "unusable" in err and "resuming from the one before" in err
    assert list(
        (tmp_path / "run" / "unusable_checkpoints").iterdir()
    )  # kept for a look, not deleted
    run2 = RunDir(tmp_path / "run", resume=True)
    run2.save(3, _state(3), _meta(3))  # the resumed run saves its next step where the bad one was
    assert int(run2.restore(TEMPLATE)[0]["n"]) == 3


def test_no_usable_checkpoint_is_a_clear_error(tmp_path):
    run = RunDir(tmp_path / "run")
    for i in (1, 2):
        run.save(i, _state(i), _meta(i))
    for i in (1, 2):
        _damage(tmp_path / "run" / "checkpoints" / str(i))
    with pytest.raises(ValueError, match="no usable checkpoint in .*start the run again"):
        RunDir(tmp_path / "run", resume=True).restore(TEMPLATE)


def test_sigkill_during_saves_leaves_a_restorable_run(tmp_path):
    script = textwrap.dedent(f"""
        import jax.numpy as jnp
        from eetg_jax.run_io import RunDir
        run = RunDir({str(tmp_path / "run")!r})
        i = 0
        while True:
            i += 1
            run.save(i, {{"w": jnp.full((64, 8), float(i)), "n": jnp.asarray(i, jnp.int32)}},
                     {{"position": [0, i - 1], "rows": [], "evaluations": i}})
            print(i, flush=True)
    """)
    proc = subprocess.Popen(
        [sys.executable, "-c", script],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    try:
        for _ in range(3):  # a few saves done, then killed at an arbitrary moment of the next
            proc.stdout.readline()
        time.sleep(np.random.default_rng().uniform(0.0, 0.05))
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    state, meta = RunDir(tmp_path / "run", resume=True).restore(TEMPLATE)
    assert int(state["n"]) == meta["evaluations"] >= 2
    np.testing.assert_array_equal(np.asarray(state["w"]), float(meta["evaluations"]))


# ------------------------------------------------------------------ a damaged history.csv
def _counting_phases(num_chunks=3):
    from eetg_jax.run_io import TG_OPTIMISATION, Phase

    def chunk(key, carry):
        n = carry["n"] + 1
        return {**carry, "n": n}, {"evaluations": 4, "qd/coverage": n / 10}

    return [Phase("count", TG_OPTIMISATION, num_chunks, lambda k, c: c, chunk, 4)]


def _damage_history(path, how):
    data = path.read_bytes()
    if how == "torn":  # a kill in the middle of the last line
        path.write_bytes(data[: len(data) - 7])
    elif how == "corrupt":  # a bad row before the last
        head, rest = data.split(b"\n", 1)
        path.write_bytes(head + b"\n\0\0garbage\n" + rest)
    else:
        path.unlink()


def test_read_history_drops_a_torn_last_line_and_keeps_every_whole_row(tmp_path):
    from eetg_jax.run_io import history_value, parse_history, run_phases

    run = RunDir(tmp_path / "run")
    run_phases(run, _counting_phases(), {"n": jnp.zeros((), jnp.int32)}, 0, False, False)
    path = tmp_path / "run" / "history.csv"
    rows, note = parse_history(path)
    assert note is None and [r["evaluations"] for r in rows] == [4.0, 8.0, 12.0]
    assert history_value(rows[-1], "coverage") == pytest.approx(0.3)  # qd/coverage
    _damage_history(path, "torn")
    rows, note = parse_history(path)
    assert len(rows) == 2 and "dropped a torn last line (line 4); 2 whole rows kept" in note
    _damage_history(path, "corrupt")
    with pytest.raises(ValueError, match=r"history.csv is damaged at line 2"):
        parse_history(path)
    path.unlink()
    with pytest.raises(FileNotFoundError, match="history.csv is missing"):
        parse_history(path)


@pytest.mark.parametrize("how", ["torn", "corrupt", "missing"])
def test_resume_rewrites_a_damaged_history_from_the_checkpoint(tmp_path, capsys, how):
    from eetg_jax.run_io import parse_history, read_history, run_phases

    template = {"n": jnp.zeros((), jnp.int32)}
    run = RunDir(tmp_path / "run")
    run_phases(run, _counting_phases(), template, 0, False, False, stop_after=2)  # killed
    path = tmp_path / "run" / "history.csv"
    before = path.read_bytes()
    _damage_history(path, how)
    rows = read_history(tmp_path / "run")  # the report's reader: the checkpoint's rows
    assert len(rows) == (1 if how == "torn" else 2)
    capsys.readouterr()
    carry, rows = run_phases(
        RunDir(tmp_path / "run", resume=True), _counting_phases(), template, 0, True, False
    )
    err = capsys.readouterr().err
    assert "rewrote it from the checkpoint (2 rows)" in err and str(path) in err
    whole, note = parse_history(path)
    assert int(carry["n"]) == 3 and note is None
    assert [r["evaluations"] for r in whole] == [r["evaluations"] for r in rows] == [4, 8, 12]
    kept = list((tmp_path / "run").glob("history.csv.damaged-*"))
    assert len(kept) == (0 if how == "missing" else 1)  # nothing already written is lost
    if how == "torn":
        assert before.startswith(kept[0].read_bytes())


def test_a_whole_history_is_left_alone_on_resume(tmp_path, capsys):
    from eetg_jax.run_io import run_phases

    template = {"n": jnp.zeros((), jnp.int32)}
    run_phases(
        RunDir(tmp_path / "run"), _counting_phases(), template, 0, False, False, stop_after=2
    )
    capsys.readouterr()
    run_phases(RunDir(tmp_path / "run", resume=True), _counting_phases(), template, 0, True, False)
    assert "history" not in capsys.readouterr().err
    assert not list((tmp_path / "run").glob("history.csv.damaged-*"))
