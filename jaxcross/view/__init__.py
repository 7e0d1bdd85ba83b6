"""Drawing, used only at the edges: ``render`` (Pygame frames of a state) and ``plots``
(matplotlib figures of a run). Nothing in ``jaxcross.core`` or ``jaxcross.learn`` imports it
at module level."""
