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
