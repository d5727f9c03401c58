"""`python -m tenslab`: the `tenslab` command line (tenslab.cli.main), as Python users expect."""

from .cli import main

main(prog_name="tenslab")
