"""Scale: the five nodes in one process, and several phones (namespaced graphs) per run; every
phone's track equal to the batch path's."""

from __future__ import annotations

import shutil
import threading

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import Harness, wait_for

from ipin_loc_nodes.cli import main
from ipin_loc_nodes.data.estimates import read_est_csv
from ipin_loc_nodes.node_common import new_executor, spin
from ipin_loc_nodes.runtime.container import build


def test_single_process_runs_two_phones_each_equal_to_batch(ros_env, sim_dir, tiny_bundle,
                                                             tmp_path, capsys):
    logs = tmp_path / 'logs'
    logs.mkdir()
    for name in ('phone_a', 'phone_b'):
        shutil.copy(sim_dir / 'sim_test_01.txt', logs / f'{name}.txt')
    assert main(['run', '--model', str(tiny_bundle), '--log', str(logs / 'phone_a.txt'),
                 '--out', str(tmp_path / 'batch.csv'), '--batch']) == 0
    out = tmp_path / 'out'
    rc = main(['run', '--model', str(tiny_bundle), '--log', str(logs), '--out', str(out),
               '--single-process', '--domain-id', ros_env['ROS_DOMAIN_ID'], '--quiet',
               '--timeout', '400'])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert '[run] starting 2 graphs of five nodes in one process' in captured.err
    assert captured.out.count('ipin-loc run: ') == 2
    batch = read_est_csv(tmp_path / 'batch.csv')
    for name in ('phone_a', 'phone_b'):
        est = read_est_csv(out / f'{name}.csv')
        assert len(est) == len(batch) > 100
        assert np.array_equal(est.t, batch.t) and np.array_equal(est.floor, batch.floor)
        assert float(np.max(np.hypot(est.x - batch.x, est.y - batch.y))) <= 1e-6


def test_container_builds_namespaced_nodes_with_their_own_diagnostics(ros_env, tiny_bundle):
    """One context, two namespaces: ten nodes, each reporting as ipin_loc/<ns>/<node>."""
    context = rclpy.Context()
    rclpy.init(context=context, args=[])
    harness = Harness()
    names: set[str] = set()
    harness.node.create_subscription(DiagnosticArray, '/diagnostics',
                                     lambda m: names.update(s.name for s in m.status), 10)
    nodes = build(str(tiny_bundle), ['phone_00', 'phone_01'], {}, context=context)
    executor = new_executor('single', context)
    try:
        assert sorted(n.get_fully_qualified_name() for n in nodes)[:2] == [
            '/phone_00/deep_pdr', '/phone_00/imu_windower']
        for node in nodes:
            executor.add_node(node)
        # spun, the nodes publish their diagnostics every second (a publish before the
        # harness has matched them would be lost)
        threading.Thread(target=spin, args=(executor,), daemon=True).start()
        wait_for(lambda: len(names) >= 10, 60, 'diagnostics of ten nodes')
        assert 'ipin_loc/phone_01/kalman_fusion' in names
    finally:
        executor.shutdown(timeout_sec=1.0)
        for node in nodes:
            node.destroy_node()
        harness.close()
        context.try_shutdown()
