"""uwbswarm.live (see ARCHITECTURE.md)."""
