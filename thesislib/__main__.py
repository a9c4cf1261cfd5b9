"""``python -m thesislib <command>``; the commands are in :mod:`thesislib.cli`."""
import sys

from thesislib.cli import main

if __name__ == "__main__":
    sys.exit(main())
