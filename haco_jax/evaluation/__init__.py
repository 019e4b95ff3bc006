"""Judging a policy or a value function: test rollouts without the guardian
(:mod:`~haco_jax.evaluation.rollout`), Q_int vs the Monte-Carlo intervention cost
(:mod:`~haco_jax.evaluation.diagnostics`), proxy-Q maps (:mod:`~haco_jax.evaluation.qmap`),
episode videos (:mod:`~haco_jax.evaluation.video`) and training curves
(:mod:`~haco_jax.evaluation.plotting`). These modules take a policy (or a state's parameters),
never a learner or a trainer."""
