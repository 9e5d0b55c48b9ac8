"""A busy graph stopped, several ways, logs no FATAL, traceback or 'context is invalid' in any
node (issue 19: at the end of a run at --max, kalman_fusion logged `[FATAL] Exception in
'timers' callback` from `release` while its context shut down, then "publisher's context is
invalid"): SIGINT to five processes in the middle of a fast replay (50x: more messages than the
nodes handle, as at --max, which now plays the test walk in 2 s), SIGTERM to the single process,
and the end of an `ipin-loc run`."""

from __future__ import annotations

import signal
import threading
import time

import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from ros_harness import Harness, Lines, wait_for

from ipin_loc_msgs_py import qos, topics

from ipin_loc_nodes.bag.converter import convert
from ipin_loc_nodes.bag.player import PlayOptions, play
from ipin_loc_nodes.cli import main
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.runtime.process_graph import ProcessGraph

NOT_CLEAN = ('Traceback', 'FATAL', 'context is invalid', 'Exception in', 'Error occurred at')


def assert_clean(log: str) -> None:
    bad = [line for line in log.splitlines() if any(word in line for word in NOT_CLEAN)]
    assert not bad, '\n'.join(bad[:20])


@pytest.fixture(scope='module')
def mcap(sim_dir, tiny_bundle, tmp_path_factory):
    out = tmp_path_factory.mktemp('shutdown') / 'walk.mcap'
    convert(sim_dir / 'sim_test_01.txt', out, datum=Model.load(tiny_bundle).frame)
    return out


@pytest.mark.parametrize('single, sig', [(False, signal.SIGINT), (True, signal.SIGTERM)],
                         ids=['five-processes-sigint', 'single-process-sigterm'])
def test_stopping_a_busy_graph_is_quiet(single, sig, mcap, tiny_bundle, ros_env):
    lines: list[str] = []
    graph = ProcessGraph(tiny_bundle, env=ros_env, out=Lines(lines), single_process=single,
                         qos_mode=qos.REPLAY, overrides={'kalman_fusion': {'replay': True}})
    harness = Harness()
    stop = threading.Event()
    played: list = []
    try:
        harness.watch_diagnostics()
        poses = harness.collect(PoseWithCovarianceStamped, topics.PROJECTED_POSE)  # its reader
        graph.start()
        harness.wait_ready(topics.NODE_OUTPUT, timeout=180)
        # every reader of every sensor topic matched first (as `ipin-loc run` waits): a scan
        # played before wifi_locator matched would leave the fusion waiting for its answer
        sensors = (topics.IMU, topics.MAGNETIC_FIELD, topics.PRESSURE, topics.WIFI)
        counts = tuple((t, topics.graph_readers(t)) for t in sensors)
        options = PlayOptions(rate=50.0, wait_for_subscribers=sensors, subscriber_counts=counts,
                              wait_timeout=30.0, ack_timeout=2.0)
        player = threading.Thread(target=lambda: played.append(
            play(mcap, options, stop=stop)), daemon=True)
        player.start()
        wait_for(lambda: len(poses) >= 5, timeout=60.0, what='the first final poses')
        time.sleep(0.5)  # in the middle of the replay (4 s of it): every node busy
        assert graph.dead() == {} and player.is_alive()
        for proc in graph.nodes.values():
            proc.signal(sig)
        codes = graph.stop(timeout=20.0)
    finally:
        stop.set()
        graph.stop()
        harness.close()
    assert set(codes.values()) == {0}, (codes, ''.join(lines)[-3000:])
    assert_clean(''.join(lines))


def test_the_end_of_a_run_is_quiet(sim_dir, tiny_bundle, tmp_path, capfd, ros_env):
    """`ipin-loc run --max` stops its graph once the last row is in: every node's lines (on
    stderr) are clean."""
    out = tmp_path / 'EST.csv'
    rc = main(['run', '--model', str(tiny_bundle), '--log', str(sim_dir / 'sim_test_01.txt'),
               '--out', str(out), '--max', '--single-process', '--domain-id',
               ros_env['ROS_DOMAIN_ID'], '--no-progress'])
    captured = capfd.readouterr()
    assert rc == 0, captured.err[-3000:]
    assert '[container]' in captured.err  # the node lines were there to check
    assert_clean(captured.err)
