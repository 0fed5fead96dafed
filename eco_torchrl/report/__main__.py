from ..apps.report import main

raise SystemExit(main())
