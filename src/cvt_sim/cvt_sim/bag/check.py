"""What a bag tool checks before it reads: one clear line for whatever it is given.

Every bag tool (``cvt-sim analyze``, ``cvt-sim recover``, ``replay``) opens its
input through these, so random bytes, an empty file, a cut file, a damaged or
missing ``metadata.yaml``, another tool's bag or a directory with no bag all
end in a :class:`BagError` that says what the input is and what to do, which
the command line prints as one line with exit code 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from mcap.reader import make_reader
from mcap.summary import Summary

MAGIC = b"\x89MCAP0\r\n"


class BagError(ValueError):
    """A bag that cannot be read as asked; the message names it and says what to do."""


def recover_hint(bag: str | Path) -> str:
    return f"`cvt-sim recover {bag}` keeps every complete chunk"


def mcap_file(bag: str | Path) -> Path:
    """The MCAP file of a bag directory (or the file itself), checked to start like one.

    A directory must also hold a readable ``metadata.yaml``: rosbag2 (and the
    decoding here) opens a bag by it.
    """
    p = Path(bag)
    if p.is_dir():
        files = sorted(p.glob("*.mcap"))
        if not files:
            raise BagError(f"{p}: no bag here (no .mcap file in this directory)")
        _check_metadata(p)
        f = files[0]
    elif p.is_file():
        f = p
    else:
        raise BagError(f"{p}: no such bag (no file or directory of that name)")
    try:
        with f.open("rb") as fh:
            head = fh.read(len(MAGIC))
    except OSError as exc:
        raise BagError(f"{f}: cannot read it: {exc.strerror}") from None
    if not head:
        raise BagError(f"{f}: empty file, not an MCAP bag")
    if head != MAGIC:
        raise BagError(f"{f}: not an MCAP file (it does not start with the MCAP magic bytes)")
    return f


def _check_metadata(directory: Path) -> None:
    meta = directory / "metadata.yaml"
    again = f"`cvt-sim recover {directory}` writes a complete copy of the bag beside it"
    if not meta.is_file():
        raise BagError(f"{directory}: no metadata.yaml in this bag directory: {again}")
    try:
        doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError, OSError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise BagError(f"{meta}: not readable as rosbag2 metadata ({reason}): {again}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("rosbag2_bagfile_information"), dict):
        raise BagError(f"{meta}: empty or not rosbag2 metadata (no rosbag2_bagfile_information): {again}")


def summary(bag: str | Path) -> Summary:
    """The MCAP summary (channels, schemas, statistics); a file without one was cut or damaged."""
    f = mcap_file(bag)
    try:
        with f.open("rb") as fh:
            found = make_reader(fh).get_summary()
    except Exception:  # a torn footer raises whatever its garbage parses to
        found = None
    if found is None or found.statistics is None:
        raise BagError(f"{bag}: truncated or damaged (no readable summary at its end, as a recorder killed "
                       f"hard leaves it): {recover_hint(bag)}")
    return found


def require_topics(bag: str | Path, wanted: dict[str, str], topics: dict[str, tuple[str, Any]]) -> None:
    """Refuse a bag that is not a cvt_sim recording: ``wanted`` topic -> type, at least one present, typed so."""
    present = {t: topics[t][0] for t in wanted if t in topics}
    if not present:
        shown = ", ".join(sorted(topics)[:6]) + (" ..." if len(topics) > 6 else "") if topics else "none"
        raise BagError(f"{bag}: not a cvt_sim recording: none of {', '.join(sorted(wanted))} in it "
                       f"(its topics: {shown})")
    wrong = {t: ty for t, ty in present.items() if ty != wanted[t]}
    if wrong:
        t, ty = next(iter(wrong.items()))
        raise BagError(f"{bag}: {t} has type {ty}, not {wanted[t]}: not a cvt_sim recording of this kind")


__all__ = ["BagError", "mcap_file", "recover_hint", "require_topics", "summary"]
