"""The bandwidth model of a Sensor-to-Actor link: a token bucket plus a per-round bit budget.

Pure and deterministic (:class:`TokenBucketLink`, the arithmetic in its docstring): time is
whatever the injected ``clock`` (or the ``now`` argument) says, in seconds; sizes are
payload bits (8 x the bytes the node logic publishes; Zenoh's framing is counted apart,
:func:`common.transport.zenoh.bus.framing_bytes`). :class:`LinkSchedule` changes a link by
round (the drop and rate faults). Nothing here sleeps except the real-time
:class:`ThreadScheduler` that the distributed runtime uses.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum

from common.params import ConfigError
from common.transport.bus import Bus, ForwardingBus, key_matches
from common.transport.link_schedulers import ThreadScheduler, VirtualScheduler

Clock = Callable[[], float]


class LinkBudgetError(ConfigError):
    """A link budget field is invalid; the message names the field."""


class DropReason(Enum):
    OVERSIZE = "oversize"  # larger than the bucket: can never conform
    QUEUE_DELAY = "queue_delay"  # would wait longer than max_delay_s
    ROUND_BUDGET = "round_budget"  # the round's bits_per_round is spent
    LOSS = "loss"  # lost at random (a drop fault: LinkSchedule)


@dataclass(frozen=True)
class LinkBudget:
    """A link's budget: rate (bit/s) with burst (bits), and/or bits per round.

    ``None`` disables that limit. ``max_delay_s`` (s) is the longest a payload
    may wait in the shaper before it is dropped instead.
    """

    rate_bps: float | None = None
    burst_bits: int | None = None
    bits_per_round: int | None = None
    max_delay_s: float = 1.0

    def __post_init__(self) -> None:
        if self.rate_bps is not None and not (math.isfinite(self.rate_bps) and self.rate_bps > 0):
            raise LinkBudgetError(f"rate_bps: expected a positive number, got {self.rate_bps!r}")
        if (self.rate_bps is None) != (self.burst_bits is None):
            raise LinkBudgetError("rate_bps and burst_bits: give both (a token bucket) or neither")
        for name in ("burst_bits", "bits_per_round"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 1):
                raise LinkBudgetError(f"{name}: expected a positive integer, got {value!r}")
        if not (math.isfinite(self.max_delay_s) and self.max_delay_s >= 0):
            raise LinkBudgetError(f"max_delay_s: expected >= 0 s, got {self.max_delay_s!r}")


@dataclass(frozen=True)
class LinkDecision:
    """What the link does with one payload: deliver at ``deliver_at`` (s), or drop (``reason``)."""

    deliver_at: float | None
    dropped: bool
    reason: DropReason | None = None
    offered_at: float = 0.0

    @property
    def delay(self) -> float | None:
        """Seconds the payload waits in the shaper (None if dropped)."""
        return None if self.deliver_at is None else self.deliver_at - self.offered_at


@dataclass(frozen=True)
class LinkCounters:
    """Payload bits and messages; at any time offered = delivered + dropped + queued."""

    offered_bits: int
    delivered_bits: int
    dropped_bits: int
    queued_bits: int
    offered: int
    delivered: int
    dropped: int
    queued: int


class TokenBucketLink:
    """One link's shaper and accounts.

    Token bucket (a shaper, FIFO): the bucket holds at most ``burst_bits`` tokens and fills
    at ``rate_bps``; it starts full. A payload of L bits offered at time a leaves at the
    first time d >= max(a, previous departure) at which the bucket holds L tokens, then L
    tokens are taken. With level T at s = max(a, d_prev)::

        d = s                        if T >= L
        d = s + (L - T) / rate_bps   otherwise

    A payload is dropped, and takes nothing, if L > burst_bits (it can never conform), if
    d - a > ``max_delay_s`` (the queue is too long), or if it would take the round's total
    past ``bits_per_round``.
    """

    def __init__(
        self, budget: LinkBudget, clock: Clock = time.monotonic, *, history_s: float = 60.0
    ) -> None:
        self.budget = budget
        self.clock = clock
        self.history_s = history_s
        self._t_last = -math.inf  # departure time of the last accepted payload
        self._tokens_last = float(budget.burst_bits or 0)
        self._round_bits: dict[int, int] = {}
        self._pending: deque[tuple[float, int]] = deque()  # accepted, not yet delivered
        self._history: deque[tuple[float, int]] = deque()  # delivered (time, bits)
        self._offered = [0, 0]  # bits, messages
        self._delivered = [0, 0]
        self._dropped = [0, 0]
        self.loss = 0.0  # the fraction of payloads lost at random (set_loss)
        self._rng = None
        self._lock = threading.Lock()  # the runtime may read the accounts from another thread

    def set_budget(self, budget: LinkBudget, now: float | None = None) -> None:
        """Use ``budget`` from ``now`` on (a rate change): the bucket keeps its level under
        the old budget, cut to the new burst (full if it had no bucket or never sent)."""
        with self._lock:
            now = self.clock() if now is None else now
            if self.budget.burst_bits is None or self._t_last == -math.inf:
                self._t_last, self._tokens_last = -math.inf, float(budget.burst_bits or 0)
            elif self._t_last <= now:  # else a departure is queued: its level stays
                self._tokens_last, self._t_last = self.tokens(now), now
            self._tokens_last = min(self._tokens_last, float(budget.burst_bits or math.inf))
            self.budget = budget

    def set_loss(self, fraction: float, rng) -> None:
        """Lose ``fraction`` (0..1) of the payloads offered from now on, each with one draw
        of ``rng`` (a ``numpy.random.Generator``: seeded, so the losses are reproducible)."""
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"loss fraction must lie in [0, 1], got {fraction!r}")
        self.loss, self._rng = fraction, rng

    def tokens(self, at: float) -> float:
        """Bucket level (bits) at time ``at`` >= the last departure, before new offers."""
        b = self.budget
        if b.rate_bps is None or b.burst_bits is None:
            return math.inf
        if self._t_last == -math.inf:
            return float(b.burst_bits)
        return min(float(b.burst_bits), self._tokens_last + b.rate_bps * (at - self._t_last))

    def offer(
        self, payload_bits: int, now: float | None = None, round: int | None = None
    ) -> LinkDecision:
        """Offer one payload of ``payload_bits`` at ``now`` (s) in round ``round``."""
        if payload_bits < 0:
            raise ValueError("payload_bits must be >= 0")
        if self.budget.bits_per_round is not None and round is None:
            raise ValueError("this link has a per-round budget: offer() needs round=")
        with self._lock:
            return self._offer(payload_bits, self.clock() if now is None else now, round)

    def _offer(self, payload_bits: int, now: float, round: int | None) -> LinkDecision:
        self._settle(now)
        self._offered[0] += payload_bits
        self._offered[1] += 1
        if self.loss > 0 and self._rng.random() < self.loss:
            return self._drop(payload_bits, now, DropReason.LOSS)
        b = self.budget
        used = self._round_bits.get(round, 0) if round is not None else 0
        if b.bits_per_round is not None and used + payload_bits > b.bits_per_round:
            return self._drop(payload_bits, now, DropReason.ROUND_BUDGET)
        depart = now
        if b.rate_bps is not None and b.burst_bits is not None:
            if payload_bits > b.burst_bits:
                return self._drop(payload_bits, now, DropReason.OVERSIZE)
            start = max(now, self._t_last)
            level = self.tokens(start)
            depart = start if level >= payload_bits else start + (payload_bits - level) / b.rate_bps
            if depart - now > b.max_delay_s:
                return self._drop(payload_bits, now, DropReason.QUEUE_DELAY)
            self._tokens_last = level + b.rate_bps * (depart - start) - payload_bits
            self._t_last = depart
        if round is not None and b.bits_per_round is not None:
            self._count_round(round, payload_bits)
        self._pending.append((depart, payload_bits))
        self._settle(now)
        return LinkDecision(deliver_at=depart, dropped=False, offered_at=now)

    def counters(self, now: float | None = None) -> LinkCounters:
        """The accounts at ``now``: a payload counts as delivered once its deliver_at <= now."""
        with self._lock:
            self._settle(self.clock() if now is None else now)
            return LinkCounters(
                offered_bits=self._offered[0],
                delivered_bits=self._delivered[0],
                dropped_bits=self._dropped[0],
                queued_bits=sum(bits for _, bits in self._pending),
                offered=self._offered[1],
                delivered=self._delivered[1],
                dropped=self._dropped[1],
                queued=len(self._pending),
            )

    def utilisation(self, window: float, now: float | None = None) -> float | None:
        """Bits delivered in (now - window, now] over rate_bps x window (None without a rate).

        Can exceed 1 over windows shorter than burst_bits / rate_bps.
        """
        if window <= 0 or window > self.history_s:
            raise ValueError(f"window must be in (0, {self.history_s}] s")
        if self.budget.rate_bps is None:
            return None
        now = self.clock() if now is None else now
        with self._lock:
            self._settle(now)
            bits = sum(b for t, b in self._history if now - window < t <= now)
        return bits / (self.budget.rate_bps * window)

    def round_utilisation(self, round: int) -> float | None:
        """Bits accepted in ``round`` over bits_per_round (None without a per-round budget)."""
        if self.budget.bits_per_round is None:
            return None
        return self._round_bits.get(round, 0) / self.budget.bits_per_round

    # ------------------------------------------------------------ internals
    def _drop(self, bits: int, now: float, reason: DropReason) -> LinkDecision:
        self._dropped[0] += bits
        self._dropped[1] += 1
        return LinkDecision(deliver_at=None, dropped=True, reason=reason, offered_at=now)

    def _count_round(self, round: int, bits: int) -> None:
        self._round_bits[round] = self._round_bits.get(round, 0) + bits
        if len(self._round_bits) > 64:  # keep the 32 most recent rounds
            for r in sorted(self._round_bits)[:-32]:
                del self._round_bits[r]

    def _settle(self, now: float) -> None:
        """Move what is due by ``now`` from pending to delivered; forget old history."""
        while self._pending and self._pending[0][0] <= now:
            t, bits = self._pending.popleft()
            self._delivered[0] += bits
            self._delivered[1] += 1
            self._history.append((t, bits))
        while self._history and self._history[0][0] < now - self.history_s:
            self._history.popleft()


# ------------------------------------------------------------------ a schedule
@dataclass(frozen=True)
class LinkChange:
    """From round ``first`` (to ``last``, inclusive; None: the end) lose ``loss`` (0..1) of
    the payloads at random; ``budget``: the link's budget from ``first`` on, for good."""

    name: str
    first: int
    last: int | None = None
    loss: float = 0.0
    budget: LinkBudget | None = None

    def on(self, t: int | None) -> bool:
        return t is not None and t >= self.first and (self.last is None or t <= self.last)


