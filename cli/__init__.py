"""The ``dfactory`` command: every program of the platform starts here (``cli.main``).

It sits on top of every other package: it may import them all and none imports it.
"""
