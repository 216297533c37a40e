"""``python -m clmatcap``: the command line (see :mod:`clmatcap.cli`)."""

from clmatcap.cli import main

# The guard matters: worker processes are spawned, and spawning re-imports the main module.
if __name__ == "__main__":
    main(prog_name="clmatcap")
