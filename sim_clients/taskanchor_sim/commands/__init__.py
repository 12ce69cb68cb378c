"""`taskanchor-sim` subcommands: each module has `add_parser(subparsers)` (see `cli.py`)."""
