"""What the rig's nodes (and the lab) share about the bus: one place for each interface fact.

Pure (no rclpy at import): `topics` (every topic and service name), `stamp` (integer-ns stamps and
the torque command's sample-stamp label), `state_layout` (the fields of /impedance_controller/state),
`config` (where a package's default YAML is, the params-file reader, flatten), `params` (the
declarative parameter spec: descriptors, validation, docs table), `dds` (the Fast DDS transport
profiles and the environment that selects them), `netcheck` (the addresses this process's sockets
are bound to, and the nodes' start-up log line / warning).
With rclpy: `qos` (the QoS profiles and publisher options), `runner` (one main() for a node).
"""
