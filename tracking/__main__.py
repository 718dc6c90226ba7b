from tracking.interfaces.cli import main

raise SystemExit(main())
