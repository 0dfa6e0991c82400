"""Basilisk's message payload headers, for the spacecraft node's compiled outputs.

    python cpp/tools/fetch_bsk_headers.py OUT_DIR

The ``bsk`` wheel carries Basilisk's compiled modules but not its C headers. The compiled
outputs of the spacecraft node (cpp/python/basilisk_outputs_module.cpp) read Basilisk's
payload structs (``SCStatesMsgPayload`` and the like) in place, so they need those structs'
declarations, exactly as the installed Basilisk was built with them. This takes them from
the source distribution of the *installed* version on the package index (PEP 691 JSON of
``$PIP_INDEX_URL``, else PyPI), checks the archive's sha256 against the index, and extracts
the few headers into OUT_DIR/include (nothing of Basilisk is copied into the repository).
OUT_DIR/VERSION records the version: run again, it does nothing unless bsk changed.
Exit code 0 when the headers are there, 1 (with the reason) when they could not be had; then
OUT_DIR holds neither headers nor VERSION, and CMake leaves the module out.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import tarfile
import tempfile
import urllib.request
from importlib import metadata
from pathlib import Path

# What the module includes, and what those include (paths below the sdist's src/).
HEADERS = [
    "architecture/messaging/msgHeader.h",
    "architecture/utilities/macroDefinitions.h",
    "simulation/dynamics/reactionWheels/reactionWheelSupport.h",
    *(
        f"architecture/msgPayloadDefC/{name}MsgPayload.h"
        for name in (
            "SCStates",
            "RWSpeed",
            "RWConfigLog",
            "BodyHeading",
            "IMUSensor",
            "STSensor",
            "BoreAngle",
            "CSSRawData",
        )
    ),
]


def index_url() -> str:
    return os.environ.get("PIP_INDEX_URL", "https://pypi.org/simple").rstrip("/")


def sdist(version: str) -> tuple[str, str]:
    """(url, sha256) of bsk-VERSION.tar.gz on the index."""
    req = urllib.request.Request(
        f"{index_url()}/bsk/", headers={"Accept": "application/vnd.pypi.simple.v1+json"}
    )
    with urllib.request.urlopen(req, timeout=60) as r:
        files = json.load(r)["files"]
    name = f"bsk-{version}.tar.gz"
    for f in files:
        if f["filename"] == name:
            return f["url"], f["hashes"]["sha256"]
    raise LookupError(f"{name} is not on {index_url()}")


def fetch(out: Path) -> str:
    version = metadata.version("bsk")
    stamp = out / "VERSION"
    if stamp.exists() and stamp.read_text().strip() == version:
        return version
    # another version's headers must not be built against this bsk, whatever happens next
    stamp.unlink(missing_ok=True)
    shutil.rmtree(out / "include", ignore_errors=True)
    url, sha = sdist(version)
    prefix = f"bsk-{version}/src/"
    with tempfile.TemporaryDirectory() as tmp:
        archive = Path(tmp) / "bsk.tar.gz"
        h = hashlib.sha256()
        with urllib.request.urlopen(url, timeout=300) as r, open(archive, "wb") as f:
            while chunk := r.read(1 << 20):
                h.update(chunk)
                f.write(chunk)
        if h.hexdigest() != sha:
            raise ValueError(f"{url}: sha256 {h.hexdigest()}, the index says {sha}")
        staged = Path(tmp) / "include"
        with tarfile.open(archive) as t:
            for rel in HEADERS:
                member = t.getmember(prefix + rel)
                dest = staged / rel
                dest.parent.mkdir(parents=True, exist_ok=True)
                dest.write_bytes(t.extractfile(member).read())
        shutil.move(staged, out / "include")  # all of them, or none
    stamp.write_text(version + "\n")
    return version


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__.strip().splitlines()[2], file=sys.stderr)
        return 2
    out = Path(argv[0])
    out.mkdir(parents=True, exist_ok=True)
    try:
        version = fetch(out)
    except Exception as exc:  # noqa: BLE001 - any failure: the node keeps its Python outputs
        print(f"fetch_bsk_headers: no Basilisk headers ({exc})", file=sys.stderr)
        return 1
    print(f"fetch_bsk_headers: Basilisk {version} headers in {out / 'include'}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
