"""``python -m simcapture.optics report LENS [--json]`` (see ``simcapture.optics.report``)."""

import sys

from .report import main

if __name__ == "__main__":
    sys.exit(main())
