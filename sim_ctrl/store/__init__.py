"""The work queue and report storage: `JobStore` with SQLite (default) and MongoDB."""
