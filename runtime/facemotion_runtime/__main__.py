"""``python -m facemotion_runtime`` runs the ``facemotion`` command line."""

from .cli import main

if __name__ == "__main__":
    main()
