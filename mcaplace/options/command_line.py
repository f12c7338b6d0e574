"""The declared options as argparse arguments (`add_arguments`) and back (`from_args`)."""

from __future__ import annotations

from mcaplace.options.kinds import BOOL, Kind, build, cli_name, declared, show


def add_arguments(parser, cls, title: str | None = None, only: tuple[str, ...] | None = None,
                  skip: tuple[str, ...] = ("overwrite",)) -> None:
    """Add the declared options of `cls` to an argparse parser (in a group when `title` is given). A
    flag another group already added (e.g. --topic for both conversion and training) is added once."""
    target = parser.add_argument_group(title) if title else parser
    taken = {a.dest for a in parser._actions}
    for f in declared(cls):
        if (f.name in skip or f.metadata["cli"] == "" or (only is not None and f.name not in only)
                or f.name in taken):
            continue
        m, kind = f.metadata, f.metadata["kind"]
        if kind is BOOL:
            target.add_argument(cli_name(f), dest=f.name, action="store_false" if f.default else "store_true",
                                help=m["help"])
            continue
        default = "" if f.default is None else f" (default {show(f.default)})"
        target.add_argument(cli_name(f), dest=f.name, type=_argparse_type(kind), default=f.default,
                            choices=m["choices"], metavar=m["metavar"] or (None if m["choices"] else kind.metavar),
                            help=m["help"] + default)


def _argparse_type(kind: Kind):
    def parse(text: str):
        try:
            return kind.parse(text)
        except ValueError as exc:
            import argparse
            raise argparse.ArgumentTypeError(str(exc)) from None
    parse.__name__ = kind.name
    return parse


def from_args(cls, args, **extra):
    """An options object from parsed arguments (fields the parser does not have keep their defaults)."""
    return build(cls, vars(args), **extra)
