"""Subcommands of the ``charanim`` CLI: each module defines ``add_parser(subparsers)``."""
