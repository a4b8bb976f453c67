"""``python -m mvmpc.cli``: the ``mvmpc`` command."""

from mvmpc.cli import run

if __name__ == "__main__":
    run()
