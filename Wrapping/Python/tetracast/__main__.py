"""``python3 -m tetracast``: see tetracast.cli."""
import sys

from .cli import main

sys.exit(main())
