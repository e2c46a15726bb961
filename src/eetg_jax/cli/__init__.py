"""Command line: ``python -m eetg_jax <command> --help``, one module per command.

The library returns arrays and metrics; these modules do all printing and file I/O.
A new command is a module here with ``main(argv)``, named in _MODULES and _HELP.
"""

from __future__ import annotations

import importlib
import os
import re
import sys
import traceback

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
    code = 0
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
        print(f"error: {msg}{_peer_hint(e)}", file=sys.stderr)
        code = 2
    except BaseException:
        if not _several_processes():
            raise
        traceback.print_exc()
        code = 1
    finally:
        sys.stdout = stdout
        set_quiet(False)
    if code and _several_processes():
        _exit_now(code)
    return code


def _peer_hint(e: BaseException) -> str:
    """What an XLA runtime error (``UNKNOWN: Gloo all-reduce failed ...``: a status code
    first) means in a run of several processes: most likely another process died."""
    if not (_several_processes() and re.match(r"[A-Z_]+: ", str(e))):
        return ""
    return (
        "\n(a collective with another process of this run failed: when one process stops, "
        "every process stops; start them all again with --resume to continue from the last "
        "checkpoint)"
    )


def _several_processes() -> bool:
    """This process joined a run of several (jax.distributed)."""
    jax = sys.modules.get("jax")
    return jax is not None and jax.distributed.is_initialized()


def _exit_now(code: int) -> None:
    """Ends a process of a multi-process run at once on an error. A normal exit would
    wait in jax.distributed's shutdown barrier (up to 300 s) for peers that are blocked in
    a collective with this process; exiting ends that collective and their heartbeat
    check, so every process stops with an error instead of hanging."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
