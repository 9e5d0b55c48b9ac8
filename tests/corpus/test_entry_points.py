"""Every entry point against the corpus of bad files (tests/corpus/badfiles.py): `info`,
`convert`, `play`, `run --batch`, `run`, `evaal`, `evaal-server` and each node each give a
one-line error (or counted skips) and never a traceback (issue 19). The commands run in this
process through cli.main; nothing here starts a node but the test of node start-ups."""

from __future__ import annotations

import subprocess

import pytest
from corpus.badfiles import (
    HOSTILE_STATES,
    HOSTILE_WALK_SKIPS,
    NOT_LOCALIZABLE,
    ScriptedServer,
    bad_bundles,
    bad_logs,
    bad_mcaps,
    damaged_logs,
    lying_bag_dir,
    write_log,
)

from ipin_loc_nodes.bag.converter import convert
from ipin_loc_nodes.cli import main
from ipin_loc_nodes.data.getsensordata import parse_logfile, split_lines
from ipin_loc_nodes.evaal.protocol import line_timestamp
from ipin_loc_nodes.runtime.process_graph import node_command


@pytest.fixture(scope='module')
def logs(tmp_path_factory):
    return bad_logs(tmp_path_factory.mktemp('bad_logs'))


@pytest.fixture(scope='module')
def walks(sim_dir, tmp_path_factory):
    lines = split_lines((sim_dir / 'sim_test_01.txt').read_text())
    t0 = line_timestamp(next(line for line in lines if line.startswith('POSI;')))

    def first(seconds: float) -> list[str]:  # the log's first seconds after its first landmark
        return [line for line in lines if (line_timestamp(line) or 0.0) < t0 + seconds]
    folder = tmp_path_factory.mktemp('walks')
    out = damaged_logs(folder, first(80.0))
    out['short_walk'] = write_log(folder / 'short_walk.txt', first(30.0), header=False)
    return out


@pytest.fixture(scope='module')
def mcaps(walks, tiny_bundle, tmp_path_factory):
    from ipin_loc_nodes.data.model import Model

    folder = tmp_path_factory.mktemp('mcaps')
    good = folder / 'good.mcap'
    convert(walks['walk'], good, datum=Model.load(tiny_bundle).frame)
    out = bad_mcaps(folder / 'bad', good)
    out['lying_bag_dir'] = lying_bag_dir(folder / 'lying', good)
    return out


@pytest.fixture(scope='module')
def bundles(tiny_bundle, tmp_path_factory):
    return bad_bundles(tmp_path_factory.mktemp('bad_bundles'), tiny_bundle)


def one_line_error(capsys, rc: int, command: str) -> str:
    """The command failed with exactly one line on stderr, its own, and no traceback."""
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert rc != 0, captured
    assert len(lines) == 1 and lines[0].startswith(f'ipin-loc {command}: '), captured.err
    assert 'internal error' not in lines[0] and 'Traceback' not in captured.out, lines[0]
    return lines[0]


def test_info(logs, walks, capsys):
    for name, path in logs.items():
        rc = main(['info', str(path)])
        if name in NOT_LOCALIZABLE:
            assert rc == 0 and '(missing)' in capsys.readouterr().out
        else:
            one_line_error(capsys, rc, 'info')
    assert main(['info', str(walks['hostile_walk'])]) == 0
    out = capsys.readouterr().out
    for reason in HOSTILE_WALK_SKIPS:
        assert f'  {reason}: ' in out, reason


def test_convert(logs, walks, tmp_path, capsys):
    for name, path in logs.items():
        out = tmp_path / f'{name}.mcap'
        rc = main(['convert', str(path), str(out), '--log-frame'])
        if name in NOT_LOCALIZABLE:
            assert rc == 0 and out.is_file()
            capsys.readouterr()
        else:
            one_line_error(capsys, rc, 'convert')
            assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.suffix != '.mcap']  # no temporary left
    log = walks['hostile_walk']
    before = log.read_bytes()
    one_line_error(capsys, main(['convert', str(log), str(log), '--log-frame']), 'convert')
    assert log.read_bytes() == before  # main: the log replaced by an MCAP
    assert main(['convert', str(log), str(tmp_path / 'walk.mcap'), '--log-frame']) == 0


def test_damaged_walk_gives_the_walks_estimates(walks, tiny_bundle, tmp_path, capsys):
    """Hostile lines are counted skips: the batch path's EST.csv is the clean walk's, byte for
    byte (the streaming path is the same code: tests/system/test_graph.py)."""
    skipped = {r: n - parse_logfile(walks['walk']).skipped[r]
               for r, n in parse_logfile(walks['hostile_walk']).skipped.items()}
    assert skipped == HOSTILE_WALK_SKIPS
    outs = []
    for name in ('walk', 'hostile_walk'):
        outs.append(tmp_path / f'{name}.csv')
        assert main(['run', '--batch', '--model', str(tiny_bundle), '--log', str(walks[name]),
                     '--out', str(outs[-1])]) == 0
    assert outs[0].read_bytes() == outs[1].read_bytes() and len(outs[0].read_bytes()) > 1000


def test_run_batch(logs, tiny_bundle, tmp_path, capsys):
    for name, path in logs.items():
        out = tmp_path / f'{name}.csv'
        line = one_line_error(capsys, main(['run', '--batch', '--model', str(tiny_bundle),
                                            '--log', str(path), '--out', str(out)]), 'run')
        assert not out.exists(), name
        if name in NOT_LOCALIZABLE:  # main: '0 rows', exit 0
            assert 'no ACCE and no MAGN line' in line and 'missing sensors' in line


