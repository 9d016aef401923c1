"""``python -m lpvff``: see :mod:`lpvff.cli.main`."""

import sys

from lpvff.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
