"""`python -m services.stack` (`make up`): see `services.stack.launcher`."""

import sys

from services.stack.launcher import main

if __name__ == "__main__":
    sys.exit(main())
