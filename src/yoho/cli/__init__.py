"""The ``yoho`` command line. One module per command group: :mod:`yoho.cli.register`
(register, demo), :mod:`yoho.cli.merge`, :mod:`yoho.cli.benchmark`, :mod:`yoho.cli.train`;
the options they share live in :mod:`yoho.cli.options`. This module builds the parser, reads
``--config`` and runs the chosen command."""

from __future__ import annotations

import argparse
import sys
import warnings

from yoho import __version__
from yoho.cli import benchmark, merge, register, train
from yoho.errors import YohoError

EXAMPLES = """examples:
  yoho demo                                    register the built-in synthetic example pair
  yoho register scan_a.ply scan_b.ply --out T.txt --json
  yoho merge scan_*.ply --out merged.ply
  yoho benchmark --data ../shared/data/3dmatch_test_predator --benchmark 3DMatch --method yoho-o
  yoho train --data ../shared/data --out weights.npz --quick
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="yoho", description="Point-cloud registration with rotation-equivariant descriptors.",
        epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"yoho {__version__}")
    parser.add_argument("--config", default=None,
                        help="TOML file of option defaults, one [section] per command (see yoho dump-config)")
    sub = parser.add_subparsers(dest="command", required=True)
    for group in (register, merge, benchmark, train):
        group.add_parser(sub)
    sub.add_parser("dump-config", help="print the effective configuration (defaults, --config file) as TOML")
    return parser


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {name: p for name, p in action.choices.items() if name != "dump-config"}


def main(argv: list[str] | None = None) -> int:
    from yoho import config

    parser = build_parser()
    commands = _subparsers(parser)
    warnings.simplefilter("default")
    warnings.formatwarning = lambda msg, *a, **k: f"warning: {msg}\n"
    try:
        pre, _ = parser.parse_known_args(argv)
        if pre.config:  # the file sets defaults; the command line still overrides them
            for section, values in config.load(pre.config, commands).items():
                commands[section].set_defaults(**values)
                for action in config.options(commands[section]).values():
                    if action.dest in values:
                        action.required = False  # given by the file
        args = parser.parse_args(argv)
        if args.command == "dump-config":
            print(config.dump(commands), end="")
            return 0
        return int(args.handler(args) or 0)
    except YohoError as exc:
        print(f"yoho: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("yoho: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
