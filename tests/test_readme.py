"""The README and the reference pages cannot rot: their results are generated from the
committed files under results/ (experiments/readme_results.py), the README's Python runs,
and every command line they show names a make target or a command and options that exist."""

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from eetg_jax import cli

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
PAGES = (README, ROOT / "docs" / "cli.md", ROOT / "docs" / "runs.md", ROOT / "docs" / "scaling.md")


def _script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_results_are_generated_from_results():
    """README.md's headline block and docs/results.md's full block are current."""
    for path, (old, new) in _script("readme_results").rendered().items():
        assert old == new, (
            f"{path.name}: results out of date: run python experiments/readme_results.py"
        )


def test_results_page_quotes_each_results_directory():
    """Every committed run directory with an evaluation appears, with its card."""
    text = _script("readme_results").section()
    for run in (ROOT / "results").glob("*/summary.json"):
        if "evaluation" in run.read_text():
            assert f"results/{run.parent.name}" in text, run.parent.name


def test_readme_is_short():
    assert len(README.read_text().splitlines()) <= 150


def _block(text: str) -> str:
    rr = _script("readme_results")
    return text.split(rr.BEGIN, 1)[1].split(rr.END, 1)[0]


def test_readme_block_says_what_was_found_first():
    """Plain sentences first (what runs, what of the paper is reproduced, whether the
    policy beats its TGs), then small tables: no interval lists and no long labels."""
    block = _block(README.read_text()).strip()
    leads = ("**What runs.**", "**What of the paper is reproduced.**", "**Does the residual")
    assert block.startswith(leads[0]), block[:200]
    at = [block.index(lead) for lead in leads]
    assert at == sorted(at) and at[-1] < block.index("|"), "the sentences come before the tables"
    assert not re.search(r"[+-]\d+\.\d\d \[[+-]", block), "intervals belong in docs/results.md"
    for line in block.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            assert max(map(len, cells)) <= 100, line


def test_readme_claims_table_names_each_claim_with_its_verdict():
    """One row a claim of each claims.json the README decides from, in words (not a bare
    "(a)"), with the verdict claims.py wrote, its budget and its seeds."""
    import json

    rr = _script("readme_results")
    block = _block(README.read_text())
    rows = [ln for ln in block.splitlines() if re.match(r"\| \([a-d]\) ", ln)]
    tables = rr._claim_tables()
    assert tables and len(rows) == 4 * len(tables)
    for path in tables:
        c = json.loads(path.read_text())
        assert f"results/{path.parent.name}" in block
        for k in c["claims"]:
            (row,) = [r for r in rows if r.startswith(f"| ({k['key']}) ")]
            words = row.split("|")[1].strip()[4:]
            assert len(words.split()) >= 4, row  # the claim in words
            assert f"**{k['verdict']}**" in row and rr._budget_txt(c["budget_scale"]) in row


def test_readme_policy_sentence_follows_the_claims_module():
    """The words for the `make eetg` seeds are claims.policy_gain's outcomes over them."""
    import numpy as np

    from eetg_jax import claims

    rr = _script("readme_results")
    runs = rr._current_seeds()
    if len(runs) < claims.MIN_SEEDS:
        pytest.skip("fewer than MIN_SEEDS `make eetg` seeds committed")
    evs = [np.load(r / "evaluation.npz") for r in runs]
    gains = claims.policy_gain(
        np.stack([e["returns"] for e in evs]), np.stack([e["tg_only"] for e in evs])
    )
    block = _block(README.read_text())
    (line,) = [ln for ln in block.split("\n\n") if ln.startswith("**Does the residual")]
    seeds = line.split("Over `make eetg`'s ", 1)[1].split(". ", 1)[0]
    assert seeds.startswith(f"{len(runs)} seeds")
    for g in gains:
        assert f"{rr.WORD[g['outcome']]} on" in seeds
    if all(g["outcome"] != "win" for g in gains):
        assert "above" not in seeds


