import sys

from icsrl_mav.cli import main

sys.exit(main())
