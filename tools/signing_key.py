"""Write a MAVLink 2 signing key file from a passphrase (docs/mavlink.md, "Signing").

    .venv/bin/python tools/signing_key.py /etc/autopilot/signing.key        # asks twice
    printf '%s' "$PASS" | .venv/bin/python tools/signing_key.py KEYFILE --stdin

The key is SHA-256 of the passphrase, as MAVProxy's `signing setup PASSPHRASE` and
QGroundControl's signing-key field derive it, so the same passphrase there gives the same
key. The file holds 64 hex characters and is created with mode 600 (the autopilot refuses
a key file group or others may read). The passphrase is never echoed or written.
"""
from __future__ import annotations

import argparse
import getpass
import os
import sys
from pathlib import Path

from autopilot.links.mavlink.signing import load_key, passphrase_key


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("key_file", type=Path)
    p.add_argument("--stdin", action="store_true", help="read the passphrase from stdin")
    p.add_argument("--force", action="store_true", help="replace an existing file")
    args = p.parse_args(argv)
    if args.stdin:
        passphrase = sys.stdin.read().rstrip("\n")
    else:
        passphrase = getpass.getpass("passphrase: ")
        if getpass.getpass("again: ") != passphrase:
            print("signing_key: the two passphrases differ", file=sys.stderr)
            return 1
    if not passphrase or not passphrase.isascii():
        print("signing_key: the passphrase must be non-empty ASCII (MAVProxy encodes it as ASCII)",
              file=sys.stderr)
        return 1
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if args.force else os.O_EXCL)
    try:
        fd = os.open(args.key_file, flags, 0o600)
    except FileExistsError:
        print(f"signing_key: {args.key_file} exists (--force to replace it)", file=sys.stderr)
        return 1
    with os.fdopen(fd, "w") as f:
        os.fchmod(f.fileno(), 0o600)
        f.write(passphrase_key(passphrase).hex() + "\n")
    load_key(args.key_file)                       # the autopilot will accept it
    print(f"wrote {args.key_file} (mode 600)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
