"""Object change states. ``uncertain`` exists only inside the current-view stage."""

STABLE = "stable"
APPEARED = "appeared"
MISSING = "missing"
UNCERTAIN = "uncertain"
STATES = (STABLE, APPEARED, MISSING)
