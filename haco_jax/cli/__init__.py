"""The command line, the only user-facing layer: ``haco train | drive | eval | plot | sweep``
(:mod:`haco_jax.cli.commands`; ``python -m haco_jax.cli`` runs it too). Nothing else in the
package imports it; the library's errors become one line here.

This package face re-exports :func:`~haco_jax.cli.commands.main` (the ``haco`` script) and
:func:`~haco_jax.cli.commands.build_parser`.
"""

from haco_jax.cli.commands import build_parser, main

__all__ = ["build_parser", "main"]
