"""The deep predictive learning policy: dataset, SARNN + SKNet model, training, inference.

Rooms: :mod:`policy.data` (episodes → sequences), :mod:`policy.model` (layers, SKNet,
SARNN), :mod:`policy.train` (CPU training into a run folder), :mod:`policy.infer` (the
closed-loop policy), :mod:`studio.commands.train` (``studio train``); its benchmark is :mod:`studio.bench.policy`
(``studio bench policy``).
"""
