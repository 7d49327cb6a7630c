import sys

from sportspose.qa.cli import main

sys.exit(main())
