import sys

from uscal.cli import main

sys.exit(main())
