import sys

from taskanchor.cli import main

sys.exit(main())
