"""pwkit.train (see DESIGN.md)."""
