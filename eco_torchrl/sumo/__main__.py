from ..apps.sumo import main

raise SystemExit(main())
