"""Every bad input gets one clear line and exit status 2 before anything compiles or is
written: each case runs the CLI in-process in a scratch directory and checks the message,
that no traceback leaked, and that no file was created or touched."""

import contextlib
import dataclasses
import io
import json
import os

import jax
import pytest

from eetg_jax import cli
from eetg_jax.config import EnvConfig, to_dict


def _eetg_config() -> dict:
    from eetg_jax import driver

    return {
        "algorithm": "eetg",
        **json.loads(json.dumps(to_dict(driver.resolve_config("eetg", "small")))),
    }


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    """A directory with run directories in several states of damage."""
    root = tmp_path_factory.mktemp("bad_inputs")
    (root / "afile").write_text("x")
    (root / "empty").mkdir()
    for name, text in {
        "corrupt": "{not json",
        "notobject": "[1, 2]",
        "wrongalg": '{"algorithm": "nope"}',
        "badvalue": json.dumps({"algorithm": "eetg", "me": {"batch_size": -4}}),
        "nockpt": json.dumps(_eetg_config()),
        "badhistory": json.dumps(_eetg_config()),
    }.items():
        (root / name).mkdir()
        (root / name / "config.json").write_text(text)
    # a history.csv damaged before its last line, and no checkpoint that holds its rows
    (root / "badhistory" / "history.csv").write_text(
        "phase,chunk,evaluations\n\0garbage\nars,1,8\n"
    )
    return root


def _tree(root):
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for n in dirnames + filenames:
            st = os.stat(os.path.join(dirpath, n))
            out[os.path.relpath(os.path.join(dirpath, n), root)] = (st.st_size, st.st_mtime_ns)
    return out


