"""Message contracts of ipin-loc: pure Python, importable without rclpy (except `qos`)."""

from ipin_loc_msgs_py.wifi_scan import SCHEMA_VERSION, AccessPoint, MessageError, WifiScan

__all__ = ['SCHEMA_VERSION', 'AccessPoint', 'MessageError', 'WifiScan']
