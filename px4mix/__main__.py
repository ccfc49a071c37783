from px4mix.cli import main

raise SystemExit(main())
