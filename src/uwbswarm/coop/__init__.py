"""uwbswarm.coop (see ARCHITECTURE.md)."""
