import sys

try:
    from uscal.cli import main
except KeyboardInterrupt:  # Ctrl-C while Python imports the CLI: the same one line
    sys.stderr.write("uscal: interrupted\n")
    sys.exit(130)

sys.exit(main())
