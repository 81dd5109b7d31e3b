"""``python -m varipole``."""

import signal
import sys


def _stop(signum: int, frame: object) -> None:
    """SIGINT or SIGTERM while the command line loads (nothing is written yet): one line, 130 or 143."""
    print(f"varipole: {'interrupted' if signum == signal.SIGINT else 'terminated'}", file=sys.stderr)
    sys.exit(128 + signum)


for _signum in (signal.SIGINT, signal.SIGTERM):
    signal.signal(_signum, _stop)

from .cli import main  # noqa: E402  (after the handlers: loading it takes a moment)

sys.exit(main())
