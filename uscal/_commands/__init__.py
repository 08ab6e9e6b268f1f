"""Subcommands of ``uscal``; each module registers one (see :mod:`uscal.cli`).

The package exports nothing: :func:`uscal.cli.build_parser` finds the command
modules by listing the package and imports only the chosen one.
"""

__all__: list[str] = []
