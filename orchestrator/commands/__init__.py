"""Subcommands of `python -m orchestrator`: one module each, with `add_parser(sub)` and `run(args)`.

A new subcommand is a module here plus its name in `orchestrator.cli.COMMANDS`. Keep imports at
module level light (argparse only): every module is imported to build ``--help``.
"""
