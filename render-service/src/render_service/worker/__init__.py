"""Render worker processes: the pool the main process talks to, and what runs inside a worker."""
