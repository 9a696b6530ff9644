"""gi_oracle.cache: an entry is read whole or missed, never half-written; a damaged entry and an
entry of another format version are misses."""

import multiprocessing
import os
from pathlib import Path

import pytest

from gi_oracle import cache

KIND = cache.Cache("things", version=3)


def read_bytes(path):
    data = Path(path).read_bytes()
    if not data.endswith(b"end"):
        raise ValueError("truncated")
    return data


def test_an_entry_written_is_read_back(tmp_path):
    path = KIND.path("scene", 64, folder=tmp_path, prefix="box-", suffix=".bin")
    assert cache.read(path, read_bytes) is None
    assert cache.write(path, b"content end")
    assert cache.read(path, read_bytes) == b"content end"
    assert path.name.startswith("box-") and path.name.endswith(".bin") and len(path.name) == len("box-.bin") + 32
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary file left


def test_the_key_names_what_an_entry_depends_on_and_its_version(tmp_path):
    path = KIND.path("scene", 64, folder=tmp_path)
    assert KIND.path("scene", 64, folder=tmp_path) == path
    assert KIND.path("scene", 65, folder=tmp_path) != path
    assert KIND.path("scene6", 4, folder=tmp_path) != path  # the parts' boundaries count
    assert cache.Cache("things", version=4).path("scene", 64, folder=tmp_path) != path
    assert cache.Cache("others", version=3).path("scene", 64, folder=tmp_path) != path


def test_an_entry_of_another_version_is_a_miss(tmp_path):
    cache.write(KIND.path("scene", folder=tmp_path), b"old format end")
    newer = cache.Cache("things", version=KIND.version + 1)
    assert cache.read(newer.path("scene", folder=tmp_path), read_bytes) is None


@pytest.mark.parametrize("damage", ["truncated", "empty", "a folder"])
def test_a_damaged_entry_is_a_miss(tmp_path, damage):
    path = KIND.path("scene", folder=tmp_path)
    if damage == "a folder":
        path.mkdir()
    else:
        path.write_bytes(b"content e" if damage == "truncated" else b"")
    assert cache.read(path, read_bytes) is None


def test_a_cache_that_cannot_be_written_is_no_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_bytes(b"")
    assert cache.write(blocker / "things" / "entry", b"x") is False  # its folder cannot be made


def test_a_writer_that_fails_leaves_no_file(tmp_path):
    def fails(f):
        f.write(b"half")
        raise RuntimeError("stopped")

    with pytest.raises(RuntimeError):
        cache.write(tmp_path / "entry", fails)
    assert list(tmp_path.iterdir()) == []


def rewrite(path, rounds):
    for k in range(rounds):
        size = 1 + (k * 7919) % (1 << 20)  # entries of many sizes, some of several write calls' worth
        cache.write(path, lambda f: f.write(bytes([k % 251]) * size + b"end"))


def test_a_reader_beside_a_writer_sees_whole_entries_only(tmp_path):
    path = tmp_path / "entry"
    cache.write(path, b"end")
    writer = multiprocessing.get_context("spawn").Process(target=rewrite, args=(path, 200))
    writer.start()
    seen = 0
    try:
        while writer.is_alive() or seen == 0:
            data = cache.read(path, read_bytes)
            assert data is not None  # never a miss: the old entry or the whole new one
            assert data[:-3] == bytes([data[0]]) * (len(data) - 3)
            seen += 1
    finally:
        writer.join()
    assert writer.exitcode == 0
    assert sorted(os.listdir(tmp_path)) == ["entry"]


def test_the_fingerprint_follows_the_sources(tmp_path):
    (tmp_path / "a.py").write_text("x = 1\n")
    seen = [cache.fingerprint(tmp_path)]
    assert cache.fingerprint(tmp_path) == seen[0]
    (tmp_path / "a.py").write_text("x = 2\n")
    seen.append(cache.fingerprint(tmp_path))
    (tmp_path / "a.py").rename(tmp_path / "b.py")
    seen.append(cache.fingerprint(tmp_path))
    (tmp_path / "notes.txt").write_text("not a source")
    assert cache.fingerprint(tmp_path) == seen[-1]
    assert len(set(seen)) == 3
