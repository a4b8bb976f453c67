"""``python -m mvmpc``: the ``mvmpc`` command, for an environment whose scripts folder is not
on ``PATH``."""

from mvmpc.cli import run

if __name__ == "__main__":
    run()
