from panovine.app.cli import main

raise SystemExit(main())
