from tracking.cli import main

raise SystemExit(main())
