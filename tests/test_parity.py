"""Episode parity TG by TG (src/eetg_jax/parity.py; docs/benchmarks.md, "Episode parity TG
by TG"): both engines' sides of the harness run the same worlds, and the compare step passes
equal runs and flags a planted gap."""

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eetg_jax import parity as P

ROOT = Path(__file__).resolve().parents[1]
CELLS = (25, 65)  # one stairs and one beam cell
ELITES = ROOT / "results/eetg-small-s0/transfer.npz"  # a committed run: its elites


@pytest.fixture(scope="module")
def sides():
    """Both engines, 2 TGs x 2 cells x 2 replications, 6 control steps, two settings."""
    tgs = P.parity_tgs(num_random=0, num_elites=1, elites=ELITES)[-2:]  # last named, an elite
    for i, t in enumerate(tgs):
        t["index"] = i
    solvers = [P.parse_solver("3/6"), P.parse_solver("30/30@1")]
    return {
        b: P.parity_run(
            b, solvers, tgs, replications=2, cells=CELLS, batch=3, episode_seconds=0.1, log=None
        )
        for b in ("c", "mjx")
    }


def test_solver_settings_parse():
    s = P.parse_solver("10/20:tol=1e-6:impratio=2:cone=elliptic@16")
    assert (s.iterations, s.ls_iterations, s.subset) == (10, 20, 16)
    assert dict(s.options) == {"tolerance": 1e-6, "impratio": 2.0, "cone": "elliptic"}
    with pytest.raises(ValueError, match="unknown option"):
        P.parse_solver("3/6:iters=4")
    with pytest.raises(ValueError, match="ITERS/LS"):
        P.parse_solver("3")


def test_tg_set_covers_every_gait_and_high_lifts():
    tgs = P.parity_tgs(elites=ELITES)
    x = np.asarray([t["genotype"] for t in tgs])
    assert len(tgs) >= 50 and sum(t["source"].startswith("elite") for t in tgs) == 10
    assert set(np.floor(x[:, 4]).astype(int)) == {0, 1, 2, 3}
    assert (x[:, 2] > 0.15).sum() >= 5
    assert P.parity_tgs(elites=ELITES) == tgs  # deterministic: the GPU side draws the same TGs
    with pytest.raises(ValueError, match="give elites"):
        P.parity_tgs()  # the elites' run is the caller's to name


@pytest.mark.slow
def test_both_engines_see_identical_worlds_and_compare_flags_a_planted_gap(sides, capsys):
    c, mjx = sides["c"], sides["mjx"]
    assert c["worlds"] == mjx["worlds"]  # cells, noise draws and keys, bit for bit
    assert c["worlds"]["cells"] == list(CELLS) * 2
    assert len(set(map(tuple, c["worlds"]["keys"]))) == 4  # a key per world
    shared, runs = P.parity_load([c, mjx])
    assert set(runs) == {("c", "3/6"), ("c", "30/30@1"), ("mjx", "3/6"), ("mjx", "30/30@1")}
    assert [len(r["per_tg"]) for r in runs.values()] == [2, 1, 2, 1]
    pairs = P.parity_pairs(runs, "30/30@1")
    assert (("mjx", "3/6"), ("c", "3/6")) in pairs and (("c", "3/6"), ("c", "30/30@1")) in pairs
    # a run against itself passes; one TG falling in every world of the planted copy fails
    same = P.parity_pair(shared, runs[("c", "3/6")], runs[("c", "3/6")])
    assert same["passed"]
    planted = copy.deepcopy(runs[("c", "3/6")])
    planted["backend"] = "mjx"
    planted["per_tg"][0]["fell"] = "1" * 4
    gap = P.parity_pair(shared, planted, runs[("c", "3/6")])
    if runs[("c", "3/6")]["per_tg"][0]["fell"] != "1111":
        assert not gap["passed"]
        text = P.format_pair(gap, shared, per_tg=True)
        assert "FAIL: no TG's fall-fraction gap" in text and "FAIL: fall flag" in text
    # worlds from another seed are refused
    other = copy.deepcopy(mjx)
    other["worlds"]["keys"][0][0] ^= 1
    with pytest.raises(ValueError, match="worlds"):
        P.parity_load([c, other])


