"""uwbswarm.solvers (see ARCHITECTURE.md)."""
