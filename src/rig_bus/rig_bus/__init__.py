"""What the rig's nodes share about the bus (no rclpy import here).

- `rig_bus.dds`: the Fast DDS transport profiles (loopback only by default; named interface
  addresses in multi-host mode) and the environment that selects them.
- `rig_bus.netcheck`: which addresses this process's sockets are bound to, read from the
  kernel, and the start-up log line / warning of the nodes.
"""