T = "{T}"
CASES = [
    # rollout: --seconds, --env, --tg, --seed, --set
    (["rollout", "--seconds", "0"], "--seconds: 0 out of range"),
    (["rollout", "--seconds", "-2"], "--seconds: -2 out of range"),
    (["rollout", "--seconds", "1e9"], "--seconds: 1e9 out of range"),
    (["rollout", "--seconds", "nan"], "--seconds: nan out of range"),
    (["rollout", "--seconds", "abc"], "--seconds: 'abc' is not a number"),
    (["rollout", "--env", "lava:3"], "unknown environment type 'lava'"),
    (["rollout", "--env", "stairs:20"], "bad cell index '20' for stairs"),
    (["rollout", "--env", "slope=90"], "slope=90.0 out of range"),
    (["rollout", "--env", "slope"], "bad environment spec 'slope'"),
    (["rollout", "--tg", "swing=0.2"], "swing=0.2 out of range"),
    (["rollout", "--tg", "swing=0.01,swing=0.02"], "names swing twice"),
    (["rollout", "--tg", "gait=gallop"], "unknown gait 'gallop'"),
    (["rollout", "--tg", "speed=1"], "unknown TG parameter 'speed'"),
    (["rollout", "--tg", "lift=high"], "lift='high' is not a number"),
    (["rollout", "--seed", "-1"], "--seed: -1 out of range"),
    (["rollout", "--set", "solver_iterations=-1"], "env.solver_iterations=-1 out of range"),
    (["rollout", "--set", "ls_iterations=-3"], "env.ls_iterations=-3 out of range"),
    (["rollout", "--set", "max_contact_points=21"], "env.max_contact_points=21 out of range"),
    (["rollout", "--set", "substeps=2.5"], "substeps=2.5 is not an integer"),
    (["rollout", "--set", "kp=5"], "kp=5 must be a list"),
    (["rollout", "--set", "kp=[1,-2,3]"], "env.kp=(1.0, -2.0, 3.0) out of range"),
    (["rollout", "--set", "backend=gpu"], "unknown env.backend 'gpu'"),
    (["rollout", "--set", "reward.target_vx=0"], "env.reward.target_vx=0.0 out of range"),
    (["rollout", "--set", "reward.form=square"], "reward.form 'square' is not allowed"),
    (["rollout", "--set", "env_encoding=maybe"], "env_encoding must be true/false"),
    (["rollout", "--set", "solver_iterations"], "is not KEY=VALUE"),
    (["rollout", "--set", "reward.speed=1"], "unknown config key 'reward.speed'"),
    # terrain
    (["terrain"], "give --png and/or --npz"),
    (["terrain", "--png", "t.bmpx"], "--png: 't.bmpx': unknown file type"),
    (["terrain", "--npz", "t.txt"], "--npz: 't.txt': unknown file type"),
    (["terrain", "--npz", "nodir/t.npz"], "does not exist"),
    (["terrain", "--png", "t.png", "--env", "beam=9"], "beam=9.0 out of range"),
    # render
    (["render", "--out", "walk.avi"], "--out: 'walk.avi': unknown file type"),
    (["render", "--width", "0"], "--width: 0 out of range"),
    (["render", "--height", "100000"], "--height: 100000 out of range"),
    (["render", "--fps", "0"], "--fps: 0 out of range"),
    (["render", "--no-policy"], "--no-policy needs --run"),
    (["render", "--run", f"{T}/empty"], "is not a run directory (no config.json)"),
    (["render", "--run", f"{T}/missing"], "does not exist"),
    (["render", "--out", f"{T}/empty"], "unknown file type"),
    (["render", "--seconds", "0.001"], "episode length 0.001 s"),
    # bench
    (["bench", "--repeats", "-1"], "--repeats: -1 out of range"),
    (["bench", "--repeats", "0"], "--repeats: 0 out of range"),
    (["bench", "--batch-sizes", "0,16"], "give positive integers"),
    (["bench", "--batch-sizes", "a"], "not a comma-separated list of integers"),
    (["bench", "--backends", "cuda"], "--backends 'cuda'"),
    (["bench", "--backends", ""], "--backends ''"),
    (["bench", "--rollouts", "both"], "--rollouts 'both'"),
    (["bench", "--tg", "swing=1"], "swing=1.0 out of range"),
    (["bench", "--c-env", "ice:1"], "unknown environment type 'ice'"),
    (["bench", "--fall-tol", "-0.1"], "--fall-tol: -0.1 out of range"),
    (["bench", "--seconds", "0"], "--seconds: 0 out of range"),
    (["bench", "--json", "out.txt"], "--json: 'out.txt': unknown file type"),
    (["bench", "--set", "solver_iterations=-1"], "env.solver_iterations=-1 out of range"),
    # eetg
    (["eetg", "--config", "huge"], "unknown config 'huge'"),
    (["eetg", "--budget-scale", "0"], "--budget-scale: 0 out of range"),
    (["eetg", "--budget-scale", "-1"], "--budget-scale: -1 out of range"),
    (["eetg", "--max-minutes", "0"], "--max-minutes: 0 out of range"),
    (["eetg", "--seed", "x"], "--seed: 'x' is not an integer"),
    (["eetg", "--set", "me.batch_size=-4"], "me.batch_size=-4 out of range"),
    (["eetg", "--set", "me.batch_size=0"], "me.batch_size=0 out of range"),
    (["eetg", "--set", "me.batch_size=2.5"], "me.batch_size=2.5 is not an integer"),
    (["eetg", "--set", "me.p_same_type=1.5"], "me.p_same_type=1.5 out of range"),
    (["eetg", "--set", "me.iso_sigma=-1"], "me.iso_sigma=-1.0 out of range"),
    (["eetg", "--set", "ars.step_size=0"], "ars.step_size=0.0 out of range"),
    (["eetg", "--set", "ars.num_directions=0"], "ars.num_directions=0 out of range"),
    (
        ["eetg", "--set", "ars.top_directions=9999"],
        "top_directions=9999 must be in 1..num_directions",
    ),
    (["eetg", "--set", "env.episode_seconds=0"], "episode length 0.0 s"),
    (["eetg", "--set", "env.episode_seconds=1e9"], "episode length 1000000000.0 s"),
    (["eetg", "--set", "env.solver_iterations=-1"], "env.solver_iterations=-1 out of range"),
    (["eetg", "--set", "policy.hidden=[0]"], "policy.hidden=(0,) out of range"),
    (["eetg", "--set", "tg_episodes=-5"], "tg_episodes=-5 out of range"),
    (["eetg", "--set", "tg_episodes=10"], "tg_episodes=10 holds no MAP-Elites generation"),
    (["eetg", "--set", "me_chunk=0"], "me_chunk=0 out of range"),
    (["eetg", "--set", "num_devices=0"], "num_devices=0 out of range"),
    (["eetg", "--set", "eval_replications=0"], "eval_replications=0 out of range"),
    (["eetg", "--set", "me.batch=3"], "unknown config key 'me.batch'"),
    (["eetg", "--run-dir", f"{T}/afile"], "is an existing file, not a directory"),
    (["eetg", "--run-dir", f"{T}/afile/run"], "is a file, not a directory"),
    (["eetg", "--run-dir", f"{T}/nockpt"], "already exists; use --resume"),
    (["eetg", "--resume", "--run-dir", f"{T}/nockpt"], "no checkpoint to resume"),
    # baselines
    (["baselines", "--algos", ""], "--algos '' names no algorithm"),
    (["baselines", "--algos", ","], "--algos ',' names no algorithm"),
    (["baselines", "--algos", "eetg,ppo"], "unknown algorithm(s) ppo"),
    (["baselines", "--algos", "eetg,eetg"], "names an algorithm twice"),
    (["baselines", "--runs-root", f"{T}/afile"], "is a file, not a directory"),
    (["baselines", "--algos", "pmtg_enc", "--set", "tg=swing=9"], "swing=9.0 out of range"),
    (
        ["baselines", "--algos", "cmaes_pmtg_enc", "--set", "cma.population_size=1"],
        "cma.population_size=1 out of range",
    ),
    (["baselines", "--algos", "eetg_itr", "--set", "iterations=0"], "iterations=0 out of range"),
    # evaluate
    (["evaluate", f"{T}/missing"], "does not exist or is not a directory"),
    (["evaluate", f"{T}/afile"], "does not exist or is not a directory"),
    (["evaluate", f"{T}/empty"], "is not a run directory (no config.json)"),
    (["evaluate", f"{T}/corrupt"], "corrupt/config.json is damaged (not JSON"),
    (["evaluate", f"{T}/notobject"], "notobject/config.json is damaged (not a JSON object)"),
    (["evaluate", f"{T}/wrongalg"], "algorithm 'nope' is not one of"),
    (
        ["evaluate", f"{T}/badvalue"],
        "is not a valid eetg configuration: config key me.batch_size=-4",
    ),
    (["evaluate", f"{T}/nockpt", "--replications", "0"], "--replications: 0 out of range"),
    (["evaluate", f"{T}/nockpt", "--num-devices", "-1"], "--num-devices: -1 out of range"),
    (["evaluate", f"{T}/nockpt", "--backend", "gpu"], "invalid choice: 'gpu'"),
    # table
    (["table", "--runs-root", f"{T}/missing"], "is not a directory"),
    (["table", "--runs-root", f"{T}/empty"], "no finished runs"),
    (
        ["table", "--results", f"{T}/afile", "--runs-root", f"{T}/empty"],
        "is a file, not a directory",
    ),
    (["table", "--replications", "-2"], "--replications: -2 out of range"),
    (
        ["table", "--runs-root", f"{T}/empty", "--set", "env.solver_iterations=-1"],
        "env.solver_iterations=-1",
    ),
    # adapt
    (["adapt", f"{T}/missing"], "does not exist or is not a directory"),
    (["adapt", f"{T}/empty"], "is not a run directory"),
    (["adapt", f"{T}/nockpt", "--trials", "0"], "--trials: 0 out of range"),
    (["adapt", f"{T}/nockpt", "--alpha", "2"], "--alpha: 2 out of range"),
    (["adapt", f"{T}/nockpt", "--lengthscale", "0"], "--lengthscale: 0 out of range"),
    (["adapt", f"{T}/nockpt", "--prior", "best"], "invalid choice: 'best'"),
    (["adapt", f"{T}/nockpt"], "no finished repertoire"),
    # report
    (["report", f"{T}/missing"], "does not exist or is not a directory"),
    (["report", f"{T}/empty"], "is not a run directory (no config.json)"),
    (["report", f"{T}/corrupt"], "corrupt/config.json is damaged (not JSON"),
    (["report", f"{T}/nockpt", "--width", "0"], "--width: 0 out of range"),
    (["report", f"{T}/nockpt", "--width", "161"], "H.264 needs even sizes"),
    (["report", f"{T}/nockpt", "--seconds", "0"], "--seconds: 0 out of range"),
    (["report", f"{T}/nockpt", "--every", "0"], "--every: 0 out of range"),
    (["report", f"{T}/nockpt", "--clips-per-type", "21"], "--clips-per-type: 21 out of range"),
    (
        ["report", f"{T}/badhistory", "--no-video"],
        "badhistory/history.csv is damaged at line 2, and no checkpoint holds its rows",
    ),
    (["fly"], "unknown command 'fly'"),
]


