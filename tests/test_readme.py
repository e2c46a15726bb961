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
