"""`python -m studio` = the `studio` command."""

import sys

from studio.commands.main import main

sys.exit(main())
