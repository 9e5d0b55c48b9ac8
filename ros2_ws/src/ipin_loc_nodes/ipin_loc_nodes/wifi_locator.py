"""wifi_locator: /wifi (WifiScan JSON in std_msgs/String) -> /wifi/pose (map) or /wifi/no_fix.

Every decoded scan gets an answer stamped with the scan's stamp: its fix on /wifi/pose, or, for a
scan without a fix (too few known access points), a std_msgs/Header on /wifi/no_fix (counted as
'invalid fixes' on /diagnostics), so kalman_fusion knows the scan was handled and need not wait for
it, and no consumer fuses a made-up pose. z is the z of the floor; the z variance carries the floor
probability (ipin_loc_msgs_py.pose_layout). Malformed scans are dropped and counted; so are the
readings no receiver reports (RSS outside [-120, 0] dBm, a BSSID twice: core.wifi.features).
"""

from __future__ import annotations

import math

from geometry_msgs.msg import PoseWithCovarianceStamped
from std_msgs.msg import Header, String

from ipin_loc_msgs_py import MessageError, topics

from ipin_loc_nodes import conversions
from ipin_loc_nodes.core.wifi.features import DROP_REASONS
from ipin_loc_nodes.core.wifi.novelty import NoveltyConfig
from ipin_loc_nodes.diagnostics import NodeDiagnostics
from ipin_loc_nodes.node_common import (
    GuardedNode,
    declare,
    declare_config,
    declare_qos,
    declare_stale_after,
    guarded_publisher,
    load_model,
    relative,
    run_node,
)


class WifiLocator(GuardedNode):
    def __init__(self, **node_options) -> None:  # options: see runtime.container
        super().__init__('wifi_locator', **node_options)
        model = load_model(self)
        profiles = declare_qos(self)
        stale_after = declare_stale_after(self, 30.0, '/wifi')
        self.frame_id = declare(self, 'frame_id', topics.MAP_FRAME, 'Frame of /wifi/pose.')
        self.frame = model.frame
        self.locator = model.vae_locator(declare_config(
            self, NoveltyConfig, bounds={'novelty_power': (0.0, math.inf),
                                         'novelty_reject_ratio': (0.0, math.inf)}))
        self.invalid = 0

        self.diag = NodeDiagnostics(self, (topics.WIFI,), stale_after)
        self.diag.extra['invalid fixes'] = lambda: self.invalid
        self.diag.extra['fixes rejected as novel'] = lambda: self.locator.novelty_rejected
        for reason in DROP_REASONS:
            self.diag.extra[f'readings dropped ({reason})'] = (
                lambda r=reason: self.locator.dropped[r])
        self.pub = guarded_publisher(self, PoseWithCovarianceStamped, topics.WIFI_POSE,
                                     profiles, self.diag, watch=True)
        self.no_fix_pub = guarded_publisher(self, Header, topics.WIFI_NO_FIX, profiles,
                                            self.diag)
        self.create_subscription(String, relative(topics.WIFI), self.on_scan, profiles.sensor)

    def on_scan(self, msg: String) -> None:
        try:
            scan = conversions.scan_from_msg(msg)
        except MessageError as exc:
            self.diag.got(topics.WIFI)
            return self.diag.drop('scan_malformed', str(exc))
        self.diag.got(topics.WIFI, scan.stamp)
        fix = self.locator.locate(scan)
        if fix.valid:
            self.pub.publish(conversions.wifi_fix_to_msg(fix, self.frame_id, self.frame))
        else:
            self.invalid += 1
            self.no_fix_pub.publish(conversions.no_fix_to_msg(fix, self.frame_id))


def main(args: list[str] | None = None) -> int:
    return run_node(WifiLocator, args)


if __name__ == '__main__':
    raise SystemExit(main())
