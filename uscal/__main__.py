"""``python -m uscal``: the ``uscal`` command (:func:`uscal.cli.entry_point`)."""

import sys

try:
    from uscal.cli import entry_point
except KeyboardInterrupt:  # Ctrl-C while Python imports the CLI: the same one line
    sys.stderr.write("uscal: interrupted\n")
    sys.exit(130)

entry_point()
