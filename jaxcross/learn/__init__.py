"""Training and evaluating the zoo: ``dqn`` (Q-network, masked acting and TD target),
``trainer`` and ``relabel`` (the vmapped training loops), ``sharding`` (the model axis across
devices and processes), ``cluster`` (joining several processes), ``config`` and ``settings`` (the
run's settings and command line), ``runner`` (checkpoints, progress), ``pipeline`` (the whole run),
``rollout`` (the greedy episode step every rollout shares), ``evaluate`` (greedy evaluation),
``escape`` (the adversarial check) and ``crosseval`` (every policy under every reward).
Imports ``jaxcross.core`` and ``jaxcross.zoo``, never the view or the experiment."""
