"""``adapt``: transfer map + Intelligent Trial and Error over a finished run's repertoire."""

from __future__ import annotations


def main(argv):
    from eetg_jax.adapt.driver import adapt_main

    adapt_main(argv)
