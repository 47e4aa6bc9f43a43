import sys

from dualtrain.cli import main

if __name__ == "__main__":  # (not when a spawned process imports it again)
    sys.exit(main())
