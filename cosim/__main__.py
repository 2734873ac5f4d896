"""``python -m cosim`` == ``armcosim``."""
import sys

from .cli import main

sys.exit(main())
