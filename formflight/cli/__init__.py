"""The command line: ``formflight paper|run|check|init|schema|swarm``."""

from ._all import main as main
