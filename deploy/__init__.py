"""Composition root: a run built from its options (bridge, controllers, safety, loop, log) and the pre-flight."""
