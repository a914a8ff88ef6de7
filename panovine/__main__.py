from panovine.cli import main

raise SystemExit(main())
