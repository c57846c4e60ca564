"""Bot tutors: scripted operators that teleoperate robots through the public tutor protocol.

`style` (operator styles, pure), `pilot` (planner-driven episode logic over frames),
`messages` (protocol messages ↔ simulator types), `client` (one bot over HTTP/WebSocket),
`accounts` (bot users), `runner` (N bots and their summary), `bench` (``dfactory bench
teleop``).
"""
