from edgeloc.runtime.cli import main

raise SystemExit(main())