class LinkSchedule:
    """Changes of one link by round (:meth:`enter`, as each round's plan is handled), and
    what the link did with the payloads offered while each change was on (:meth:`note`)."""

    def __init__(self, link: TokenBucketLink, changes: list[LinkChange], rng) -> None:
        self.link, self.changes, self.rng = link, list(changes), rng
        self.round: int | None = None
        self._budgets = sorted((c for c in changes if c.budget is not None), key=lambda c: c.first)
        self.counts = [{"offered": 0, "dropped": 0, "dropped_by": Counter()} for _ in changes]

    def enter(self, t: int) -> None:
        """Round ``t`` begins: new budgets whose round has come, the loss of the drops on."""
        self.round = t
        while self._budgets and self._budgets[0].first <= t:
            self.link.set_budget(self._budgets.pop(0).budget)  # type: ignore[arg-type]
        kept = math.prod(1.0 - c.loss for c in self.changes if c.on(t))
        self.link.set_loss(1.0 - kept, self.rng)

    def note(self, decision: LinkDecision) -> None:
        for n in (n for c, n in zip(self.changes, self.counts, strict=True) if c.on(self.round)):
            n["offered"] += 1
            if decision.reason is not None:
                n["dropped"] += 1
                n["dropped_by"][decision.reason.value] += 1

    def report(self) -> list[dict]:
        return [{"name": c.name, "first": c.first, "last": c.last, **n,
                 "dropped_by": dict(n["dropped_by"])}
                for c, n in zip(self.changes, self.counts, strict=True)]


