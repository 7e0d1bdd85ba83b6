"""Console-script entry points that need set-up before JAX starts (pyproject's
``[project.scripts]``; ``jaxcross-train`` is ``jaxcross.train:main`` itself)."""

from __future__ import annotations


def evaluate() -> int:
    """``jaxcross-evaluate``: ``python -m jaxcross.evaluate``, with one XLA host device per core
    as that gets."""
    from jaxcross.learn.config import use_all_cores

    use_all_cores()
    from jaxcross.evaluate import main

    return main()
