"""What the ROS tests share: a test node in a fresh context, node processes, test messages.

Imported by tests under nodes/ and system/ (tests/ is on sys.path through conftest.py).
"""

from __future__ import annotations

import signal
import subprocess
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from sensor_msgs.msg import Imu, MagneticField

from ipin_loc_msgs_py import qos, topics

from ipin_loc_nodes.conversions import header
from ipin_loc_nodes.diagnostics import diagnostic_values
from ipin_loc_nodes.runtime.process_graph import node_command


class Harness:
    """A test node in a fresh context, spun in a thread; helpers to publish and collect."""

    def __init__(self) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=[])
        self.node = rclpy.create_node('test_harness', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

        def spin() -> None:
            try:
                self.executor.spin()
            except ExternalShutdownException:
                pass

        self.thread = threading.Thread(target=spin, daemon=True)
        self.thread.start()
        self.diagnostics: dict[str, dict[str, str]] = {}

    def publisher(self, msg_type, topic: str, qos_profile=None):
        return self.node.create_publisher(msg_type, topic, qos_profile or qos.STREAM)

    def collect(self, msg_type, topic: str, qos_profile=None) -> list:
        got: list = []
        self.node.create_subscription(msg_type, topic, got.append, qos_profile or qos.STREAM)
        return got

    def watch_diagnostics(self) -> None:
        def on(msg) -> None:
            for status in msg.status:
                self.diagnostics[status.name] = {**diagnostic_values(status),
                                                 '_level': int.from_bytes(status.level, 'little')
                                                 if isinstance(status.level, bytes)
                                                 else int(status.level),
                                                 '_message': status.message}

        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on, qos.DIAGNOSTICS)

    def wait_ready(self, outputs: dict[str, str], timeout: float = 90.0) -> None:
        """Until each node's /diagnostics reports its output topic matched (node -> topic)."""
        for name, topic in outputs.items():
            wait_for(lambda n=name, t=topic: int(self.diagnostics.get(f'ipin_loc/{n}', {})
                                                 .get(f'matched {t}', 0)) >= 1,
                     timeout, f'{name} ready')

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def wait_for(predicate, timeout: float = 20.0, what: str = 'condition') -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f'timed out after {timeout} s waiting for {what}')
        time.sleep(0.02)


def start_node(name: str, env: dict, model_dir=None, **params) -> subprocess.Popen:
    """One node process; in replay QoS (lossless, as under `ipin-loc run`) unless qos= says."""
    params.setdefault('qos', qos.REPLAY)
    return subprocess.Popen(node_command(name, model_dir, overrides=params), env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop_node(proc: subprocess.Popen, wait_exit: bool = False) -> str:
    """SIGINT the node (or, with wait_exit, wait for it to end on its own); its output."""
    if wait_exit:
        try:
            return proc.communicate(timeout=60)[0]
        except subprocess.TimeoutExpired:
            pass
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=30)  # a loaded machine: generous
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


class Lines:
    """A text stream that keeps lines (a process graph's prefixed output)."""

    def __init__(self, lines: list) -> None:
        self.lines = lines

    def write(self, text: str) -> None:
        self.lines.append(text)

    def flush(self) -> None:
        pass


def imu_msg(t: float, accel, gyro, quat) -> Imu:
    msg = Imu(header=header(t, topics.PHONE_FRAME))
    (msg.linear_acceleration.x, msg.linear_acceleration.y,
     msg.linear_acceleration.z) = (float(v) for v in accel)
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = (
        float(v) for v in gyro)
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (
        float(v) for v in quat)
    return msg


def mag_msg(t: float, field) -> MagneticField:
    msg = MagneticField(header=header(t, topics.PHONE_FRAME))
    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (float(v) for v in field)
    return msg