# ------------------------------------------------------------------ the bus
def link_for(links: Mapping[str, TokenBucketLink], key: str) -> TokenBucketLink | None:
    """The link of ``key``: an exact entry first, else the first key expression matching it."""
    if key in links:
        return links[key]
    return next((ln for expr, ln in links.items() if key_matches(expr, key)), None)


class ThrottledBus(ForwardingBus):
    """A :class:`Bus` whose publications on linked keys pass through their link model first.

    ``links`` maps a key expression (``"s/3"``, or ``"s/*"`` for one shared
    link) to its :class:`TokenBucketLink`; the first matching entry applies,
    an exact key first. Other keys pass at once. Delayed payloads are published
    on ``inner`` by ``scheduler`` at their delivery time (default: a
    :class:`ThreadScheduler` on ``clock``, so ``clock`` must be real time; pass
    a :class:`VirtualScheduler` with a virtual clock). :meth:`begin_round` each round
    (needed by a per-round budget) also applies ``schedule``, one link's :class:`LinkSchedule`.
    """

    def __init__(
        self,
        inner: Bus,
        links: Mapping[str, TokenBucketLink],
        clock: Clock,
        *,
        scheduler: VirtualScheduler | ThreadScheduler | None = None,
        schedule: LinkSchedule | None = None,
    ) -> None:
        super().__init__(inner)
        self.links, self.clock, self.schedule = dict(links), clock, schedule
        self.scheduler = scheduler if scheduler is not None else ThreadScheduler(clock)
        self.round: int | None = None
        self.decisions: deque[tuple[str, LinkDecision]] = deque(maxlen=4096)  # the latest
        self._closed = False

    def link_for(self, key: str) -> TokenBucketLink | None:
        return link_for(self.links, key)

    def begin_round(self, t: int) -> None:
        """The node handles round ``t``'s plan: its budget and the schedule's changes."""
        self.round = t
        if self.schedule is not None:
            self.schedule.enter(t)

    def publish(self, key: str, payload: bytes) -> None:
        if self._closed:
            raise RuntimeError(f"bus {self.name!r} is closed")
        link = self.link_for(key)
        if link is None:
            self.inner.publish(key, payload)
            return
        now = self.clock()
        decision = link.offer(8 * len(payload), now=now, round=self.round)
        self.decisions.append((key, decision))
        if self.schedule is not None and link is self.schedule.link:
            self.schedule.note(decision)
        if decision.dropped or decision.deliver_at is None:
            return
        if decision.deliver_at <= now:
            self.inner.publish(key, payload)
        else:
            data = bytes(payload)
            self.scheduler.schedule(decision.deliver_at, lambda: self.inner.publish(key, data))

    def flush(self, timeout: float = 1.0) -> bool:
        """Wait (bounded) for the held deliveries, then flush the inner bus; True if both did."""
        t0 = time.monotonic()
        idle = self.scheduler.wait_idle(timeout)
        inner = self.inner.flush(max(0.0, timeout - (time.monotonic() - t0)))
        return idle and inner is not False

    def close(self) -> None:
        """Cancel held deliveries (they stay counted as queued/delivered by the model) and close."""
        if not self._closed:
            self._closed = True
            self.scheduler.close()
            self.inner.close()


def hub_hook(
    links: Mapping[str, TokenBucketLink],
    clock: Clock,
    round_of: Callable[[], int | None] = lambda: None,
) -> Callable[[str, str, bytes], bool]:
    """An ``InMemoryHub.hooks`` entry applying the links' drop decisions to every sender.

    The in-memory hub delivers synchronously, so this hook can only drop: a
    payload the shaper would delay is delivered at once (its modelled
    ``deliver_at`` is still in the link's accounts). Use :class:`ThrottledBus`
    with a :class:`VirtualScheduler` to apply the delays too.
    """
    table = dict(links)

    def hook(sender: str, key: str, payload: bytes) -> bool:
        link = link_for(table, key)
        if link is None:
            return True
        return not link.offer(8 * len(payload), now=clock(), round=round_of()).dropped

    return hook
