"""A subscriber that never reads (run as a separate process): the slow viewer of issue 11.

`python tests/ros_stalled_subscriber.py TOPIC...`: subscribes to each topic with RELIABLE +
KEEP_ALL (the QoS that blocks a KEEP_ALL writer once its reader is full), prints READY, then
sleeps without ever spinning, so nothing is taken out of its reader queues, until killed.
"""

import sys
import time

import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from ipin_loc_nodes.bag.player import message_class

STALLED = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


def main() -> int:
    rclpy.init()
    node = rclpy.create_node('stalled_subscriber')
    for arg in sys.argv[1:]:
        topic, msgtype = arg.split('=')
        node.create_subscription(message_class(msgtype), topic, lambda _msg: None, STALLED)
    print('READY', flush=True)
    while True:  # never spins: its queues fill up and stay full
        time.sleep(3600)


if __name__ == '__main__':
    raise SystemExit(main())
