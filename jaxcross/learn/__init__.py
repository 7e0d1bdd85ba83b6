"""Training and evaluating the zoo: ``dqn`` (Q-network, masked acting and TD target),
``trainer`` and ``relabel`` (the vmapped training loops), ``config`` (the run's settings and
command line), ``runner`` (checkpoints, progress), ``pipeline`` (the whole run),
``evaluate`` (greedy evaluation) and ``crosseval`` (every policy under every reward).
Imports ``jaxcross.core`` and ``jaxcross.zoo``, never the view or the experiment."""
