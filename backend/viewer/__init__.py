"""The live 3D view of robots: the viewer process (viser), its tickets and the API relay."""
