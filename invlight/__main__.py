"""``python -m invlight`` runs the command line."""

from invlight.cli import main

# Guarded: worker processes started by spawn (Dask's local cluster of `invlight batch`) import
# the parent's __main__ again, and must not run the command a second time.
if __name__ == "__main__":
    main()
