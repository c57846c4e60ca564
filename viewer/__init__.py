"""The 3D viewer process (``dfactory viewer``): viser serving live views of fleet robots.

The API imports only the small modules that import nothing of the process: `tickets` (what
the API signs, what the viewer accepts), `registry` (where viewers announce themselves and
how the API picks one), and the pure `camera` and `scene` that the replay player shares with
the live view. The process imports `kit` and `sim_fleet`, never `backend`: its entry point
hands it its settings (`server.ViewerConfig`).
"""
