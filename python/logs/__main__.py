"""`python -m logs`: see `logs.cli`."""

import sys

from logs.cli import main

sys.exit(main())
