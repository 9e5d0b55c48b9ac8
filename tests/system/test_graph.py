"""End-to-end graph tests: five node processes on a simulated log, streaming == batch, faults.

Each test uses its own ROS_DOMAIN_ID; the tiny bundle is trained once per session (conftest).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from ros_harness import Harness, Lines, wait_for
from rosbags.highlevel import AnyReader

from ipin_loc_msgs_py import topics

from ipin_loc_nodes.bag.converter import convert
from ipin_loc_nodes.bag.player import PlayOptions, play
from ipin_loc_nodes.cli import main
from ipin_loc_nodes.data.estimates import read_est_csv
from ipin_loc_nodes.data.getsensordata import parse_logfile
from ipin_loc_nodes.data.model import Model
from ipin_loc_nodes.offline.evaluation import score_log
from ipin_loc_nodes.runtime.process_graph import ProcessGraph

TOL_M = 1e-6


def _test_log(sim_dir: Path) -> Path:
    return sim_dir / 'sim_test_01.txt'


@pytest.fixture(scope='module')
def batch_csv(sim_dir, tiny_bundle, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp('batch') / 'EST.csv'
    assert main(['run', '--model', str(tiny_bundle), '--log', str(_test_log(sim_dir)),
                 '--out', str(out), '--batch']) == 0
    return out


def _assert_same_track(a_path: Path, b_path: Path) -> float:
    a, b = read_est_csv(a_path), read_est_csv(b_path)
    assert len(a) == len(b) > 100
    assert np.array_equal(a.t, b.t) and np.array_equal(a.floor, b.floor)
    diff = float(np.max(np.hypot(a.x - b.x, a.y - b.y)))
    assert diff <= TOL_M, f'streaming differs from batch by {diff} m'
    assert float(np.max(np.abs(a.z - b.z))) <= TOL_M
    return diff


@pytest.mark.parametrize('speed', [['--max'], ['--rate', '10']], ids=['max', 'rate10'])
def test_streaming_equals_batch(speed, ros_env, sim_dir, tiny_bundle, batch_csv, tmp_path,
                                capsys):
    out = tmp_path / 'EST.csv'
    record = tmp_path / 'poses.mcap'
    argv = ['run', '--model', str(tiny_bundle), '--log', str(_test_log(sim_dir)),
            '--out', str(out), '--domain-id', ros_env['ROS_DOMAIN_ID'], '--quiet',
            '--timeout', '240', *speed]
    if speed == ['--max']:
        argv += ['--record', str(record)]
    rc = main(argv)
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    print(captured.out)
    # progress on stderr: start-up, playback (a [play] line every 5 s when not on a terminal:
    # the 20 s of playback at --rate 10 have some), the end
    lines = captured.err.splitlines()
    for prefix in ('[run] starting the five nodes', '[run] graph ready after', '[run] played ',
                   *(['[play] '] if speed == ['--rate', '10'] else [])):
        assert any(line.startswith(prefix) for line in lines), (prefix, captured.err)
    _assert_same_track(batch_csv, out)
    score = score_log(parse_logfile(_test_log(sim_dir)), read_est_csv(out))
    assert float(np.mean(score.errors)) < 25.0  # tiny model; the real numbers are in the report
    if speed == ['--max']:
        _assert_recording_agrees(record, read_est_csv(out), parse_logfile(_test_log(sim_dir)))


def _assert_recording_agrees(record: Path, est, log) -> None:
    """The --record file, read by rosbags: every output, /tf and /diagnostics, agreeing with
    EST.csv (NavSatFix, Path) and with each other (Odometry, the map -> odom transforms)."""
    with AnyReader([record]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        msgs: dict[str, list] = {}
        for conn, t_ns, raw in reader.messages():
            msgs.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    stamp = lambda m: m.header.stamp.sec + m.header.stamp.nanosec * 1e-9  # noqa: E731
    assert counts[topics.PROJECTED_POSE] == len(est)
    assert counts[topics.PDR_POSE] > counts[topics.FUSED_POSE] > 0
    # every scan answered once: a fix, or a /wifi/no_fix (never a pose at (0, 0))
    assert counts[topics.WIFI_POSE] + counts.get(topics.WIFI_NO_FIX, 0) == len(log.wifi)
    assert counts[topics.DIAGNOSTICS] > 0
    fixes = [m for _, m in msgs[topics.PROJECTED_FIX]]
    assert len(fixes) == len(est)
    assert np.allclose([f.latitude for f in fixes], est.lat, rtol=0, atol=1e-12)
    assert np.allclose([f.longitude for f in fixes], est.lon, rtol=0, atol=1e-12)
    assert np.array_equal([f.altitude for f in fixes], est.z)
    path = msgs[topics.PROJECTED_PATH][-1][1]
    n = len(path.poses)
    assert n > 0 and np.array_equal([p.pose.position.x for p in path.poses], est.x[:n])
    odometry = [m for _, m in msgs[topics.PDR_ODOM]]
    pdr = [m for _, m in msgs[topics.PDR_POSE]]
    assert len(odometry) == len(pdr) and odometry[-1].child_frame_id == topics.PHONE_FRAME
    assert [o.pose.pose.position.x for o in odometry] == [p.pose.pose.position.x for p in pdr]
    tf = [(m.transforms[0].header.frame_id, m.transforms[0].child_frame_id, m.transforms[0])
          for _, m in msgs[topics.TF]]
    map_odom = [t for parent, child, t in tf if (parent, child) == ('map', 'odom')]
    assert len(map_odom) == counts[topics.FUSED_POSE]
    assert sum(1 for p, c, _ in tf if (p, c) == ('odom', 'phone')) == len(pdr)
    # map -> odom composed with the odom position at t (the PDR, linear in between) is the
    # fused pose at t
    t_pdr = np.array([stamp(p) for p in pdr])
    x_pdr = np.array([p.pose.pose.position.x for p in pdr])
    y_pdr = np.array([p.pose.pose.position.y for p in pdr])
    for (_, fused), transform in zip(msgs[topics.FUSED_POSE], map_odom):
        t = stamp(fused)
        assert stamp(transform) == t
        ox, oy = np.interp(t, t_pdr, x_pdr), np.interp(t, t_pdr, y_pdr)
        q = transform.transform.rotation
        yaw = 2 * np.arctan2(q.z, q.w)
        tx = transform.transform.translation.x + np.cos(yaw) * ox - np.sin(yaw) * oy
        ty = transform.transform.translation.y + np.sin(yaw) * ox + np.cos(yaw) * oy
        p = fused.pose.pose.position
        assert abs(tx - p.x) < 1e-6 and abs(ty - p.y) < 1e-6


def test_run_fails_with_a_reason_when_a_node_dies(ros_env, sim_dir, tiny_bundle, tmp_path,
                                                  capsys):
    """A parameter file that kalman_fusion refuses: it exits at start-up and run says so."""
    params = tmp_path / 'params.yaml'
    params.write_text('kalman_fusion:\n  ros__parameters:\n    stale_after_s: oops\n')
    rc = main(['run', '--model', str(tiny_bundle), '--log', str(_test_log(sim_dir)),
               '--out', str(tmp_path / 'EST.csv'), '--params', str(params), '--quiet',
               '--domain-id', ros_env['ROS_DOMAIN_ID']])
    err = capsys.readouterr().err
    assert rc == 1 and 'node died at start-up: kalman_fusion (exit 2)' in err, err
    assert "parameter 'stale_after_s'" in err
    assert not (tmp_path / 'EST.csv').exists()


def test_graph_command_prefixes_lines_and_stops_cleanly_on_sigterm(ros_env, tiny_bundle):
    proc = subprocess.Popen([sys.executable, '-m', 'ipin_loc_nodes.cli', 'graph', '--model',
                             str(tiny_bundle)], env=ros_env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 90
        children = []
        while time.monotonic() < deadline:
            children = psutil.Process(proc.pid).children(recursive=True)
            if len(children) >= 5:
                break
            time.sleep(0.2)
        assert len(children) == 5
        # A node's first log line (after its model loads; slow on a busy machine).
        while time.monotonic() < deadline and not any(
                ln.startswith(('[kalman_fusion]', '[deep_pdr]')) for ln in lines):
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        reader.join(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    out = ''.join(lines)
    assert proc.returncode == 0, out
    assert 'started imu_windower, deep_pdr, wifi_locator, kalman_fusion, projection' in out
    assert '[kalman_fusion]' in out or '[deep_pdr]' in out
    gone, alive = psutil.wait_procs(children, timeout=5)
    assert not alive, f'orphans: {alive}'


def test_fusion_goes_on_without_a_killed_wifi_locator_and_resumes(ros_env, sim_dir, tiny_bundle,
                                                                  tmp_path):
    """Kill wifi_locator mid-run: fused poses keep coming from PDR alone, their covariance
    grows, /diagnostics reports /wifi/pose stale; restarted, its fixes come back."""
    mcap = tmp_path / 'log.mcap'
    convert(_test_log(sim_dir), mcap, datum=Model.load(tiny_bundle).frame)
    log_lines = []
    graph = ProcessGraph(tiny_bundle, env=ros_env, out=Lines(log_lines), qos_mode='replay',
                  # dead reckoning alone while WiFi is gone, in the position-only filter: the
                  # path constraint bounds the covariance, and the heading-bias state (an EKF)
                  # moves variance between x and y as the walk turns, so per axis it may shrink
                  overrides={'kalman_fusion': {'lag': 1.0, 'stale_after_s': 2.0,
                                               'path_sigma_m': 0.0,
                                               'heading_bias_sigma_deg': 0.0}})
    harness = Harness()
    harness.watch_diagnostics()
    fused = harness.collect(PoseWithCovarianceStamped, topics.FUSED_POSE)
    fusion = 'ipin_loc/kalman_fusion'
    player = None
    try:
        graph.start()
        harness.wait_ready({n: t for n, t in topics.NODE_OUTPUT.items() if n != 'projection'})
        player = threading.Thread(target=play, args=(mcap, PlayOptions(rate=4.0)),
                                  kwargs={'node': harness.node}, daemon=True)
        player.start()
        wait_for(lambda: len(fused) > 40, 60, 'fused poses with WiFi')

        def wifi_received() -> int:
            return int(harness.diagnostics[fusion].get(f'received {topics.WIFI_POSE}', 0))

        graph.stop_node('wifi_locator', sig=signal.SIGKILL)
        wait_for(lambda: topics.WIFI_POSE in harness.diagnostics[fusion].get('stale', ''), 20,
                 'stale /wifi/pose in diagnostics')
        n_killed, wifi_at_kill = len(fused), wifi_received()
        wait_for(lambda: len(fused) > n_killed + 20, 30, 'fused poses without WiFi')
        outage = np.array([[p.pose.covariance[0], p.pose.covariance[7]]
                           for p in fused[n_killed:]])
        assert np.all(np.diff(outage, axis=0) >= 0), 'covariance must not shrink on PDR alone'
        assert np.all(outage[-1] > outage[0]), 'covariance must grow on PDR alone'
        assert wifi_received() == wifi_at_kill
        assert 'scan' in harness.diagnostics[fusion]['went on without']
        assert harness.diagnostics[fusion]['_level'] == 1  # WARN

        graph.start_node('wifi_locator')
        wait_for(lambda: wifi_received() > wifi_at_kill, 60, 'WiFi fixes after the restart')
    finally:
        if player is not None:
            player.join(90)
        harness.close()
        graph.stop()
    assert not player.is_alive()
