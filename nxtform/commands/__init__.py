"""One module per `nxtform` subcommand; each has `register(subparsers)` and sets `func`."""
