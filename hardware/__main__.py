"""``python -m hardware mabx-sim | replay | drive``: the hardware subcommands of ``atls`` on their own."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
