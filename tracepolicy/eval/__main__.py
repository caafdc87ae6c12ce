import sys

from tracepolicy.eval.cli import main

sys.exit(main())