def test_at_least_50_distinct_bad_inputs_over_every_command():
    assert len({tuple(a) for a, _ in CASES}) == len(CASES) >= 50
    assert {a[0] for a, _ in CASES} >= set(cli.COMMANDS)


@pytest.mark.parametrize("argv,msg", CASES, ids=[" ".join(a)[:60] for a, _ in CASES])
def test_bad_input_is_one_clear_line_and_writes_nothing(scratch, monkeypatch, argv, msg):
    monkeypatch.chdir(scratch)  # default outputs (rollout.mp4, runs/, results/) would land here
    monkeypatch.setenv(
        "EETG_COMPILE_CACHE_DIR",
        str(jax.config.jax_compilation_cache_dir or scratch.parent / "cache"),
    )
    argv = [a.replace(T, str(scratch)) for a in argv]
    before = _tree(scratch)
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            code = cli.main(argv)
        except SystemExit as e:
            code = e.code
    err = err.getvalue()
    assert code == 2, (code, err)
    assert "Traceback" not in err + out.getvalue()
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert msg in lines[0], lines[0]
    assert _tree(scratch) == before, "a bad input wrote or touched a file"


def test_configs_check_ranges_for_api_users_too():
    from eetg_jax.es.ars import ARSConfig
    from eetg_jax.qd import MEConfig

    for make in (
        lambda: EnvConfig(episode_seconds=0.0),
        lambda: EnvConfig(solver_iterations=-1),
        lambda: MEConfig(batch_size=-4),
        lambda: ARSConfig(noise_std=float("nan")),
        lambda: dataclasses.replace(EnvConfig(), kd=(1.0, -1.0, 1.0)),
    ):
        with pytest.raises(ValueError, match="out of range|episode length"):
            make()
