"""``python -m empc.bench [CONFIG] --json PATH ...`` (the same as ``empc bench``)."""

import sys

from .cli import main

sys.exit(main())
