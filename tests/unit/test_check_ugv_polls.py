"""tandem check's judgement of the UGV link's polls (check_items.ugv_polls_verdict):
a link still coming up when the window opened passes once it is up for good; one that
flaps after coming up, is down at the end, or never comes up fails."""

from gcs.processes.check_items import ugv_polls_verdict

UP, DOWN, STALE = (True, True), (False, False), (True, False)


def test_a_link_coming_up_late_in_the_window_passes():
    ok, seen = ugv_polls_verdict([DOWN] * 4 + [UP] * 35)  # the CI case: 35 of 39 before
    assert ok and "(after 4 while it came up)" in seen and "fresh 35/35" in seen


def test_a_link_flapping_after_it_came_up_fails():
    polls = [UP] * 10 + ([STALE] + [UP] * 3) * 5
    assert not ugv_polls_verdict(polls)[0]  # fresh 25 of 30 < 90 %


def test_a_link_up_only_for_the_end_of_the_window_fails():
    assert not ugv_polls_verdict([DOWN] * 38 + [UP])[0]
    assert not ugv_polls_verdict([DOWN] * 20 + [UP] * 19)[0]
    assert ugv_polls_verdict([DOWN] * 19 + [UP] * 20)[0]  # up for half the window


def test_a_link_down_at_the_end_or_never_up_fails():
    assert not ugv_polls_verdict([UP] * 30 + [DOWN])[0]
    ok, seen = ugv_polls_verdict([DOWN] * 20)
    assert not ok and "alive 0/20" in seen
    assert not ugv_polls_verdict([])[0]


def test_one_stale_poll_in_a_long_good_run_passes():
    assert ugv_polls_verdict([UP] * 20 + [STALE] + [UP] * 19)[0]
