"""The CAN side: the wire protocol, the python-can backend and the board emulator.

`protocol` is the pure codec (no I/O; doc/can_protocol.md and data/tendon_actuator.dbc
describe the same frames), `can_backend` the driver's backend over python-can, and
`emulator` a board's firmware over a python-can bus, backed by the core plant
(`emulator_process` runs it in a process of its own, over `ipc_bus`). May import
`core` and the rclpy-free parts of `runtime` (the backend seam, the parameter table);
never rclpy, `lab` or the sim.
"""
