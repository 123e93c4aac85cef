"""`python -m eval`: see `eval.run`."""

from eval.run import main

main()
