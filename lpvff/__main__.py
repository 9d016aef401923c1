"""``python -m lpvff``: see :mod:`lpvff.cli`."""

import sys

from lpvff.cli import main

if __name__ == "__main__":
    sys.exit(main())
