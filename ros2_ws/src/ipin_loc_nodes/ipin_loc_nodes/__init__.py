"""ipin-loc: smartphone indoor localization as a ROS 2 node graph."""
