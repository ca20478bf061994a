"""The seed papers' experiments and published numbers, one module per valve.

Tests assert against these numbers and ``valve-emulators validate VALVE``
prints the comparison tables that docs/validation.md shows.
"""
