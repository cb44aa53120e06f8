"""`python -m gcs.cli`: the `haucs` command."""

from gcs.cli.main import main

raise SystemExit(main())
