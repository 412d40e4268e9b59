from hilnav.cli import main

raise SystemExit(main())
