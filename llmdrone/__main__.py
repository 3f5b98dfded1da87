import sys

from llmdrone.cli import main

sys.exit(main())
