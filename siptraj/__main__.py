from siptraj.cli import main

raise SystemExit(main())
