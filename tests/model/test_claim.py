"""The command claim (no ROS): one publisher at a time, passed on when the holder goes or falls silent."""

from __future__ import annotations

from cvt_sim.claim import ClaimVerdict, CommandClaim, same_gid

A, B = b"\x01" * 16, b"\x02" * 16


def test_the_first_publisher_holds_and_a_second_is_refused() -> None:
    c = CommandClaim()
    assert c.admit(A, 0.0, 0.15) is ClaimVerdict.TAKEN
    assert c.admit(B, 0.05, 0.15, alive=[A, B]) is ClaimVerdict.REFUSED
    assert c.admit(A, 0.10, 0.15) is ClaimVerdict.HELD
    assert c.admit(B, 0.20, 0.15, alive=[A, B]) is ClaimVerdict.REFUSED  # A spoke 0.1 s ago
    assert (c.holder, c.refused, c.changes) == (A, 2, 1)


def test_it_passes_on_when_the_holder_falls_silent_or_goes_away() -> None:
    c = CommandClaim()
    c.admit(A, 0.0, 0.15)
    assert c.admit(B, 0.14, 0.15) is ClaimVerdict.REFUSED
    assert c.admit(B, 0.16, 0.15) is ClaimVerdict.PASSED and c.holder == B
    assert c.admit(A, 0.17, 0.15, alive=[A, B]) is ClaimVerdict.REFUSED
    assert c.admit(A, 0.18, 0.15, alive=[A]) is ClaimVerdict.PASSED  # B left the graph
    assert c.changes == 3


def test_release_lets_the_next_publisher_take_it() -> None:
    c = CommandClaim()
    c.admit(A, 0.0, 1.0)
    assert c.release() == A and c.holder is None
    assert c.admit(B, 0.01, 1.0) is ClaimVerdict.TAKEN


def test_without_a_gid_everything_is_admitted() -> None:
    c = CommandClaim()
    assert c.admit(None, 0.0, 0.1) is ClaimVerdict.HELD and c.holder is None


def test_gids_compare_across_padding() -> None:
    assert same_gid(A, A + b"\x00" * 8) and not same_gid(A, B) and not same_gid(A, A[:8] + b"\x01" * 16)
