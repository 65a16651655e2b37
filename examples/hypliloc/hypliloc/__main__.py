import sys

from hypliloc.cli import main

sys.exit(main())
