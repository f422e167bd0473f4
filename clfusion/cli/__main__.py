import sys

from clfusion.cli.main import main

sys.exit(main())
