"""wifi_locator: /wifi (WifiScan JSON in std_msgs/String) -> /wifi/pose (map).

Every decoded scan gets a pose, stamped with the scan's stamp: a scan without a fix (too few
known access points) carries covariance[0] = NO_FIX, so kalman_fusion knows the scan was
handled and need not wait for it. z is the z of the floor; the z variance carries the floor
probability (ipin_loc_msgs_py.pose_layout). Malformed scans are dropped and counted.
"""

from __future__ import annotations

from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from std_msgs.msg import String

from ipin_loc_msgs_py import MessageError, qos, topics

from ipin_loc_nodes import conversions
from ipin_loc_nodes.diagnostics import NodeDiagnostics
from ipin_loc_nodes.node_common import declare, load_model, relative, run_node


class WifiLocator(Node):
    def __init__(self, **node_options) -> None:  # options: see runtime.container
        super().__init__('wifi_locator', **node_options)
        model = load_model(self)
        stale_after = declare(self, 'stale_after_s', 30.0,
                              'Wall seconds without a scan after which /wifi is reported stale.')
        self.frame_id = declare(self, 'frame_id', topics.MAP_FRAME, 'Frame of /wifi/pose.')
        self.frame = model.frame
        self.locator = model.vae_locator()
        self.invalid = 0

        self.diag = NodeDiagnostics(self, (topics.WIFI,), stale_after)
        self.diag.extra['invalid fixes'] = lambda: self.invalid
        self.pub = self.create_publisher(PoseWithCovarianceStamped, relative(topics.WIFI_POSE),
                                         qos.STREAM)
        self.diag.watch_publisher(topics.WIFI_POSE, self.pub)
        self.create_subscription(String, relative(topics.WIFI), self.on_scan, qos.STREAM)

    def on_scan(self, msg: String) -> None:
        try:
            scan = conversions.scan_from_msg(msg)
        except MessageError as exc:
            self.diag.got(topics.WIFI)
            return self.diag.drop('scan_malformed', str(exc))
        self.diag.got(topics.WIFI, scan.stamp)
        fix = self.locator.locate(scan)
        self.invalid += not fix.valid
        self.pub.publish(conversions.wifi_fix_to_msg(fix, self.frame_id, self.frame))
        self.diag.sent(topics.WIFI_POSE)


def main(args: list[str] | None = None) -> int:
    return run_node(WifiLocator, args)


if __name__ == '__main__':
    raise SystemExit(main())
