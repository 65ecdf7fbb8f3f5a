"""uwbswarm.tracking (see ARCHITECTURE.md)."""
