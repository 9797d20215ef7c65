"""The public API (placeholder while the layout moves)."""
