"""Experiments on top of the nodes and the core: the closed-loop flight, reports, offline
evaluation of recorded flights."""
