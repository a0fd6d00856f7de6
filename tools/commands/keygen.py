"""`usv keygen --passphrase PASSPHRASE [--out FILE] [--force]`: the MAVLink signing key file.

The key is the SHA-256 of the passphrase, MAVProxy's rule (``signing key PASSPHRASE``), so
the daemon (``[mavlink] signing_key_file``) and a ground station typing the same
passphrase share a key. The file holds 64 hex digits and is readable by its owner only;
an existing file is kept unless ``--force``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from daemon.errors import UserError
from daemon.mavlink_link import write_signing_key

DEFAULT_KEY_FILE = Path("mavlink-signing.key")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `usv keygen`."""
    p = subparsers.add_parser("keygen", help="write the MAVLink signing key of a passphrase",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--passphrase", required=True,
                   help="the passphrase the ground station types (MAVProxy: signing key ...)")
    p.add_argument("--out", type=Path, default=DEFAULT_KEY_FILE,
                   help=f"key file to write (default {DEFAULT_KEY_FILE})")
    p.add_argument("--force", action="store_true", help="replace an existing key file")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    """Run `usv keygen`."""
    if args.out.exists() and not args.force:
        raise UserError(f"--out {args.out}: the file exists (--force replaces it)")
    write_signing_key(args.out, args.passphrase)
    print(f"wrote {args.out}: set [mavlink] signing_key_file = \"{args.out.resolve()}\"")
    return 0
