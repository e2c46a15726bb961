"""The command line: JSON contract, reproducibility and clear errors."""

import dataclasses
import json

import numpy as np
import pytest

from eetg_jax import cli


def _run(capsys, argv):
    try:
        code = cli.main(argv)
    except SystemExit as e:  # argparse's errors
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.slow
def test_rollout_json_contract_and_reproducible(capsys):
    argv = [
        "rollout",
        "--env",
        "slope:10",
        "--tg",
        "swing=0.08,turn=0,lift=0.05,y=0,gait=trot",
        "--seconds",
        "1",
        "--json",
    ]
    code, out, _ = _run(capsys, argv)
    assert code == 0
    a = json.loads(out)
    for k in ("return", "distance_x", "mean_vx", "fell", "steps", "seconds"):
        assert k in a
    assert a["steps"] == 60 and a["seconds"] == pytest.approx(1.0) and not a["fell"]
    _, out2, _ = _run(capsys, argv)
    b = json.loads(out2)
    assert (a["return"], a["distance_x"]) == (b["return"], b["distance_x"])


def test_terrain_npz_contract(capsys, tmp_path):
    path = tmp_path / "t.npz"
    code, _, _ = _run(
        capsys,
        ["terrain", "--env", "slope=5.0", "--npz", str(path), "--png", str(tmp_path / "t.png")],
    )
    assert code == 0 and (tmp_path / "t.png").stat().st_size > 1000
    z = np.load(path)
    assert z["heights"].shape == (z["x"].size, z["y"].size)
    np.testing.assert_allclose(z["start"], [0.0, 0.0])
    far = z["x"] > 1.0
    slope = np.polyfit(z["x"][far], z["heights"][far, z["y"].size // 2], 1)[0]
    assert np.rad2deg(np.arctan(slope)) == pytest.approx(5.0, abs=0.05)


@pytest.mark.parametrize(
    "argv,msg",
    [
        (
            ["rollout", "--env", "lava:3"],
            "unknown environment type 'lava'; allowed: slope, stairs, uneven, beam",
        ),
        (["rollout", "--env", "stairs:20"], "bad cell index '20' for stairs; allowed: 0..19"),
        (["rollout", "--tg", "swing=0.2"], "swing=0.2 out of range [0, 0.08]"),
        (["rollout", "--tg", "gait=gallop"], "unknown gait 'gallop'"),
        (["rollout", "--set", "reward.speed=1"], "unknown config key 'reward.speed'"),
        (["eetg", "--config", "huge"], "unknown config 'huge'; allowed: small, paper"),
        (["eetg", "--set", "me.batch=3"], "unknown config key 'me.batch'"),
        (["eetg", "--resume", "--run-dir", "/nonexistent/run"], "no checkpoint to resume"),
        (["fly"], "unknown command 'fly'"),
    ],
)
def test_bad_input_gets_a_clear_error(capsys, argv, msg):
    code, _, err = _run(capsys, argv)
    assert code == 2 and msg in err, err


@pytest.mark.parametrize("command", sorted(cli.COMMANDS))
def test_every_command_has_help(capsys, command):
    with pytest.raises(SystemExit) as exc:
        cli.main([command, "--help"])
    assert exc.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_a_tg_budget_without_one_generation_is_an_error(tmp_path):
    from eetg_jax import driver
    from eetg_jax.algorithms import base
    from eetg_jax.envs.a1.terrain import NUM_CELLS

    tg_eps = base.scaled_budget("eetg", 0.004)[0]  # 1536
    me = base.GRID_PAPER["me"]  # 8 initial cells, batches of 4096
    with pytest.raises(
        ValueError,
        match=rf"tg_episodes={tg_eps} holds no MAP-Elites generation: it needs at least "
        rf"{me.num_init_cells(NUM_CELLS)} initial cells \+ me.batch_size={me.batch_size}",
    ):
        driver.resolve_config("eetg", "paper", budget_scale=0.004)
    batch = 128
    cfg = driver.resolve_config(
        "eetg", "paper", budget_scale=0.004, overrides=(f"me.batch_size={batch}",)
    )
    # 11 generations fit; whole chunks of me_chunk (4) never go over the budget.
    generations = (tg_eps - me.num_init_cells(NUM_CELLS)) // batch
    assert generations >= cfg.me_chunk
    assert cfg.me_plan() == (generations // cfg.me_chunk, cfg.me_chunk)
    bad = dataclasses.replace(cfg, tg_episodes=100)
    with pytest.raises(ValueError, match="tg_episodes=100 holds no MAP-Elites generation"):
        driver.run_algorithm("eetg", bad, str(tmp_path / "run"), progress=False)
    assert not (tmp_path / "run").exists()


def test_quiet_prints_nothing_on_stdout(capsys, tmp_path):
    argv = ["terrain", "--env", "stairs:3", "--npz"]
    code, out, err = _run(capsys, argv + [str(tmp_path / "a.npz")])
    assert code == 0 and out.startswith("wrote ")
    code, out, err = _run(capsys, argv + [str(tmp_path / "b.npz"), "--quiet"])
    assert code == 0 and out == "" and (tmp_path / "b.npz").exists()  # the result is written
    code, out, err = _run(capsys, argv + [str(tmp_path / "c.txt"), "-q"])
    assert code == 2 and out == "" and err.startswith("error: ")  # errors still say so
    print("back")
    assert capsys.readouterr().out == "back\n"  # stdout is the real one again afterwards


def test_progress_line_and_its_quiet_off_switch(capsys, tmp_path):
    """The shared progress line (utils.Stages) on a cheap long command, off with --quiet."""
    from eetg_jax import driver
    from eetg_jax.config import to_dict

    run = tmp_path / "run"
    run.mkdir()
    cfg = {"algorithm": "eetg", **to_dict(driver.resolve_config("eetg", "small"))}
    (run / "config.json").write_text(json.dumps(cfg))
    code, out, err = _run(capsys, ["report", str(run), "--no-video"])
    assert code == 0 and "\rreport: writing report.html" in err
    assert json.loads(out)["clips"] == 0
    code, out, err = _run(capsys, ["report", str(run), "--no-video", "--quiet"])
    assert code == 0 and out == "" and err == ""


def test_make_eetg_typed_again_reuses_resumes_or_names_what_differs(capsys, tmp_path):
    """`make eetg` passes --reuse: a finished run of the same options is kept, a killed one
    resumes, another configuration in the directory is a one-line error; --seed names
    another directory (--print-run-dir, what the Makefile asks)."""
    from eetg_jax import config as cfgmod
    from eetg_jax import driver
    from eetg_jax.cli.eetg import reuse

    cfg = driver.resolve_config("eetg", "small", 0)
    run = tmp_path / "run"
    assert reuse(str(run), cfg) == "new"
    run.mkdir()
    saved = {"algorithm": "eetg", **json.loads(json.dumps(cfgmod.to_dict(cfg)))}
    (run / "config.json").write_text(json.dumps(saved))
    assert reuse(str(run), cfg) == "resume"
    (run / "summary.json").write_text("{}")
    assert reuse(str(run), cfg) == "finished"
    code, out, _ = _run(capsys, ["eetg", "--run-dir", str(run), "--reuse"])
    assert code == 0 and "reused (nothing to train)" in out
    with pytest.raises(ValueError, match=r"--reuse with a configuration .* in: seed; .*--seed 1"):
        reuse(str(run), driver.resolve_config("eetg", "small", 1))
    code, _, err = _run(capsys, ["eetg", "--run-dir", str(run), "--reuse", "--seed", "1"])
    assert (
        code == 2 and err.startswith("error: --reuse with a configuration") and err.count("\n") == 1
    )
    for argv, want in (
        ([], "runs/eetg-small-s0"),
        (["--seed", "1"], "runs/eetg-small-s1"),
        (["--budget-scale", "0.0002"], "runs/eetg-small-x0.0002-s0"),  # baselines' name
    ):
        assert _run(capsys, ["eetg", "--print-run-dir", *argv])[1] == want + "\n"


def test_print_run_dir_prints_the_directory_alone_in_a_fresh_process():
    """What the Makefile reads: one line, the run directory (MJX's "Failed to import
    warp" lines once reached stdout here and became part of the directory's name)."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "eetg_jax", "eetg", "--print-run-dir", "--seed", "3"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert out == "runs/eetg-small-s3\n"


def _finished_run(root, dirname, name, seed=0, scale=None, overrides=()):
    """A finished run directory as eetg / baselines leave it (config, summary, evaluation),
    nothing trained."""
    from eetg_jax import driver
    from eetg_jax.config import to_dict

    run = root / dirname
    run.mkdir(parents=True)
    cfg = driver.resolve_config(name, "small", seed, scale, tuple(overrides))
    (run / "config.json").write_text(json.dumps({"algorithm": name, **to_dict(cfg)}))
    (run / "summary.json").write_text(json.dumps({"algorithm": name, "episodes": {}}))
    np.savez(run / "evaluation.npz", returns=np.ones((80, 2)))
    return run


def test_baselines_names_runs_by_budget_and_reuses_only_the_same_configuration(tmp_path):
    """`baselines` at Table I x scale writes <algo>-<preset>-x<scale>-s<seed>; a run under
    the name without the scale (written before it held one) is taken only when it holds
    this very configuration; make eetg's preset run under that name is another run."""
    from eetg_jax import driver
    from eetg_jax.cli.baselines import run_dir_for

    assert driver.run_name("pmtg_enc", "paper", 3) == "pmtg_enc-paper-s3"
    assert driver.run_name("pmtg_enc", "small", 0, 2e-4) == "pmtg_enc-small-x0.0002-s0"
    cfg = driver.resolve_config("eetg", "small", 0, 2e-4)
    preset = _finished_run(tmp_path, "eetg-small-s0", "eetg")  # make eetg's
    assert driver.existing_run(preset, "eetg", driver.resolve_config("eetg", "small")) == (
        "finished"
    )
    with pytest.raises(ValueError, match="differs from .* in: ars, policy_episodes, tg_episodes"):
        driver.existing_run(preset, "eetg", cfg)
    assert run_dir_for(tmp_path, "eetg", "small", 0, 2e-4, cfg) == tmp_path / (
        "eetg-small-x0.0002-s0"
    )
    older = _finished_run(tmp_path, "pmtg_enc-small-s0", "pmtg_enc", scale=2e-4)
    pm = driver.resolve_config("pmtg_enc", "small", 0, 2e-4)
    assert run_dir_for(tmp_path, "pmtg_enc", "small", 0, 2e-4, pm) == older  # reused
    code = cli.main(["baselines", "--algos", "pmtg_enc", "--runs-root", str(tmp_path)])
    assert code == 0  # nothing trained: the finished run of this configuration
    assert not (tmp_path / "pmtg_enc-small-x0.0002-s0").exists()


def test_table_takes_the_budget_scale_of_most_algorithms(tmp_path):
    """make eetg's run (its preset's budgets) beside make baselines' (Table I x 0.0002):
    the table is made of the scale most algorithms share and names the run left out; two
    scales of equal standing are an error naming every run."""
    from eetg_jax import driver

    _finished_run(tmp_path, "eetg-small-s0", "eetg")
    for name in ("eetg", "pmtg_enc"):
        _finished_run(tmp_path, f"{name}-small-x0.0002-s0", name, scale=2e-4)
    runs, note = driver.select_runs(tmp_path)
    assert [r.name for r in runs] == ["eetg-small-x0.0002-s0", "pmtg_enc-small-x0.0002-s0"]
    assert "at Table I x 0.0002; left out at other budget scales: eetg-small-s0 (x0.000418)" in (
        note
    )
    assert set(driver.collect(tmp_path)) == {"eetg", "pmtg_enc"}
    # PMTG at EETG's preset scale (x 0.000418): two algorithms at either scale
    _finished_run(tmp_path, "pmtg_enc-small-s1", "pmtg_enc", 1, overrides=("policy_episodes=2208",))
    with pytest.raises(ValueError, match=r"differ in budget scale .*eetg-small-s0: x0.000418"):
        driver.select_runs(tmp_path)


# `make eetg`, `make baselines`, `make table` with their ARGS, on 0.25 s episodes: make eetg's
# preset (tiny budgets by --set), then Table I x 0.0002 (make baselines' scale, two algorithms).
_QUICK = ("env.episode_seconds=0.25", "ars_chunk=8", "eval_replications=1", "eval_batch=80")
_EETG_PRESET = ("tg_episodes=72", "policy_episodes=256")  # 40 random cells + 1 generation


def _sets(*sets):
    return [a for s in sets for a in ("--set", s)]


def _share_pieces(monkeypatch):
    """Each command builds its algorithm's jitted stages afresh (a process of its own under
    make). Here one process runs them all: runs of one algorithm that differ only in
    budgets and seed, which the stages do not depend on (they take the chunk sizes), share
    one build, and so its compiled functions (MuJoCo C programs hold host callbacks, which
    JAX's persistent cache does not keep)."""
    from eetg_jax.algorithms import registry

    built = {}
    for name, algo in registry.ALGORITHMS.items():

        def build(cfg, _build=algo.build, _name=name):
            plans = [getattr(cfg, f)()[1] for f in ("me_plan", "ars_plan") if hasattr(cfg, f)]
            unbudgeted = dataclasses.replace(cfg, tg_episodes=0, policy_episodes=0, seed=0)
            key = (_name, unbudgeted, *plans)
            if key not in built:
                built[key] = _build(cfg)
            return built[key]

        monkeypatch.setitem(registry.ALGORITHMS, name, dataclasses.replace(algo, build=build))


@pytest.mark.slow
def test_the_readme_flow_eetg_then_baselines_then_table(capsys, tmp_path, monkeypatch):
    """The README's order on a fresh clone: `make eetg` trains EETG at its preset's budgets
    into runs/eetg-small-s0; `make baselines` trains EETG again at Table I x 0.0002 into its
    own directory (the preset's run is another configuration, not a finished run of this
    one) beside the baselines; `make table` makes Table I of the runs at x 0.0002 and names
    the one it leaves out. Typed again, each reuses its finished runs; another
    configuration in a run's directory is a one-line error naming the keys that differ."""
    from eetg_jax.algorithms import base

    monkeypatch.chdir(tmp_path)  # the Makefile's relative runs/ and results/
    _share_pieces(monkeypatch)
    eetg_args = _sets(*_QUICK, *_EETG_PRESET)
    code, run, _ = _run(capsys, ["eetg", "--print-run-dir", *eetg_args])
    assert code == 0 and run == "runs/eetg-small-s0\n"
    code, out, err = _run(
        capsys, ["eetg", "--run-dir", run.strip(), "--reuse", "--no-evaluate", *eetg_args]
    )
    assert code == 0 and (tmp_path / run.strip() / "summary.json").is_file(), err
    baselines = ["baselines", "--algos", "eetg,pmtg_enc", "--no-evaluate", *_sets(*_QUICK)]
    code, out, err = _run(capsys, baselines)
    assert code == 0, err
    assert "eetg (small, TG 77 + policy 922 episodes) -> runs/eetg-small-x0.0002-s0" in out
    assert "-> runs/pmtg_enc-small-x0.0002-s0" in out and "reused" not in out
    code, out, err = _run(capsys, ["table"])
    assert code == 0, err
    preset_scale = (72 + 256) / sum(base.PAPER_BUDGETS["eetg"])
    assert (
        "Table I of the 2 runs (2 algorithms) under runs at Table I x 0.0002; left out at "
        f"other budget scales: eetg-small-s0 (x{preset_scale:.3g})" in out
    )
    table = (tmp_path / "results" / "table1.md").read_text()
    assert "EETG" in table and "PMTG" in table
    assert (tmp_path / "runs" / "eetg-small-x0.0002-s0" / "evaluation.npz").is_file()
    assert not (tmp_path / run.strip() / "evaluation.npz").exists()  # left out: not evaluated
    # Typed again: nothing is trained.
    code, out, _ = _run(capsys, baselines)
    assert code == 0 and out.count("the finished run of this configuration in runs/") == 2
    code, out, _ = _run(capsys, ["eetg", "--run-dir", run.strip(), "--reuse", *eetg_args])
    assert code == 0 and "reused (nothing to train)" in out
    code, _, err = _run(capsys, [*baselines, "--set", "ars.step_size=0.01"])
    assert code == 2 and err.count("\n") == 1, err
    assert "--algos eetg with a configuration that differs from" in err and "in: ars;" in err
