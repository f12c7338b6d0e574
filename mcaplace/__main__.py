from mcaplace.cli import main

raise SystemExit(main())
