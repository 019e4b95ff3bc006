"""What a run leaves on disk: the run folder (:mod:`~haco_jax.runs.folder`), its one-writer lock
(:mod:`~haco_jax.runs.lock`), complete-or-absent checkpoints (:mod:`~haco_jax.runs.checkpoint`,
:mod:`~haco_jax.runs.checkpoint_io`), the policy file (:mod:`~haco_jax.runs.policy_file`) and
opening a run for reading (:mod:`~haco_jax.runs.restore`)."""
