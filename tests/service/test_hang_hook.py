"""The systemd tests' fault hook ($OFFBOARDD_TEST_HANG_S, daemon/service/app.py) is off unless set
to a sane number of seconds: a stray or malformed value arms nothing."""

from daemon.service.app import TEST_HANG_ENV, hang_hook_seconds


def test_unset_or_malformed_arms_nothing():
    assert hang_hook_seconds({}) is None
    for raw in ("", "0", "-1", "abc", "nan", "inf", "601", "1e9"):
        assert hang_hook_seconds({TEST_HANG_ENV: raw}) is None, raw


def test_a_number_of_seconds_arms_it():
    assert hang_hook_seconds({TEST_HANG_ENV: "120"}) == 120.0
    assert hang_hook_seconds({TEST_HANG_ENV: "0.5"}) == 0.5
