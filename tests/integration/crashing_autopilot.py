"""The real autopilot process (autopilot.app.main, crash guard included) with one fault injected.

    python tests/integration/crashing_autopilot.py CRASH_FILE --config ... [autopilot options]

`Autopilot.read_nav` raises RuntimeError once CRASH_FILE exists: an unexpected exception
inside the loop, as a bug would raise it. Everything else is the shipped code.
"""
from __future__ import annotations

import sys
from pathlib import Path

from autopilot import app


def main() -> int:
    crash_file = Path(sys.argv[1])
    real = app.Autopilot.read_nav

    def read_nav(self) -> None:
        if crash_file.exists():
            raise RuntimeError("injected fault (tests/integration/crashing_autopilot.py)")
        real(self)

    app.Autopilot.read_nav = read_nav
    return app.main(sys.argv[2:])


if __name__ == "__main__":
    sys.exit(main())
