import sys

from flankcam.cli import main

sys.exit(main())
