"""Moved to :mod:`studio.control.source` (the interface the control loop drives).

Kept only so ``policy/`` and ``studio/evaluation/``, which this branch does not edit, keep
importing; the lead deletes it once their imports name ``studio.control.source``.
"""

from studio.control.source import CommandSource

__all__ = ["CommandSource"]
