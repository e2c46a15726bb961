"""``adapt``: transfer map + Intelligent Trial and Error over a finished run's repertoire
(the study itself: adapt/driver.py)."""

from __future__ import annotations

import argparse
from pathlib import Path

from eetg_jax.cli.common import SEED, Parser, float_in, int_in, run_dir_arg


def positive_int(name):
    return int_in(name, 1, 100_000)


def parser() -> argparse.ArgumentParser:
    from eetg_jax.adapt import ite, transfer
    from eetg_jax.envs.a1 import terrain

    p = Parser(
        prog="eetg_jax adapt",
        description=(
            "Intelligent Trial and Error over a finished EETG run's repertoire: "
            "the 80 x 80 transfer map (RUN_DIR/transfer.npz, transfer.png), "
            "then GP-UCB trial and error on unseen noisy environments, "
            "as % of the hindsight oracle (the best elite on each world), against the "
            "cell's own elite, the type oracle, best-on-average and random elites "
            "(RUN_DIR/adaptation.{md,csv,png,json,npz})."
        ),
    )
    p.add_argument("run_dir", type=run_dir_arg)
    p.add_argument(
        "--trials", type=positive_int("--trials"), default=10, help="trial budget N per environment"
    )
    p.add_argument(
        "--replications",
        type=int_in("--replications", transfer.MIN_REPLICATIONS, 100_000),
        default=transfer.MIN_REPLICATIONS,
        help="replications R of the transfer map (reused from transfer.npz when equal); "
        "the GP noise is their spread",
    )
    p.add_argument(
        "--envs-per-cell",
        type=positive_int("--envs-per-cell"),
        default=1,
        help="unseen environments drawn per cell (80 x this in all)",
    )
    p.add_argument(
        "--prior",
        choices=transfer.PRIORS,
        default="own",
        help="own: own-cell return (M-BOA); type: mean over the elite's type",
    )
    p.add_argument(
        "--kappa",
        type=float_in("--kappa", 0.0, 100.0),
        default=ite.ITEConfig.kappa,
        help="UCB exploration weight",
    )
    p.add_argument(
        "--alpha",
        type=float_in("--alpha", 0.0, 1.0),
        default=ite.ITEConfig.alpha,
        help="stop when the best return reaches this fraction of the highest posterior mean "
        "(both above the floor, the lowest return of the map)",
    )
    p.add_argument(
        "--lengthscale",
        type=float_in("--lengthscale", 0.0, 100.0, lo_open=True),
        default=ite.ITEConfig.lengthscale,
        help="Matern-5/2 length scale",
    )
    p.add_argument("--seed", type=SEED, default=0)
    p.add_argument(
        "--recompute", action="store_true", help="recompute transfer.npz even if it matches"
    )
    p.add_argument(
        "--cells-per-type",
        type=positive_int("--cells-per-type"),
        default=terrain.NUM_VARIANTS,
        help="a cheaper study: the transfer map over this many random cells per type "
        "(plus each elite in its own cell) and the unseen environments "
        "in as many other random cells per type "
        f"(default {terrain.NUM_VARIANTS}: the full 80 x 80 map, every cell)",
    )
    p.add_argument(
        "--no-open-loop",
        action="store_true",
        help="skip the open-loop half of the transfer map "
        "(halves its cost; trial and error uses the policy)",
    )
    return p


def main(argv):
    args = parser().parse_args(argv)
    from eetg_jax.adapt.driver import adapt
    from eetg_jax.utils import Stages

    with Stages("adapt") as stages:
        adapt(
            args.run_dir,
            args.trials,
            args.replications,
            args.envs_per_cell,
            args.prior,
            args.kappa,
            args.alpha,
            args.lengthscale,
            args.seed,
            args.recompute,
            not args.no_open_loop,
            args.cells_per_type,
            stages.stage,
        )
    print((Path(args.run_dir) / "adaptation.md").read_text())