def test_a_learning_curve_under_the_budget_rule_is_quoted_when_present(tmp_path, monkeypatch):
    """results/learning_curve_rule enters the README once it has a curve.json."""
    import json

    rr = _script("readme_results")
    monkeypatch.setattr(rr, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(rr, "ROOT", tmp_path)
    assert rr._policy_sentence() == ""
    run = tmp_path / "results" / "learning_curve_rule" / "eetg-small-x0.005-s0"
    run.mkdir(parents=True)
    (run / "config.json").write_text(
        json.dumps({"ars": {"num_directions": 217}, "policy_episodes": 23_040})
    )
    gains = [
        {"type": t, "outcome": o, "gain": 0.0, "lo": -1.0, "hi": 1.0, "seeds_needed": 9}
        for t, o in zip(
            ("slope", "stairs", "uneven", "beam"), ("win", "tie", "tie", "loss"), strict=True
        )
    ]
    point = {
        "scale": 0.005,
        "runs": [str(run.relative_to(tmp_path))],
        "seeds": 3,
        "episodes": {"total": 24_960},
        "devices": ["cpu"],
        "gains": gains,
    }
    smaller = {**point, "scale": 0.002, "episodes": {"total": 9_984}, "gains": gains[:1]}
    (run.parent / "curve.json").write_text(
        json.dumps({"date": "2026-12-25", "commit": "abc1234", "points": [point, smaller]})
    )
    text = rr._policy_sentence()
    assert "under the budget rule" in text and "results/learning_curve_rule" in text
    assert "3 seeds;" in text and "24,960 episodes" in text
    # the README quotes a curve's largest budget; the others are docs/results.md's
    assert "9,984" not in text and "(its 1 smaller budget: docs/results.md)" in text
    assert "above on slope" in text and "below on beam" in text
    assert "undecided on stairs and uneven" in text
    assert "No budget measured" not in text  # a win is shown


def test_results_page_has_contents_and_one_heading_a_study():
    """A contents list of the `##` headings with their anchors; no bold-led study titles."""
    rr = _script("readme_results")
    block = _block((ROOT / "docs" / "results.md").read_text())
    heads = re.findall(r"^## (.+)$", block, flags=re.M)
    assert len(heads) >= 10 and len(set(heads)) == len(heads)
    for h in heads:
        assert f"- [{h}](#{rr.slug(h)})" in block, h
    assert len({rr.slug(h) for h in heads}) == len(heads)
    assert not re.search(r"^\*\*[^*]+\*\* \(`results/", block, flags=re.M)
    assert rr.slug("EETG at 2 % of the paper's budget: results/gpu_eetg") == (
        "eetg-at-2--of-the-papers-budget-resultsgpu_eetg"
    )


def test_results_page_repeats_no_paragraph():
    """The old-contact paragraph that several NOTE.md files carry is given once; no other
    prose paragraph comes twice word for word."""
    rr = _script("readme_results")
    block = _block((ROOT / "docs" / "results.md").read_text())
    paras = [" ".join(p.split()) for p in rr._paragraphs(block) if rr._is_prose(p)]
    assert len(paras) == len(set(paras))
    assert block.count(f"**{rr.OLD_CONTACT}") == 1
    # the README's intervals live here now
    assert re.search(r"slope [+-]\d+\.\d\d \[[+-]\d+\.\d\d, [+-]\d+\.\d\d\]", block)


def _fenced(text: str, lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", text, flags=re.S | re.M)


@pytest.mark.slow  # an 80-world rollout of 5 s: the compile of conftest's open_loop, cached
def test_every_python_block_of_the_readme_runs(tmp_path):
    """Each block as a user runs it, in a fresh process; the suite's compile cache is lent
    (the README's rollout is the one the session fixtures compile)."""
    blocks = _fenced(README.read_text(), "python")
    assert blocks
    cache = os.environ.get("EETG_COMPILE_CACHE_DIR", str(ROOT / ".cache" / "jax"))
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]),
        "JAX_PLATFORMS": "cpu",
        "JAX_COMPILATION_CACHE_DIR": cache,
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "1",
    }
    for code in blocks:
        r = subprocess.run(
            [sys.executable, "-c", code],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert r.returncode == 0, r.stderr[-3000:]


def _command_lines(text: str) -> list[str]:
    """Every command line of a page: each line of its plain code blocks, each inline code."""
    lines = [ln for b in _fenced(text, "") for ln in b.splitlines()]
    lines += re.findall(r"`([^`\n]+)`", re.sub(r"^```.*?^```", "", text, flags=re.S | re.M))
    return [ln.split("#")[0].strip() for ln in lines]


_HELP: dict[str, str] = {}


def _options(command: str) -> set[str]:
    if command not in _HELP:
        _HELP[command] = _script("cli_reference").command_help(command)
    return set(re.findall(r"--[a-z][a-z0-9-]*", _HELP[command]))


def _check_options(command: str, rest: str, line: str) -> None:
    unknown = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", rest)) - _options(command)
    assert not unknown, f"{line!r}: {command} has no option {sorted(unknown)}"


def test_every_command_line_names_a_target_or_command_and_options_that_exist():
    targets = set(re.findall(r"^([a-z][\w-]*):", (ROOT / "Makefile").read_text(), re.M))
    make_args = {"eetg": "eetg", "baselines": "baselines", "table": "table", "bench": "bench"}
    commands = "|".join(cli.COMMANDS)
    checked = 0
    for page in PAGES:
        for line in _command_lines(page.read_text()):
            if m := re.match(r"make ([a-z][\w-]*)(.*)", line):
                assert m.group(1) in targets, f"{page.name}: {line!r}: no make target"
                args = re.search(r'ARGS="?([^"]*)"?', m.group(2))
                if args and m.group(1) in make_args:
                    _check_options(make_args[m.group(1)], args.group(1), line)
                checked += 1
            elif m := re.match(rf"(?:python -m eetg_jax )?({commands})( .*|$)", line):
                _check_options(m.group(1), m.group(2), line)
                checked += 1
    assert checked >= 20, checked


def test_the_cli_page_names_every_option_of_every_command():
    text = (ROOT / "docs" / "cli.md").read_text()
    for name in cli.COMMANDS:
        missing = sorted(o for o in _options(name) if o not in text)
        assert not missing, f"docs/cli.md lacks {name} {missing}: run experiments/cli_reference.py"


def test_results_page_prose_is_filled_and_tables_code_and_lists_are_not():
    rr = _script("readme_results")
    long = " ".join(["word"] * 60)
    table = "| " + " | ".join(["cell"] * 40) + " |"
    item = "- " + long
    code = "```\n" + long + "\n\n" + long + "\n```"
    out = rr.wrap("\n\n".join([long, table, item, code, "1. " + long]), width=40)
    paras = out.split("\n\n")
    assert all(len(ln) <= 40 for ln in paras[0].splitlines()) and paras[0].split() == long.split()
    assert table in out and item in out and code in out and "1. " + long in out
    # the page as committed: no prose line past the width
    block = _block((ROOT / "docs" / "results.md").read_text())
    assert rr.wrap(block) == block
