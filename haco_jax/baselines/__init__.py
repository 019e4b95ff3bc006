"""The paper's Table 1 baselines on HACO's networks, buffer, loop and evaluation: SAC-RS, SAC-Lag,
PPO-RS, PPO-Lag, CPO (no human), HG-DAgger, IWR (the same simulated human), GAIL, CQL and BC (the
expert demonstrations). Each is a ``haco train --method`` learner (:mod:`haco_jax.learners`) but BC,
which has its own CLI (:mod:`haco_jax.baselines.bc`)."""
