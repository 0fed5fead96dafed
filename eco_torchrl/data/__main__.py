from ..apps.data import main

raise SystemExit(main())
