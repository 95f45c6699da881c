"""`python -m studio` = the `studio` command."""

import sys

from studio.cli import main

sys.exit(main())
