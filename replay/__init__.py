"""replay — real-time replay daemon with a FastAPI control API (not yet built)."""
