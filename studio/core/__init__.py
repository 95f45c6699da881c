"""The studio's leaf helpers: the clock and one-line validation errors. Imports nothing else of studio."""
