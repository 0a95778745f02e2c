"""``python -m cupflow``: the command line."""

from cupflow.cli import main

if __name__ == "__main__":
    main()
