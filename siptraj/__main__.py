"""``python -m siptraj``: run the siptraj command-line interface."""

from siptraj.cli import main

raise SystemExit(main())
