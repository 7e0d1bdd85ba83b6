"""The crossing world as pure JAX functions: ``types`` (params, state, observation, action
table), ``dynamics`` (car and pedestrian moves, mask, collisions), ``reward``, ``presets``,
``env`` (reset / step / auto-reset) and ``actions`` (moves ↔ action ids). No files, screens or
printing; module-level constants are numpy, so importing inside a ``jit`` leaks no tracer."""
