"""`ipin-loc <command>`: the single command-line entry point.

Only the chosen command's module is imported (commands load torch or rclpy), so `ipin-loc
--help` answers at once. One style for every command: every option has help text and shows its
default, a usage error exits 2 and a failure 1, each with one line `ipin-loc CMD: what went
wrong: where` on stderr (commands/errors.py).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from importlib.metadata import PackageNotFoundError, version

from ipin_loc_nodes.commands.errors import CommandError

# Command name -> one-line help, in the order --help lists them; the module
# ipin_loc_nodes.commands.<name> (with '-' as '_') has add_arguments(parser) and run(args).
COMMANDS = {
    'info': 'summarise a GetSensorData logfile',
    'simulate': 'write synthetic GetSensorData logs (train/test walks in a made-up building)',
    'convert': 'convert GetSensorData logfile(s) to rosbag2-style MCAP',
    'play': 'play a rosbag2-style MCAP losslessly (any rate or --max)',
    'train': 'train all models on logfiles and write a model bundle',
    'run': 'localize a log through the node graph (or --batch) and write EST.csv',
    'eval': 'score EST.csv tracks against the landmarks of their logs (IPIN metric)',
    'ablate': 'ablation table (paper Table 1 layout) on the validation split',
    'plot': 'trajectory PNG of a log: landmarks, EST.csv, and every stage with --model',
    'graph': 'run the node graph (imu_windower, deep_pdr, wifi_locator, kalman_fusion, '
             'projection)',
    'demo': 'simulate (or take --data), train, stream through the graph, score and plot',
    'evaal': 'compete live: run the graph against an EvaalAPI server (online or --offline)',
    'evaal-server': 'serve GetSensorData logs as EvaalAPI trials (a local test server)',
}


def command_module(name: str):
    return importlib.import_module(f'ipin_loc_nodes.commands.{name.replace("-", "_")}')


def package_version() -> str:
    try:
        return version('ipin_loc_nodes')
    except PackageNotFoundError:  # a source tree that was never installed
        return 'unknown'


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the command docstrings' paragraphs and adds '(default: X)' to every option whose
    help does not say its default already (a None or False default says nothing)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ''
        default = action.default
        says_nothing = default is None or default is False or default == argparse.SUPPRESS \
            or (isinstance(default, (str, list, tuple)) and not default)
        if 'default' in text or says_nothing or not action.option_strings:
            return text
        shown = action.default
        if isinstance(shown, (list, tuple)):
            shown = ' '.join(map(str, shown))
        return f'{text} (default: {str(shown).replace("%", "%%")})'


class Parser(argparse.ArgumentParser):
    """argparse with the one error line: `ipin-loc CMD: what went wrong`, exit status 2."""

    def error(self, message: str):
        self.print_usage(sys.stderr)
        self.exit(2, f'{self.prog}: {message}\n')


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; the arguments of the command named in argv (all of them when None)."""
    parser = Parser(
        prog='ipin-loc', formatter_class=HelpFormatter,
        description='Smartphone indoor localization as a ROS 2 graph: deep PDR + WiFi VAE + '
        'Kalman fusion + map-free projection.',
    )
    parser.add_argument('--version', action='version', version=f'ipin-loc {package_version()}')
    sub = parser.add_subparsers(dest='command', metavar='<command>', required=True,
                                parser_class=Parser)
    chosen = set(COMMANDS) if argv is None else {a for a in argv if a in COMMANDS}
    for name, text in COMMANDS.items():
        cmd = sub.add_parser(name, help=text, formatter_class=HelpFormatter)
        if name in chosen:
            module = command_module(name)
            cmd.description = module.__doc__
            module.add_arguments(cmd)
            cmd.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:  # bare `ipin-loc`: the list of commands
        build_parser([]).print_help()
        return 0
    args = build_parser(argv[:1] if argv and not argv[0].startswith('-') else []).parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except CommandError as exc:
        print(f'ipin-loc {args.command}: {exc}', file=sys.stderr)
        return exc.exit_status
    except Exception as exc:  # a bug: one line for the user, the traceback on request
        if os.environ.get('IPIN_LOC_DEBUG'):
            raise
        print(f'ipin-loc {args.command}: internal error: {type(exc).__name__}: {exc} '
              '(IPIN_LOC_DEBUG=1 shows the traceback)', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
