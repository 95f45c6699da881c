"""Workflows that compose the layers below: recording demonstrations, DAgger rollouts, recipes."""
