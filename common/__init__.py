"""The bottom layer: what every other layer uses (geometry, array aliases, the strict config base, the
vocabulary of modes, statuses and reasons). It imports nothing of the project's."""
