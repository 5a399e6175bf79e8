"""``python -m lemurs.training fit|validate|test ARGS`` (as ``lemurs fit``)."""

from lemurs.training.commands import cli_main

raise SystemExit(cli_main())
