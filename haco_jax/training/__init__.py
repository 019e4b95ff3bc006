"""What happens while a run trains, around the one loop (:mod:`haco_jax.loop`): the update
schedule (:mod:`~haco_jax.training.schedule`), the loop's carry (:mod:`~haco_jax.training.loop_state`),
one env step through the gate (:mod:`~haco_jax.training.episode`), the default env and gate
(:mod:`~haco_jax.training.setup`),
resuming (:mod:`~haco_jax.training.resume`), evaluations (:mod:`~haco_jax.training.eval_log`),
per-update TensorBoard diagnostics (:mod:`~haco_jax.training.tb_updates`), the three modes'
drivers (simulated :mod:`~haco_jax.training.drive`, :mod:`~haco_jax.training.offline`,
:mod:`~haco_jax.training.realtime`) and signals (:mod:`~haco_jax.training.signals`). These
modules never import the loop: they receive what they use."""
