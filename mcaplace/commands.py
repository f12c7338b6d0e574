"""Subcommands of the algorithm stages (train, match, evaluate, run, demo, batch), added as they are built."""

from __future__ import annotations


def register(sub, common) -> None:
    p = sub.add_parser("demo", help="run the whole pipeline on the bundled Nordland sample")
    common(p)
    p.set_defaults(func=_not_built("demo"))


def _not_built(name):
    def run(args) -> int:
        print(f"mcaplace {name}: not built yet")
        return 0

    return run
