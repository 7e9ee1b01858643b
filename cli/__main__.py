"""``python -m roboart.cli``: the same as the ``roboart`` command."""
import sys

from roboart.cli import main

sys.exit(main())
