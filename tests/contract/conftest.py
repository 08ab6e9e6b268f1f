"""Fixtures of the error-contract suite; the helpers live in ``contract_helpers``.

The helpers are imported by the test modules under a name of their own: a module
named ``conftest`` would clash with the other test folders' conftest files.
"""

from contract_helpers import inputs, work

__all__ = ["inputs", "work"]
