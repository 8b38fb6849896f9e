import sys

from follow.cli import main

sys.exit(main())
