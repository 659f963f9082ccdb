"""The command line: ``formflight paper|run|check|init|schema|swarm``.

Modules: ``main`` (the command group), ``logs`` (the ``formflight`` loggers on stderr, ``-v``
and ``-q``), ``exits`` (errors as one line and an exit status),
``options`` (the simulation options, derived from the settings), ``simulate`` (paper, run,
check, init, schema) and ``swarm``.
"""

from .main import main as main
