"""The ``ks`` subcommands, one module per pipeline stage."""
