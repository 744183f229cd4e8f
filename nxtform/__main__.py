"""`python -m nxtform` runs the `nxtform` command."""

import sys

from nxtform.cli import main

sys.exit(main())
