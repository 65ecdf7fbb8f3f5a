"""uwbswarm.sim (see ARCHITECTURE.md)."""
