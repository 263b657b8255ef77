"""``python -m spm_scan.cli``: the same as ``spm-scan``."""

import sys

from spm_scan.cli import main

sys.exit(main())
