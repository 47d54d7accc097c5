"""Bag tools on bad input: one clear line and exit code 2, never a traceback; recover keeps what is intact.

The recording is the fixture bag (a real one, from the recorder of
2026-12-14). What a recovery must keep is worked out from the original's own
chunk index: every chunk that ends before the cut, less any damaged one.
"""

from __future__ import annotations

import io
import random
import shutil
from pathlib import Path

import pytest
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from cvt_sim.bag import BagWriter, recover
from cvt_sim.cli import main as cli

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "tests" / "fixtures" / "bag_2026_12_14"
MCAP = FIXTURE / "bag_2026_12_14_0.mcap"


def _chunks() -> list[tuple[int, int, int]]:
    """(start, end, messages) of each chunk of the fixture, from its summary's chunk index."""
    data = MCAP.read_bytes()
    with MCAP.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    out = []
    for ci in summary.chunk_indexes:
        body = data[ci.chunk_start_offset + 9: ci.chunk_start_offset + ci.chunk_length]
        records = breakup_chunk(Chunk.read(ReadDataStream(io.BytesIO(body))))
        out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length,
                    sum(isinstance(r, Message) for r in records)))
    return out


CHUNKS = _chunks()
TOTAL = sum(n for _, _, n in CHUNKS)


def _bag(tmp: Path, data: bytes, name: str = "b", metadata: bool = True) -> Path:
    d = tmp / name
    d.mkdir()
    (d / f"{name}_0.mcap").write_bytes(data)
    if metadata:
        shutil.copy(FIXTURE / "metadata.yaml", d / "metadata.yaml")
    return d


def _refused(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    code = cli(list(argv))
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_the_fixture_is_a_real_recording() -> None:
    assert len(CHUNKS) >= 5 and TOTAL > 500


@pytest.mark.parametrize("tool", ["analyze", "recover"])
def test_random_bytes_empty_files_and_no_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str], tool: str) -> None:
    noise = _bag(tmp_path, random.Random(1).randbytes(5000), "noise")
    assert "not an MCAP file" in _refused(capsys, tool, str(noise))
    empty = _bag(tmp_path, b"", "empty")
    assert "empty file" in _refused(capsys, tool, str(empty))
    nothing = tmp_path / "nothing"
    nothing.mkdir()
    assert "no bag here" in _refused(capsys, tool, str(nothing))
    assert "no such bag" in _refused(capsys, tool, str(tmp_path / "absent"))
    assert not list(tmp_path.glob(".*recovering")) and not list(tmp_path.glob("*_recovered"))


@pytest.mark.parametrize("text", [None, "", "rosbag2_bagfile_information: [unclosed", "just: a mapping"])
def test_a_missing_empty_or_corrupt_metadata_yaml(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                  text: str | None) -> None:
    bag = _bag(tmp_path, MCAP.read_bytes(), metadata=False)
    if text is not None:
        (bag / "metadata.yaml").write_text(text)
    line = _refused(capsys, "analyze", str(bag))
    assert "metadata" in line and "cvt-sim recover" in line
    # ... and recover, which does not need it, writes a complete bag with a new one.
    assert cli(["recover", str(bag)]) == 0
    assert cli(["analyze", str(tmp_path / "b_recovered"), "--json"]) == 0


def test_a_bag_of_another_tool(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    w = BagWriter(tmp_path / "other")
    w.start()
    w.add_topic("/chatter", "std_msgs/msg/String")
    w.write("/chatter", b"\x00\x01\x00\x00\x06\x00\x00\x00hello\x00", 1)
    w.finish()
    assert "not a cvt_sim recording" in _refused(capsys, "analyze", str(tmp_path / "other"))
    w = BagWriter(tmp_path / "impostor")  # our topic name, another type
    w.start()
    w.add_topic("/cvt/state", "std_msgs/msg/String")
    w.write("/cvt/state", b"\x00\x01\x00\x00\x01\x00\x00\x00\x00", 1)
    w.finish()
    assert "has type std_msgs/msg/String" in _refused(capsys, "analyze", str(tmp_path / "impostor"))


@pytest.mark.parametrize("cut", [9, 100, 1000, 30_000, len(MCAP.read_bytes()) // 2, len(MCAP.read_bytes()) - 1])
def test_a_cut_bag_names_recover(tmp_path: Path, capsys: pytest.CaptureFixture[str], cut: int) -> None:
    bag = _bag(tmp_path, MCAP.read_bytes()[:cut])
    assert "cvt-sim recover" in _refused(capsys, "analyze", str(bag))


def _expected(cut: int, damaged: frozenset[int] = frozenset()) -> int:
    return sum(n for j, (_, end, n) in enumerate(CHUNKS) if end <= cut and j not in damaged)


def test_recover_keeps_every_complete_chunk_at_200_cuts(tmp_path: Path) -> None:
    data = MCAP.read_bytes()
    rng = random.Random(20261216)
    cuts = sorted({8, 9, 10, len(data)} | {end for _, end, _ in CHUNKS} | {end - 1 for _, end, _ in CHUNKS}
                  | {rng.randrange(8, len(data)) for _ in range(200)})
    assert len(cuts) >= 200
    for i, cut in enumerate(cuts):
        bag = _bag(tmp_path, data[:cut], f"c{i}")
        got = recover(bag)
        assert got.stats.message_count == _expected(cut), f"cut at {cut}"
        assert (tmp_path / f"c{i}_recovered" / "metadata.yaml").is_file()
    assert not list(tmp_path.glob(".*recovering"))


@pytest.mark.parametrize("j", range(len(CHUNKS)))
def test_recover_skips_a_chunk_with_flipped_bytes_and_keeps_the_rest(tmp_path: Path, j: int) -> None:
    data = bytearray(MCAP.read_bytes())
    _, end, _ = CHUNKS[j]
    for k in (0, 7, 13):  # inside the compressed records, past the chunk's own header fields
        data[end - 8 - k] ^= 0xFF
    got = recover(_bag(tmp_path, bytes(data)))
    assert got.damaged_chunks == 1 and got.whole
    assert got.stats.message_count == _expected(len(data), frozenset({j}))


def test_a_failed_recover_leaves_nothing_and_a_second_one_works(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    bag = _bag(tmp_path, MCAP.read_bytes()[: len(MCAP.read_bytes()) // 2])
    (tmp_path / "b_recovered").mkdir()
    (tmp_path / "b_recovered" / "keep").write_text("mine")
    assert "exists and is not empty" in _refused(capsys, "recover", str(bag))
    assert (tmp_path / "b_recovered" / "keep").read_text() == "mine"
    shutil.rmtree(tmp_path / "b_recovered")
    assert cli(["recover", str(bag)]) == 0 and "recovered" in capsys.readouterr().out
    assert cli(["analyze", str(tmp_path / "b_recovered"), "--json"]) == 0
    assert not list(tmp_path.glob(".*recovering"))
