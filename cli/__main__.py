"""``python -m cli``: the same as the ``dfactory`` command."""

from cli.main import main

main()
