"""Throttling guesses: failed sign-ins per (account, address), pairing codes per address.

Nothing here ever locks an account for everyone: a key is one account *from one address* (or,
for pairing, one address), so an attacker's failures slow the attacker down and nobody else.
The client address comes from :func:`client_address`, which honours ``X-Forwarded-For`` only
when the direct peer is a trusted reverse proxy.
"""

from __future__ import annotations

import ipaddress
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

from app.errors import DomainError

Clock = Callable[[], float]
IPNetwork = ipaddress.IPv4Network | ipaddress.IPv6Network


class TooManyAttempts(DomainError):
    """Refused without looking at the guess; ``retry_after_s`` is when the next one is heard."""

    status_code = 429

    def __init__(self, detail: str, *, retry_after_s: int) -> None:
        super().__init__(detail)
        self.retry_after_s = retry_after_s


def describe_wait(seconds: int) -> str:
    """``1 second``, ``40 seconds``, ``4 minutes``: a wait a person can read."""
    if seconds < 60:
        return f"{seconds} second{'s' if seconds != 1 else ''}"
    minutes = math.ceil(seconds / 60)
    return f"{minutes} minute{'s' if minutes != 1 else ''}"


@dataclass
class _Record:
    failures: int
    last_failure: float
    blocked_until: float


class AttemptThrottle:
    """Growing delays per key after ``free_failures`` failures; a success forgets the key.

    After the ``free_failures``-th failure the key waits ``base_delay_s``, then twice as long
    after each further failure (1 s, 2 s, 4 s, ...), at most ``max_delay_s``. A guess made while
    waiting is refused unheard and does not count, so nobody can renew someone else's wait. A
    key idle for ``forget_after_s`` starts afresh. At most ``max_keys`` keys are kept (the
    least recently failed is dropped first), so a flood of keys costs bounded memory. One lock:
    route handlers run on a thread pool.
    """

    def __init__(
        self,
        *,
        free_failures: int = 5,
        base_delay_s: float = 1.0,
        max_delay_s: float = 15 * 60,
        forget_after_s: float = 24 * 3600,
        max_keys: int = 10_000,
        clock: Clock = time.monotonic,
    ) -> None:
        self.free_failures = free_failures
        self.base_delay_s = base_delay_s
        self.max_delay_s = max_delay_s
        self.forget_after_s = forget_after_s
        self.max_keys = max_keys
        self.clock = clock
        self._records: OrderedDict[tuple[str, ...], _Record] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        with self._lock:
            return len(self._records)

    def _current(self, key: tuple[str, ...], now: float) -> _Record | None:
        record = self._records.get(key)
        if record is not None and now - record.last_failure > self.forget_after_s:
            del self._records[key]
            return None
        return record

    def wait_s(self, key: tuple[str, ...]) -> int:
        """Whole seconds this key must still wait (0: a guess is heard now)."""
        now = self.clock()
        with self._lock:
            record = self._current(key, now)
            if record is None or now >= record.blocked_until:
                return 0
            return max(1, math.ceil(record.blocked_until - now))

    def failed(self, key: tuple[str, ...]) -> None:
        now = self.clock()
        with self._lock:
            record = self._current(key, now)
            if record is None:
                record = _Record(failures=0, last_failure=now, blocked_until=now)
                self._records[key] = record
            self._records.move_to_end(key)
            record.failures += 1
            record.last_failure = now
            beyond = record.failures - self.free_failures
            if beyond >= 0:
                # min() before the power: a long-running attacker must not overflow the float.
                delay = self.base_delay_s * 2 ** min(beyond, 64)
                record.blocked_until = now + min(delay, self.max_delay_s)
            while len(self._records) > self.max_keys:
                self._records.popitem(last=False)

    def succeeded(self, key: tuple[str, ...]) -> None:
        with self._lock:
            self._records.pop(key, None)


class LoginThrottle:
    """The app's throttles: sign-ins per (account, address), pairing codes per address.

    Kept in memory per server process (a restart forgets it); several instances behind a load
    balancer each count on their own.
    """

    def __init__(self, *, clock: Clock = time.monotonic, max_keys: int = 10_000) -> None:
        self.sign_in = AttemptThrottle(clock=clock, max_keys=max_keys)
        self.pairing = AttemptThrottle(clock=clock, max_keys=max_keys)

    @staticmethod
    def _sign_in_key(username: str, address: str) -> tuple[str, str]:
        return (username.strip().lower(), address)

    def check(self, username: str, address: str) -> None:
        """Raise TooManyAttempts while this account must wait before a guess from this address."""
        wait = self.sign_in.wait_s(self._sign_in_key(username, address))
        if wait:
            raise TooManyAttempts(
                f"Too many failed sign-ins for this account from your address; try again in "
                f"{describe_wait(wait)} (or ask an administrator to reset the password).",
                retry_after_s=wait,
            )

    def failed(self, username: str, address: str) -> None:
        self.sign_in.failed(self._sign_in_key(username, address))

    def succeeded(self, username: str, address: str) -> None:
        self.sign_in.succeeded(self._sign_in_key(username, address))

    def check_pairing(self, address: str) -> None:
        """Raise TooManyAttempts while this address must wait before trying another code."""
        wait = self.pairing.wait_s((address,))
        if wait:
            raise TooManyAttempts(
                f"Too many wrong codes from this tablet; wait {describe_wait(wait)}, then enter "
                "the code shown on the experimenter's screen.",
                retry_after_s=wait,
            )

    def pairing_failed(self, address: str) -> None:
        self.pairing.failed((address,))

    def pairing_succeeded(self, address: str) -> None:
        self.pairing.succeeded((address,))


def parse_networks(entries: Iterable[str]) -> list[IPNetwork]:
    """``["127.0.0.1", "10.0.0.0/8"]`` as networks; raises ValueError naming a bad entry."""
    networks = []
    for entry in entries:
        try:
            networks.append(ipaddress.ip_network(entry.strip(), strict=False))
        except ValueError as exc:
            raise ValueError(
                f"{entry!r} is not an IP address or network (e.g. 127.0.0.1 or 10.0.0.0/8)"
            ) from exc
    return networks


def _address(text: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    text = text.strip()
    if text.startswith("[") and "]" in text:  # "[2001:db8::1]:443"
        text = text[1 : text.index("]")]
    elif text.count(":") == 1:  # "192.0.2.7:5123"
        text = text.partition(":")[0]
    try:
        return ipaddress.ip_address(text)
    except ValueError:
        return None


def client_address(
    peer: str | None, forwarded_for: Sequence[str], trusted: Sequence[IPNetwork]
) -> str:
    """The address a request came from, honouring ``X-Forwarded-For`` only from trusted proxies.

    The direct peer is the client unless it is a trusted proxy; then the header is read from
    the right (each proxy appends the address it saw), skipping trusted hops, and the first
    address not trusted is the client. Everything left of it was written by the client and is
    ignored; an entry that is not an address stops the walk at the last proxy.
    """
    current = peer or "unknown"
    if not trusted:
        return current
    hops = [hop for value in forwarded_for for hop in value.split(",") if hop.strip()]
    current_ip = _address(current)
    while current_ip is not None and any(current_ip in net for net in trusted) and hops:
        previous = _address(hops.pop())
        if previous is None:
            break
        current_ip = previous
        current = str(previous)
    return current
