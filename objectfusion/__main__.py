import sys

from objectfusion.cli import main

sys.exit(main())
