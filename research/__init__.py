"""Analyses behind the research record, run as ``python -m research.<name>`` (see README.md).

They may import anything in the studio; nothing in ``studio`` or ``policy`` imports them.
"""
