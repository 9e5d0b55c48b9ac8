"""Sub-commands of `ipin-loc`. Each module defines HELP, add_arguments(parser) and run(args).

Modules keep heavy imports (torch, rclpy, matplotlib) inside run(), so `ipin-loc --help` is fast.
"""
