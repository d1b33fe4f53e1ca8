import sys

from kinprior.cli import main

sys.exit(main())
