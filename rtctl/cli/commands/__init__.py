"""Core CLI sub-commands, one module each (`register(subparsers)`)."""
