"""Benchmarks: commands that print one JSON object of measured figures."""
