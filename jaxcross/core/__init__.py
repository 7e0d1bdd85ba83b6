"""The crossing world as pure JAX functions: ``types`` (params, state, observation, action
table), ``dynamics`` (car and pedestrian moves, mask, collisions), ``reward``, ``presets``,
``env`` (reset / step / auto-reset), ``actions`` (moves ↔ action ids) and ``draws`` (uniform
draws that compile fast). No files, screens or printing; module-level constants are numpy, so
importing inside a ``jit`` leaks no tracer."""
