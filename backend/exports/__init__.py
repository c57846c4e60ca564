"""Exports of datasets in other tools' layouts (LeRobot v3), and their downloads."""
