"""The throttle's arithmetic, on an injected clock: no test here waits or measures time."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import pytest

from app.services.throttle import (
    AttemptThrottle,
    LoginThrottle,
    TooManyAttempts,
    client_address,
    describe_wait,
    parse_networks,
)


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_five_free_failures_then_delays_double_up_to_fifteen_minutes() -> None:
    clock = FakeClock()
    throttle = AttemptThrottle(clock=clock)
    key = ("ann", "10.0.0.1")
    for _ in range(4):
        throttle.failed(key)
        assert throttle.wait_s(key) == 0
    waits = []
    for _ in range(14):
        throttle.failed(key)
        waits.append(throttle.wait_s(key))
        clock.now += waits[-1]  # the wait has passed: the next guess is heard
        assert throttle.wait_s(key) == 0
    assert waits == [1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 900, 900, 900, 900]


def test_the_wait_counts_down_and_refused_guesses_do_not_renew_it() -> None:
    clock = FakeClock()
    throttle = LoginThrottle(clock=clock)
    for _ in range(8):  # the eighth failure waits 8 s
        throttle.failed("ann", "10.0.0.1")
    clock.now += 3
    with pytest.raises(TooManyAttempts, match="try again in 5 seconds") as refused:
        throttle.check("ann", "10.0.0.1")
    assert refused.value.retry_after_s == 5
    assert refused.value.status_code == 429
    for _ in range(10):  # guesses while waiting are refused unheard: nothing is added
        with pytest.raises(TooManyAttempts):
            throttle.check("ann", "10.0.0.1")
    clock.now += 5
    throttle.check("ann", "10.0.0.1")


def test_a_key_is_one_account_from_one_address_and_a_success_resets_it() -> None:
    clock = FakeClock()
    throttle = LoginThrottle(clock=clock)
    for _ in range(5):
        throttle.failed("ann", "10.6.6.6")
    with pytest.raises(TooManyAttempts):
        throttle.check("ANN", "10.6.6.6")  # usernames are case-insensitive
    throttle.check("ann", "10.0.0.2")  # the owner, elsewhere
    throttle.check("bob", "10.6.6.6")  # another account from the attacker's address
    throttle.succeeded("ann", "10.0.0.2")  # the owner's success leaves the attacker's key
    with pytest.raises(TooManyAttempts):
        throttle.check("ann", "10.6.6.6")
    clock.now += 1
    throttle.succeeded("ann", "10.6.6.6")
    for _ in range(4):
        throttle.failed("ann", "10.6.6.6")
    throttle.check("ann", "10.6.6.6")  # the count started again from zero


def test_an_idle_key_is_forgotten() -> None:
    clock = FakeClock()
    throttle = AttemptThrottle(clock=clock, forget_after_s=3600)
    for _ in range(4):
        throttle.failed(("a",))
    clock.now += 3601
    throttle.failed(("a",))  # the fifth failure, but the first four are forgotten
    assert throttle.wait_s(("a",)) == 0


def test_pairing_is_throttled_per_address_with_a_message_for_the_tablet() -> None:
    throttle = LoginThrottle(clock=FakeClock())
    for _ in range(5):
        throttle.pairing_failed("10.6.6.6")
    with pytest.raises(TooManyAttempts, match="Too many wrong codes from this tablet; wait 1 sec"):
        throttle.check_pairing("10.6.6.6")
    throttle.check_pairing("10.0.0.2")
    throttle.check("anyone", "10.6.6.6")  # pairing and sign-in count apart


def test_memory_is_capped_and_the_oldest_key_goes_first() -> None:
    clock = FakeClock()
    throttle = AttemptThrottle(clock=clock, max_keys=100, free_failures=1)
    for n in range(10_000):
        throttle.failed((f"10.0.{n // 256}.{n % 256}",))
    assert len(throttle) == 100
    assert throttle.wait_s(("10.0.0.0",)) == 0  # evicted: the oldest
    assert throttle.wait_s(("10.0.39.15",)) == 1  # the newest (n = 9999) is still waiting


def test_concurrent_failures_are_all_counted() -> None:
    throttle = AttemptThrottle(clock=FakeClock(), free_failures=200, max_keys=50)
    keys = [(str(n % 10),) for n in range(2000)]
    with ThreadPoolExecutor(max_workers=8) as pool:
        list(pool.map(throttle.failed, keys))
    assert len(throttle) == 10
    assert all(throttle.wait_s((str(n),)) == 1 for n in range(10))  # 200 each: the 200th waits 1 s


@pytest.mark.parametrize(
    ("peer", "forwarded", "trusted", "expected"),
    [
        ("10.0.0.7", ["203.0.113.9"], [], "10.0.0.7"),  # no proxy trusted: the header is ignored
        ("10.0.0.7", ["203.0.113.9"], ["127.0.0.1"], "10.0.0.7"),  # an untrusted peer's header
        ("127.0.0.1", ["203.0.113.9"], ["127.0.0.1"], "203.0.113.9"),
        ("127.0.0.1", [], ["127.0.0.1"], "127.0.0.1"),  # the proxy itself, or no header
        # The client wrote the left part; the trusted proxy appended the address it saw.
        ("127.0.0.1", ["198.51.100.4, 203.0.113.9"], ["127.0.0.1"], "203.0.113.9"),
        ("127.0.0.1", ["198.51.100.4", "203.0.113.9"], ["127.0.0.1"], "203.0.113.9"),
        # Two proxies (an edge proxy in 10.0.0.0/8, then nginx on loopback).
        ("127.0.0.1", ["203.0.113.9, 10.1.2.3"], ["127.0.0.1", "10.0.0.0/8"], "203.0.113.9"),
        ("127.0.0.1", ["not-an-address"], ["127.0.0.1"], "127.0.0.1"),
        ("127.0.0.1", ["[2001:db8::1]:443"], ["127.0.0.1"], "2001:db8::1"),
        ("127.0.0.1", ["192.0.2.7:5123"], ["127.0.0.1"], "192.0.2.7"),
        (None, ["203.0.113.9"], ["127.0.0.1"], "unknown"),
    ],
)
def test_client_address_believes_forwarded_for_from_trusted_proxies_only(
    peer: str | None, forwarded: list[str], trusted: list[str], expected: str
) -> None:
    assert client_address(peer, forwarded, parse_networks(trusted)) == expected


def test_waits_read_as_seconds_or_minutes() -> None:
    assert [describe_wait(s) for s in (1, 2, 59, 60, 61, 900)] == [
        "1 second",
        "2 seconds",
        "59 seconds",
        "1 minute",
        "2 minutes",
        "15 minutes",
    ]
