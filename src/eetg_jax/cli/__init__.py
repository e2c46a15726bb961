"""Command line: ``python -m eetg_jax <command> --help``, one module per command.

The library returns arrays and metrics; these modules do all printing and file I/O.
A new command is a module here with ``main(argv)``, named in _MODULES and _HELP.
"""

from __future__ import annotations

import importlib
import sys

# command -> module of eetg_jax.cli (imported when the command runs: jax loads lazily)
_MODULES = (
    "rollout",
    "terrain",
    "render",
    "bench",
    "eetg",
    "baselines",
    "evaluate",
    "table",
    "adapt",
    "report",
)
_HELP = {
    "rollout": "run one TG (optionally with a policy checkpoint) in one environment",
    "terrain": "draw a cell's heightfield to PNG and/or save it as .npz",
    "render": "render a rollout to MP4/GIF with MuJoCo's renderer",
    "bench": "physics steps/s and episodes/s against batch size (MJX vs MuJoCo C)",
    "eetg": "run EETG: MAP-Elites over TGs, then ARS on one policy",
    "baselines": "run the baselines and ablations of Table I",
    "evaluate": "evaluate a finished run with the paper's protocol",
    "table": "evaluate every finished run and write results/table1.{md,csv} and figures",
    "adapt": (
        "transfer map + Intelligent Trial and Error of a finished EETG run "
        "(adaptation.{md,csv,png})"
    ),
    "report": "one self-contained RUN_DIR/report.html: grid heatmaps, clips, curves, evaluation",
}
COMMANDS = {name: _HELP[name] for name in _MODULES}


def command_main(name: str):
    return importlib.import_module(f"eetg_jax.cli.{name}").main


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: python -m eetg_jax <command> [options]\n\ncommands:")
        for name, h in COMMANDS.items():
            print(f"  {name:<10} {h}")
        return 0
    name = argv[0]
    if name not in COMMANDS:
        print(
            f"error: unknown command {name!r}; choose from: {', '.join(COMMANDS)}", file=sys.stderr
        )
        return 2
    from eetg_jax._setup import GLUnavailableError
    from eetg_jax.utils import QuietStdout, enable_compile_cache, set_quiet

    enable_compile_cache()
    stdout = sys.stdout
    sys.stdout = QuietStdout(stdout)  # --quiet (parsed by the command) drops what it prints
    try:
        command_main(name)(argv[1:])
    except (
        ValueError,
        KeyError,
        FileNotFoundError,
        FileExistsError,
        NotADirectoryError,
        GLUnavailableError,
    ) as e:
        msg = e.args[0] if isinstance(e, KeyError) and e.args else e
        print(f"error: {msg}", file=sys.stderr)
        return 2
    finally:
        sys.stdout = stdout
        set_quiet(False)
    return 0
