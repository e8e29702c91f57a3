"""`python -m mrta_train.suite`: the same command as `mrta-eval`."""

from .cli import main

main()
