"""One module per ``flowgru`` sub-command, each with ``register(subparsers, name, help)``."""
