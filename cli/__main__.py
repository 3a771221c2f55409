"""`python -m cli` is `minsub-orch`."""

from cli.app import main

main()
