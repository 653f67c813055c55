"""``python -m helixcosim``: the ``helixcosim`` command line."""
from helixcosim.cli import console_main

if __name__ == "__main__":
    console_main()
