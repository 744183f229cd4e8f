"""`python -m hw_mock`: the simulated world on its own (see hw_mock.process)."""

import sys

from hw_mock.process import main

sys.exit(main())
