"""``python -m formflight`` runs the command line."""

from .cli import main

main()
