"""pwkit.data (see DESIGN.md)."""
