"""limit."""
