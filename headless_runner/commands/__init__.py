"""Runner commands added by each capability: one module each, with ``register(subparsers)``."""
