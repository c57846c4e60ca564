"""1:1 teleoperation: the tutor's WebSocket, command relay and state fan-out."""
