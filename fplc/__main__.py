"""`python -m fplc` is the `fplc` command."""

from .cli import main

main()
