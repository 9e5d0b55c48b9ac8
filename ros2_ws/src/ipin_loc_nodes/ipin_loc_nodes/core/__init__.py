"""Pure algorithm modules: numpy, torch, filterpy; never rclpy or *_msgs."""
