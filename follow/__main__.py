import sys

from follow.cli import main

if __name__ == "__main__":  # not when a child process (tracker.process) imports it
    sys.exit(main())
