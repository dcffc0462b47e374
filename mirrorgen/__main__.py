"""`python -m mirrorgen` is the same as the `mirrorgen` console script."""
from mirrorgen.cli.main import run

if __name__ == "__main__":
    run()
