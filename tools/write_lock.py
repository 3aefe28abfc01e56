"""Write requirements.lock: every distribution installed in this interpreter, pinned exactly.

Run by ``make lock`` with the interpreter of the venv that ``make test-latest`` just ran
green in, so the lock holds exactly the releases the suite passed with (gshoi itself
excepted). ``make`` then installs through it as a pip constraints file.
"""

from __future__ import annotations

import argparse
import datetime
import platform
import re
import sys
from importlib import metadata
from pathlib import Path


def canonical(name: str) -> str:
    """PEP 503 normalised name: ``Dynamixel_SDK`` → ``dynamixel-sdk``."""
    return re.sub(r"[-_.]+", "-", name).lower()


def pins() -> dict[str, str]:
    """``{canonical name: version}`` of every installed distribution except gshoi.

    Local version labels are dropped (``2.13.0+cpu`` → ``2.13.0``): an index serves the
    public version, and ``==2.13.0`` still matches the local CPU build on this machine.
    """
    out: dict[str, str] = {}
    for dist in metadata.distributions():
        name = dist.metadata["Name"]
        if name and canonical(name) != "gshoi":
            out[canonical(name)] = dist.version.split("+")[0]
    return dict(sorted(out.items()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("requirements.lock"))
    args = ap.parse_args(argv)
    header = [
        "# gshoi lock: exact versions the whole suite passed with. Written by `make lock`; do not edit.",
        f"# {datetime.date.today().isoformat()}, CPython {platform.python_version()} on "
        f"{platform.system()} {platform.machine()}. Used as a pip constraints file (`pip install -c`).",
    ]
    body = [f"{name}=={version}" for name, version in pins().items()]
    args.out.write_text("\n".join(header + body) + "\n")
    print(f"wrote {args.out}: {len(body)} pinned distributions", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
