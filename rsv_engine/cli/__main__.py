"""`python -m rsv_engine.cli`: the `rsv` command."""

from rsv_engine.cli.main import main

raise SystemExit(main())
