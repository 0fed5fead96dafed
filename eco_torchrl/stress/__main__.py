from ..apps.stress import main

raise SystemExit(main())
