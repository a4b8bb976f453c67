"""``python -m mvmpc.cli``: the ``mvmpc`` command."""

import sys

from mvmpc.cli import main

if __name__ == "__main__":
    sys.exit(main())
