"""hiermap's processes: one thin Zenoh adapter per stage, the router, the launcher and the CLI."""
