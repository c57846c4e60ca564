"""The API's side of the 3D view: who may open it, the viewer's page and its WebSocket relay.

The viewer process itself is the top-level `viewer` package.
"""
