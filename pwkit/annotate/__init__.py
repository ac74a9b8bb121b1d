"""pwkit.annotate (see DESIGN.md)."""
