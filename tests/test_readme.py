"""The README's results section is generated from the committed files under results/
(experiments/readme_results.py): a result typed or edited by hand, or a results file changed
without regenerating, fails here."""

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _generator():
    spec = importlib.util.spec_from_file_location(
        "readme_results", ROOT / "experiments" / "readme_results.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_readme_results_section_is_generated_from_results():
    gen = _generator()
    readme = (ROOT / "README.md").read_text()
    assert gen.render(readme) == readme, (
        "README.md's results section is out of date: run python experiments/readme_results.py"
    )


def test_results_section_quotes_each_results_directory():
    """Every committed run directory with an evaluation appears, with its card."""
    gen = _generator()
    text = gen.section()
    for run in (ROOT / "results").glob("*/summary.json"):
        if "evaluation" in run.read_text():
            assert f"results/{run.parent.name}" in text, run.parent.name
