"""`ipin-loc <command>`: the single command-line entry point."""

from __future__ import annotations

import argparse
import importlib
import sys

# Command name -> module under ipin_loc_nodes.commands, in the order --help lists them.
COMMANDS = (
    'info',
    'simulate',
    'convert',
    'play',
    'train',
    'run',
    'eval',
    'ablate',
    'plot',
    'graph',
    'demo',
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='ipin-loc',
        description='Smartphone indoor localization as a ROS 2 graph: deep PDR + WiFi VAE + '
        'Kalman fusion + map-free projection.',
    )
    sub = parser.add_subparsers(dest='command', metavar='<command>', required=True)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f'ipin_loc_nodes.commands.{name}')
        except ModuleNotFoundError as exc:
            if exc.name != f'ipin_loc_nodes.commands.{name}':
                raise
            continue  # command not built yet
        cmd = sub.add_parser(name, help=module.HELP, description=module.__doc__)
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
