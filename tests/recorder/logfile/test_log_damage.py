"""A damaged log (bytes zeroed or flipped at 60 places: in a chunk's compressed data, a record
length, the metadata) is read as far as it can be or refused with a LogError, never a
traceback of another kind."""

import pytest

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc
from recorder.errors import LogError
from recorder.logfile.log import read_log
from recorder.record.recover import main as recover_main


@pytest.fixture(scope="module")
def log_bytes(tmp_path_factory):
    path = tmp_path_factory.mktemp("damage") / "clean.mcap"
    run_inproc(RunConfig(run_id="damage", n_agents=3, steps=100), path)
    return path.read_bytes()


def outcomes(clean: bytes, tmp_path, damage) -> dict[str, int]:
    seen: dict[str, int] = {}
    path = tmp_path / "damaged.mcap"
    for offset in range(8, len(clean) - 8, max(1, len(clean) // 60)):
        path.write_bytes(damage(bytearray(clean), offset))
        try:
            log = read_log(path)
            kind = "truncated" if log.truncated else "read"
        except LogError:
            kind = "refused"
        seen[kind] = seen.get(kind, 0) + 1
    return seen


def test_zeroed_bytes_anywhere_are_read_or_refused(log_bytes, tmp_path):
    def zero(data: bytearray, offset: int) -> bytes:
        data[offset : offset + 16] = bytes(16)
        return bytes(data)

    seen = outcomes(log_bytes, tmp_path, zero)
    # a zeroed length or a corrupt zstd frame (OverflowError, ZstdError) was a
    # traceback before; each kind of outcome happens
    assert set(seen) == {"read", "truncated", "refused"}, seen


def test_flipped_bytes_anywhere_are_read_or_refused(log_bytes, tmp_path):
    def flip(data: bytearray, offset: int) -> bytes:
        for i in range(offset, min(offset + 8, len(data))):
            data[i] ^= 0xA5
        return bytes(data)

    seen = outcomes(log_bytes, tmp_path, flip)
    assert "refused" in seen or "truncated" in seen, seen


def test_recover_of_a_damaged_log_writes_what_it_can_or_refuses(log_bytes, tmp_path):
    path, out = tmp_path / "damaged.mcap", tmp_path / "recovered.mcap"
    statuses = set()
    for offset in range(8, len(log_bytes) - 8, max(1, len(log_bytes) // 40)):
        data = bytearray(log_bytes)
        data[offset : offset + 16] = bytes(16)
        path.write_bytes(bytes(data))
        status = recover_main([str(path), "--out", str(out), "--force"])
        statuses.add(status)
        if status == 0:
            try:  # an indexed log, refused only for what it holds (a damaged run record)
                read_log(out)
            except LogError as exc:
                assert "not an MCAP log" not in str(exc), exc
    assert statuses <= {0, 2} and 0 in statuses, statuses
