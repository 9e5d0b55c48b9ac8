"""Print the fused, map-projected pose of ipin-loc from your own rclpy node."""

import sys

import rclpy
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

# RELIABLE matches the graph in both QoS modes; KEEP_ALL loses no pose of a replay.
QOS = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)


class PoseListener(Node):
    def __init__(self, count: int) -> None:
        super().__init__('pose_listener')
        self.left = count
        self.create_subscription(PoseWithCovarianceStamped, '/projected_pose', self.on_pose, QOS)

    def on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        p, stamp = msg.pose.pose.position, msg.header.stamp
        sigma = msg.pose.covariance[0] ** 0.5
        print(f't={stamp.sec + stamp.nanosec * 1e-9:.2f} s  x={p.x:.2f} m  y={p.y:.2f} m  '
              f'z={p.z:.2f} m  sigma_x={sigma:.2f} m  frame={msg.header.frame_id}', flush=True)
        self.left -= 1


def main() -> None:
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 10**9  # poses to print, then exit
    rclpy.init()
    node = PoseListener(count)
    try:
        while rclpy.ok() and node.left > 0:
            rclpy.spin_once(node, timeout_sec=0.5)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
