"""uwbswarm.protocol (see ARCHITECTURE.md)."""