def test_run_refuses_to_overwrite_inputs(walks, tiny_bundle, tmp_path, capsys):
    log = walks['walk']
    before = log.read_bytes()
    for extra in (['--batch'], []):
        line = one_line_error(capsys, main(['run', *extra, '--model', str(tiny_bundle),
                                            '--log', str(log), '--out', str(log)]), 'run')
        assert 'is the input' in line and log.read_bytes() == before  # main: an empty CSV
    a, b = tmp_path / 'a' / 'x.txt', tmp_path / 'b' / 'x.txt'
    for path in (a, b):
        write_log(path, split_lines(before.decode()), header=False)
    line = one_line_error(capsys, main(['run', '--batch', '--model', str(tiny_bundle), '--log',
                                        str(a), '--log', str(b), '--out', str(tmp_path / 'o')]),
                          'run')
    assert 'would both be written to' in line and not (tmp_path / 'o').exists()


def test_run_streaming_stops_before_any_node(logs, mcaps, tiny_bundle, tmp_path, capsys,
                                             ros_env):
    inputs = {**logs, **{f'{k}.mcap': v for k, v in mcaps.items() if v.suffix == '.mcap'}}
    for name, path in inputs.items():
        out = tmp_path / f'{name}.csv'
        line = one_line_error(capsys, main(['run', '--model', str(tiny_bundle), '--log',
                                            str(path), '--out', str(out), '--quiet',
                                            '--no-progress']), 'run')
        assert str(path) in line or 'not found' in line, line  # the log it refuses
        assert not out.exists(), name


def test_play(mcaps, capsys, ros_env):
    for name, path in mcaps.items():
        line = one_line_error(capsys, main(['play', str(path), '--max']), 'play')
        assert 'Beautiful is better' not in line, name
    good = mcaps['truncated_half'].parent.parent / 'good.mcap'
    for option in (['--clock-hz', '1e12'], ['--rate', 'nan'], ['--start', 'inf']):
        one_line_error(capsys, main(['play', str(good), *option]), 'play')  # main: ZeroDivision


def test_evaal_against_hostile_servers(tiny_bundle, tmp_path, capsys, ros_env, monkeypatch):
    import functools

    from ipin_loc_nodes.evaal import client, session

    monkeypatch.setattr(session, 'EvaalClient', functools.partial(client.EvaalClient,
                                                                  backoff_s=0.0, retries=2))
    for name, answer in HOSTILE_STATES.items():
        with ScriptedServer(answer) as server:
            line = one_line_error(capsys, main([
                'evaal', '--server', server.base_url, '--trial', 't', '--model',
                str(tiny_bundle), '--quiet', '--max']), 'evaal')
        assert server.base_url in line or 'position' in line, (name, line)


def test_evaal_server_on_bad_logs(logs, capsys):
    for name, path in logs.items():
        if name in NOT_LOCALIZABLE:  # a trial of WiFi lines: it would serve it
            continue
        one_line_error(capsys, main(['evaal-server', str(path), '--port', '0']), 'evaal-server')


def unread(bundle) -> set[str]:
    """The damaged bundles whose damage nothing of the graph or the batch path reads: the
    kNN (ablation only), and the network when Weinberg is the bundle's default PDR."""
    from ipin_loc_nodes.data.model import Model

    out = {'truncated_knn', 'nan_arrays'}
    if Model.load(bundle).default_pdr != 'deep':
        out.add('truncated_pdr')
    return out


def test_commands_on_bad_bundles(bundles, walks, tiny_bundle, tmp_path, capsys, ros_env):
    unread_ = unread(tiny_bundle)
    for name, bundle in bundles.items():
        out = tmp_path / f'{name}.csv'
        rc = main(['run', '--batch', '--model', str(bundle), '--log',
                   str(walks['short_walk']), '--out', str(out)])
        if name in unread_:
            assert rc == 0, name
            capsys.readouterr()
        else:
            line = one_line_error(capsys, rc, 'run')
            assert str(bundle) in line and not out.exists(), (name, line)
        rc = main(['convert', str(walks['short_walk']), str(tmp_path / f'{name}.mcap'),
                   '--model', str(bundle)])  # only the frame of the manifest: it may do
        if rc:
            one_line_error(capsys, rc, 'convert')
        capsys.readouterr()


def test_each_node_refuses_a_bad_bundle_in_one_line(bundles, tiny_bundle, ros_env):
    """In process: every node class, every damaged bundle -> StartupError or BundleError
    (what run_node prints as one 'cannot start' line); one real process checks the line."""
    import rclpy
    from rclpy.parameter import Parameter

    from ipin_loc_msgs_py.topics import NODES

    from ipin_loc_nodes.data.model_bundle import BundleError
    from ipin_loc_nodes.node_common import StartupError
    from ipin_loc_nodes.runtime.container import _class_of

    context = rclpy.Context()
    rclpy.init(context=context, args=[])
    try:
        for name, bundle in bundles.items():
            refused = 0
            for node in NODES:
                try:
                    _class_of(node)(parameter_overrides=[Parameter('model_dir',
                                                                   value=str(bundle))],
                                    context=context).destroy_node()
                except (StartupError, BundleError):
                    refused += 1
            assert refused or name in unread(tiny_bundle), f'{name}: every node started'
    finally:
        context.try_shutdown()
    proc = subprocess.run(node_command('wifi_locator', bundles['truncated_wifi']),
                          env=ros_env, capture_output=True, text=True, timeout=120)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith('wifi_locator: cannot start: ') and 'wifi.npz' in lines[0]
