"""Counting lost messages by sequence number: a gap is missing until its messages arrive late; a publisher
that starts again from 1 gives up what it still missed as lost."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from shared.bus import SequenceGaps


def test_in_order_numbers_miss_nothing():
    gaps = SequenceGaps()
    for seq in range(1, 50):
        gaps.see("a", seq)
    assert gaps.missing() == 0 and gaps.lost == 0


def test_a_gap_is_missing_until_its_numbers_arrive_late():
    gaps = SequenceGaps()
    for seq in (1, 2, 6):
        gaps.see("a", seq)
    assert gaps.missing("a") == 3
    gaps.see("a", 4)
    gaps.see("a", 3)
    assert gaps.missing("a") == 1
    gaps.see("a", 5)
    gaps.see("a", 7)
    assert gaps.missing() == 0 and gaps.lost == 0


def test_publishers_are_counted_apart():
    gaps = SequenceGaps()
    for key, seq in (("a", 1), ("b", 1), ("a", 2), ("b", 3)):
        gaps.see(key, seq)
    assert (gaps.missing("a"), gaps.missing("b"), gaps.missing()) == (0, 1, 1)


def test_a_restarted_publisher_gives_up_what_was_missing():
    gaps = SequenceGaps()
    for seq in (1, 2, 5, 1, 2):
        gaps.see("a", seq)
    assert gaps.missing("a") == 0 and gaps.lost == 2


def test_a_resent_message_misses_nothing():
    gaps = SequenceGaps()
    for seq in (1, 2, 2, 3):
        gaps.see("a", seq)
    assert gaps.missing() == 0 and gaps.lost == 0


def test_gaps_beyond_the_cap_are_lost_at_once():
    gaps = SequenceGaps(cap=10)
    gaps.see("a", 1)
    gaps.see("a", 100)
    assert gaps.missing("a") == 10 and gaps.lost == 88


@given(st.permutations(list(range(2, 40))), st.integers(2, 38))
def test_in_any_arrival_order_exactly_the_numbers_that_never_came_are_missing(order, never_sent):
    gaps = SequenceGaps()
    gaps.see("a", 1)
    gaps.see("a", 40)
    for seq in order:
        if seq != never_sent:
            gaps.see("a", seq)
    assert gaps.missing() == 1 and gaps.lost == 0
