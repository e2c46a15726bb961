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
    for argv, want in (([], "runs/eetg-small-s0"), (["--seed", "1"], "runs/eetg-small-s1")):
        assert _run(capsys, ["eetg", "--print-run-dir", *argv])[1] == want + "\n"
