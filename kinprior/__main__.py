"""``python -m kinprior``: run the kinprior command-line interface."""

import sys

from kinprior.cli import main

sys.exit(main())
