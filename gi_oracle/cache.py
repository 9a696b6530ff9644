"""On-disk caches: what one process computed, kept for the next.

An entry is one file. Its name holds a digest of everything its content depends on and of its
kind's format version, so that a changed input or a changed format names another file: an entry
written in an older format is never read as a newer one, only missed (and computed again). An
entry is written whole or not at all (a temporary file in the same folder, then `os.replace`,
atomic on POSIX), so that a reader in this process or another finds the old state or the whole new
file, never part of one. An entry that cannot be read (damaged, truncated, of another layout) is a
miss too, and a cache that cannot be written costs only the next process's work.

Caches live under `root()`: $GI_ORACLE_CACHE, else ~/.cache/gi-oracle, one folder per kind. This
module imports nothing of the oracle, so that every layer may keep its entries through it.
"""

import hashlib
import os
import tempfile
from pathlib import Path
from typing import NamedTuple


def root(environ=os.environ) -> Path:
    """$GI_ORACLE_CACHE, else ~/.cache/gi-oracle: the user's caches, one folder per kind."""
    return Path(environ.get("GI_ORACLE_CACHE") or Path.home() / ".cache" / "gi-oracle")


def digest(*parts, version, length=32) -> str:
    """Hex SHA-256 (its first `length` digits) of `version` and `parts` (bytes, or anything as its
    str), each part prefixed by its length so that no two lists of parts share a digest."""
    h = hashlib.sha256(f"format {version}".encode())
    for part in parts:
        data = part if isinstance(part, bytes) else str(part).encode()
        h.update(len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()[:length]


def fingerprint(folder) -> str:
    """A hash of the names and contents of the Python files under `folder`: a part of the key of an
    entry that the code in that folder computed, so that a change of the code misses."""
    h = hashlib.sha256()
    folder = Path(folder)
    for path in sorted(folder.rglob("*.py")):
        h.update(str(path.relative_to(folder)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


class Cache(NamedTuple):
    """One kind of entry: its folder's name under root() and its file format's version (bumped when
    what an entry holds, or how, changes, so that older entries are missed, never misread)."""

    name: str
    version: int

    def folder(self, under=None) -> Path:
        """This kind's folder in the cache `under` (default root())."""
        return Path(under if under is not None else root()) / self.name

    def path(self, *parts, folder=None, prefix="", suffix="", length=32) -> Path:
        """The entry of `parts` (what its content depends on): prefix + digest + suffix in `folder`
        (default this kind's folder under root())."""
        name = f"{prefix}{digest(self.name, *parts, version=self.version, length=length)}{suffix}"
        return Path(folder if folder is not None else self.folder()) / name


def read(path, load):
    """load(path) of an entry, None when there is none or it cannot be read (then it is made again)."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        return load(path)
    except Exception:  # noqa: BLE001 -- a damaged entry fails in its decoder's own way (BadZipFile, struct.error ...)
        return None


def write(path, content) -> bool:
    """Write the entry `path` whole or not at all (`write_whole`). False when the cache cannot be
    written (read-only, full): a cache that cannot be written costs only the next process's work."""
    try:
        write_whole(path, content)
        return True
    except OSError:
        return False


def write_whole(path, content, mode=None):
    """Write `path` whole or not at all: `content` is its bytes, or a function that writes them into
    the binary file it is given; a temporary file in the same folder, then `os.replace`, so a reader
    sees the old file or the whole new one. `mode`: the file's permissions, masked by the umask
    (None: the temporary file's own, the user's alone). OSError when it cannot be written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
    written = False
    try:
        with os.fdopen(fd, "wb") as f:
            if callable(content):
                content(f)
            else:
                f.write(content)
        if mode is not None:
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, mode & ~umask)
        os.replace(tmp, path)
        written = True
    finally:
        if not written:  # no half-written file left behind, whatever stopped it
            try:
                os.unlink(tmp)
            except OSError:
                pass