@pytest.mark.slow
def test_compare_command_writes_the_tables(sides, tmp_path):
    for b, res in sides.items():
        (tmp_path / f"{b}.json").write_text(json.dumps(res))
    md = tmp_path / "parity.md"
    out = subprocess.run(
        [sys.executable, str(ROOT / "experiments/contact_fidelity.py"), "--compare"]
        + [str(tmp_path / f"{b}.json") for b in sides]
        + ["--reference", "30/30@1", "--md", str(md)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    pairs = out.split("## Knife-edge TGs")[0]  # the four pairs; the judged-apart ones follow
    assert "### mjx 3/6 against c 3/6" in pairs and pairs.count("PASS") + pairs.count("FAIL") == 16
    assert "judged on the rest" in out
    assert "Fall fraction per TG and type" in md.read_text()


def _synthetic(backend: str, falls: dict[str, list[str]], machine="box A") -> dict:
    """A parity_run-shaped result without simulating: 3 TGs, 8 worlds (each type twice);
    ``falls``: per setting, each TG's fall flags over the 8 worlds."""
    cells = [0, 20, 40, 60] * 2  # slope, stairs, uneven, beam
    tgs = [
        {"name": f"swing=0.0{i + 1},gait=trot", "source": "named", "genotype": [0.01 * i] * 5}
        for i in range(3)
    ]
    for i, t in enumerate(tgs):
        t["index"] = i
    return {
        "kind": "eetg-parity",
        "backend": backend,
        "seed": 0,
        "replications": 2,
        "episode_seconds": 5.0,
        "tgs": tgs,
        "worlds": {
            "cells": cells,
            "param": [0.0] * 8,
            "env_type": [c // 20 for c in cells],
            "keys": [[0, i] for i in range(8)],
        },
        "runs": [
            {
                "backend": backend,
                "solver": solver,
                "per_tg": [
                    {"tg": i, "fell": f, "distance": [0.1] * 8, "ret": [1.0] * 8}
                    for i, f in enumerate(flags)
                ],
            }
            for solver, flags in falls.items()
        ],
        "machine": machine,
    }


def test_compare_lists_knife_edge_tgs_and_judges_the_engines_without_them(tmp_path):
    """TG 1 falls everywhere in C at 3/6 and nowhere at 30/30 (knife-edge in C); MJX at 3/6
    does not fall on it: the full pair fails on it, the pair judged on the rest passes. TG 2
    changes on the beam between two files of C 30/30 (the same setting, another machine):
    knife-edge too. TG 0 agrees everywhere."""
    ok, none, all_, beam = "00001111", "00000000", "11111111", "00010001"
    files = {
        "c.json": _synthetic("c", {"3/6": [ok, all_, none], "30/30": [ok, none, none]}),
        "c_other.json": _synthetic("c", {"30/30": [ok, none, beam]}, machine="box B"),
        "mjx.json": _synthetic("mjx", {"3/6": [ok, none, none], "30/30": [ok, none, none]}),
    }
    for name, res in files.items():
        (tmp_path / name).write_text(json.dumps(res))
    md = tmp_path / "parity.md"
    out = subprocess.run(
        [sys.executable, str(ROOT / "experiments/contact_fidelity.py"), "--compare"]
        + [str(tmp_path / n) for n in files]
        + ["--md", str(md)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    pairs, knife = out.split("## Knife-edge TGs")
    assert "### mjx 3/6 against c 3/6" in pairs and "FAIL: no TG's fall-fraction gap" in pairs
    assert "### C: 2 of 3 TGs knife-edge" in knife and "### MJX: 0 of 3 TGs knife-edge" in knife
    rows = [line for line in knife.splitlines() if line.startswith("| 1 |")]
    # TG 1 with its parameters and fall fractions (slope / stairs / uneven / beam) per run
    assert rows and "`swing=0.02,gait=trot`" in rows[0] and "1.00 / 1.00 / 1.00 / 1.00" in rows[0]
    assert any(line.startswith("| 2 |") for line in knife.splitlines())
    assert not any(line.startswith("| 0 |") for line in knife.splitlines())
    # both files' 30/30 runs are kept apart, each named by its file and machine
    assert "c 30/30 [c.json] (c.json, box A)" in knife
    assert "c 30/30 [c_other.json] (c_other.json, box B)" in knife
    verdict = [line for line in knife.splitlines() if line.startswith("- mjx 3/6 against c 3/6")]
    assert verdict and "**PASS** on 1 of its 3 TGs, 2 knife-edge left out" in verdict[0]
    assert "2 of 3 TGs knife-edge in C, 0 in MJX, judged on the rest" in verdict[0]
    assert "### mjx 3/6 against c 3/6 (1 TGs x 8 worlds)" in knife  # judged on TG 0 alone
    assert "## Knife-edge TGs" in md.read_text()
