"""One CLI style for every command: help text and defaults on every option, exit status 2 for
usage errors and 1 for failures, one error line `ipin-loc CMD: what went wrong: where`,
nothing created before the arguments are checked, --version, bare `ipin-loc` is the help."""

from __future__ import annotations

import argparse
import re

import pytest

from ipin_loc_nodes.cli import COMMANDS, build_parser, main


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_bare_command_prints_the_help_and_version_is_known(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    assert out.startswith('usage: ipin-loc') and all(name in out for name in COMMANDS)
    with pytest.raises(SystemExit) as done:
        main(['--version'])
    assert done.value.code == 0
    assert re.fullmatch(r'ipin-loc \d+\.\d+\.\d+\n', capsys.readouterr().out)


def test_every_option_has_help_and_shows_its_default():
    for name, parser in _subparsers(build_parser()).items():
        formatter = parser._get_formatter()
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help, f'{name} {action.option_strings or action.dest}: no help text'
            if not action.option_strings or action.default in (None, False, '', [], ()):
                continue
            text = formatter._expand_help(action)
            assert 'default' in text, f'{name} {action.option_strings}: default not shown'


def _error_line(err: str, command: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith(f'ipin-loc {command}: ')]
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize('argv', [
    ['run', '--model', 'M', '--log', 'L', '--out', 'E', '--rate', '0'],
    ['play', 'x.mcap', '--rate', '-1'],
    ['evaal', '--server', 'http://h/', '--trial', 't', '--model', 'M', '--horizon', '0'],
    ['train', '--logs', 'L', '--out', 'M', '--labelled-fraction', '2'],
    ['convert', 'LOG.txt', 'OUT.mcap'],  # no frame chosen
    ['plot', '--log', 'LOG.txt', '--out', 'x.png'],  # neither --est nor --model
    ['simulate', '--out', 'sim', '--walk-duration', '10'],
    ['demo', '--epochs', '0'],
    ['graph', '--model', 'M', '--domain-id', '500'],
    ['run', '--model', 'M', '--log', 'L', '--out', 'E', '--domain-id', '-1'],
    ['run', '--model', 'M'],  # argparse: required arguments missing
    ['info'],
])
def test_usage_errors_exit_2_with_one_line(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own checks
        rc = exc.code
    assert rc == 2
    _error_line(capsys.readouterr().err, argv[0])
    assert list(tmp_path.iterdir()) == [], 'nothing may be created before the checks'


@pytest.mark.parametrize('argv', [
    ['info', '{nope}'],
    ['convert', '{nope}', 'out.mcap', '--log-frame'],
    ['play', '{nope}'],
    ['train', '--logs', '{nope}', '--out', 'model'],
    ['run', '--model', '{nope}', '--log', '{nope}', '--out', 'EST.csv'],
    ['run', '--batch', '--model', '{nope}', '--log', '{nope}', '--out', 'EST.csv'],
    ['eval', '--log', '{nope}', '--est', 'EST.csv'],
    ['plot', '--log', '{nope}', '--est', 'EST.csv', '--out', 'x.png'],
    ['ablate', '--data', '{nope}'],
    ['graph', '--model', '{nope}'],
    ['demo', '--data', '{nope}'],
    ['evaal', '--server', 'http://127.0.0.1:9/', '--trial', 't', '--model', '{nope}'],
    ['evaal-server', '{nope}'],
])
def test_a_missing_input_exits_1_naming_it_once(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    nope = tmp_path / 'nope' / 'nothing.txt'
    assert main([a.replace('{nope}', str(nope)) for a in argv]) == 1
    line = _error_line(capsys.readouterr().err, argv[0])
    assert re.fullmatch(rf'ipin-loc {argv[0]}: [^:]+(: .+)?: {re.escape(str(nope))}\S*', line), \
        line
    assert line.count(str(nope)) == 1 and 'Errno' not in line, line
    assert list(tmp_path.iterdir()) == [], 'nothing may be created by a failed command'


def test_simulate_and_demo_share_the_option_names_and_keep_the_old_ones():
    parsers = _subparsers(build_parser())
    new = ['--train-walks', '3', '--test-walks', '2', '--walk-duration', '150',
           '--route-repeats', '2']
    for name in ('simulate', 'demo'):
        args = parsers[name].parse_args([*new, *(['--out', 'x'] if name == 'simulate' else [])])
        assert (args.train_walks, args.test_walks, args.walk_duration, args.route_repeats) == \
            (3, 2, 150.0, 2)
    old = parsers['simulate'].parse_args(['--out', 'x', '--train-logs', '5', '--test-logs', '0',
                                          '--duration', '120'])
    assert (old.train_walks, old.test_walks, old.walk_duration) == (5, 0, 120.0)


def test_run_lag_is_a_warned_no_op(tmp_path, capsys):
    from ipin_loc_nodes.commands.run import check_arguments

    log = tmp_path / 'a.txt'
    log.write_text('x')
    args = _subparsers(build_parser(['run']))['run'].parse_args(
        ['--model', 'M', '--log', str(log), '--out', 'E.csv', '--lag', '9'])
    assert check_arguments(args) == [log]
    assert 'ipin-loc run: warning: --lag has no effect' in capsys.readouterr().err
    args.lag = None
    check_arguments(args)
    assert 'warning' not in capsys.readouterr().err


def test_play_counts_subscribers_per_topic():
    from ipin_loc_nodes.commands.errors import UsageError
    from ipin_loc_nodes.commands.play import wait_counts

    assert wait_counts(('/imu', '/wifi=2')) == (('/imu', '/wifi'), (('/wifi', 2),))
    with pytest.raises(UsageError):
        wait_counts(('/wifi=two',))


def test_library_errors_become_what_then_where():
    from ipin_loc_nodes.commands.errors import UsageError, failure

    err = failure(ValueError('/data/log.txt:12: 3 fields, want 7'))
    assert (err.what, err.where, err.exit_status) == ('3 fields, want 7', '/data/log.txt:12', 1)
    err = failure(FileNotFoundError(2, 'No such file or directory', '/x/y.mcap'), usage=True)
    assert str(err) == 'no such file or directory: /x/y.mcap' and isinstance(err, UsageError)
    assert str(failure(ValueError('initial pose (1, 2) m is 5 km away'))) == \
        'initial pose (1, 2) m is 5 km away'


def test_run_refuses_an_mcap_converted_in_another_frame(sim_dir, tiny_bundle, tmp_path,
                                                        capsys):
    from ipin_loc_nodes.commands.run import check_mcap_frame
    from ipin_loc_nodes.data.model import Model

    log = sim_dir / 'sim_test_01.txt'
    own, model_frame = tmp_path / 'own.mcap', tmp_path / 'model.mcap'
    assert main(['convert', str(log), str(own), '--log-frame']) == 0
    assert main(['convert', str(log), str(model_frame), '--model', str(tiny_bundle)]) == 0
    check_mcap_frame(model_frame, Model.load(tiny_bundle).frame)  # the model's: accepted
    capsys.readouterr()
    assert main(['run', '--model', str(tiny_bundle), '--log', str(own), '--out',
                 str(tmp_path / 'EST.csv')]) == 1
    line = _error_line(capsys.readouterr().err, 'run')
    assert "another frame than the model's" in line and line.endswith(str(own))
    assert not (tmp_path / 'EST.csv').exists()
