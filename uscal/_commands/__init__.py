"""Subcommands of ``uscal``; each module registers one (see :mod:`uscal.cli`)."""
