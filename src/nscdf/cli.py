"""The ``nscdf`` console command.

Subcommands are registered in :data:`COMMANDS` as ``(words, module)``: each module
provides ``add_arguments(parser)`` and ``run(args) -> int``, so the command line stays a
thin layer over library functions. Examples::

    nscdf systems
    nscdf bench collision --system sc3 --samples 20000 --json
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from nscdf.systems.registry import FreeSpaceError

#: (subcommand words, implementing module)
COMMANDS: list[tuple[tuple[str, ...], str]] = [
    (("systems",), "nscdf.systems.cli"),
    (("bench", "collision"), "nscdf.bench.collision"),
    (("plan",), "nscdf.plan.cli"),
    (("bench", "plan"), "nscdf.bench.plan_bench"),
    (("bench", "field"), "nscdf.bench.field_bench"),
    (("margin",), "nscdf.learn.margin_cli"),
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="nscdf", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", required=True)
    groups: dict[str, argparse._SubParsersAction] = {}
    for words, module in COMMANDS:
        mod = importlib.import_module(module)
        doc = (mod.__doc__ or "").strip().splitlines()[0] if mod.__doc__ else ""
        if len(words) == 1:
            p = sub.add_parser(words[0], help=doc, description=doc)
        else:
            if words[0] not in groups:
                g = sub.add_parser(words[0], help=f"{words[0]} commands")
                groups[words[0]] = g.add_subparsers(dest="subcommand", required=True)
            p = groups[words[0]].add_parser(words[1], help=doc, description=doc)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(name)s %(levelname)s: %(message)s",
    )
    try:
        return int(args._run(args) or 0)
    except (ValueError, FreeSpaceError) as exc:  # bad input: a clear message, no traceback
        print(f"nscdf: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
