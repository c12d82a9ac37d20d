"""A hold after a bump that got no window of its own: the bump's window read again (pure).

The classifier's window for a bump collects for a second from the bump's onset, and no onset
fires while it does. A receiver who steadies the object right after bumping it (LAB.md §5's
hold, 0.5–3 N, begun 0.6–1.5 s after the bump) starts inside that window; the window reads
as the bump, and the hold, steady by the time the window ends, has no slope for the onset
rule to flag. outlast.py gives such an act a window of its own from the force at the object,
but only where that force lies within 60° of toward the receiver or of up, is held without
dipping under half its mean, and is already held within 0.5 s of the window's end; and the
search ends once the arm moves. A hold with little vertical support (§5's sideways part), or
one whose tremor dips, or that comes late, or that follows a bump which swung the wrist,
went without: 6 of the 16 receiving acts missed when the development population and sealed
rounds 15–19's plans were replayed offline (docs/fusion.md).

So once fusion keeps a full window read as a bump (or as no-action), it watches the force at
the object against the push guard's baseline as it was at that window's onset, from before
the bump. It takes the window for a hold when, while the robot holds and no act is being
decided, the force passes every hold check of the push guard for ``held_ms`` on end
(:meth:`PushGuard.held`: 0.45 N carried over 250 ms, not back within 30° of level, not
down), and only after a bump:

- every strong force (the push guard's 3 N) since the window's onset came within
  ``BUMP_FOR_NS`` of the first: LAB.md §5's bump is 30–150 ms and the arm rings after it
  (0.55 s of strong samples in a development run whose bump swung the wrist), while a push
  rises for 0.2–0.8 s and is held for 0.5 s or more, and a push let go reads as a hold
  against the rest from before it.
  A strong force later than that, or a window read as a push, ends the watch;
- no strong force came for ``RUNG_NS``: the bump has rung out;
- within ``WITHIN_NS`` of the window's onset: the push guard keeps its baselines for 3 s.

A receiving window kept meanwhile (a hold's own window read as a pull-up and not pulled,
or borne out by too little on its own onset's baseline) does not end the watch. The window
is read once. The release still needs what every release needs: the grasp seen, the arm
still, inputs fresh, the services alive. Offline, the development population's and sealed
rounds 15–19's keep runs read at most about 0.2 N so (two bumps: the watch released them
at 0.1 N, none at 0.2 N), against the 0.45 N a hold must carry.
"""

from collections import deque

from common import schemas
from services.fusion.push_guard import PushGuard

BUMP_FOR_NS = 800_000_000
RUNG_NS = 500_000_000
WITHIN_NS = 2_900_000_000
WATCHED = frozenset({"bump", "no-action"})


class HoldAfterBump:
    """Fed every joint state of a handover (after the push guard has it), and each full
    window fusion kept; names the kept window that a hold followed, and what bore it out."""

    def __init__(self, held_ms: float) -> None:
        if held_ms < 0:
            raise ValueError("hold_after_bump_ms must be ≥ 0")
        self.held_ns = round(held_ms * 1e6)
        self.reset()

    def reset(self) -> None:
        """A new handover: nothing strong seen, nothing watched."""
        self.window: schemas.ActionEstimate | None = None
        self._held_since: int | None = None
        self._strong: deque[int] = deque()  # the push guard's strong samples, for WITHIN_NS

    def kept(self, action: schemas.ActionEstimate) -> None:
        """A full window was kept: watched after if it read as a bump or as no-action."""
        if self.held_ns <= 0 or not action.complete:
            return
        if action.label == "push":
            self.window = None  # its let-go reads as a hold against the rest before it
        elif action.label in WATCHED and (
            self.window is None or action.onset_ns >= self.window.onset_ns + WITHIN_NS
        ):
            self.window, self._held_since = action, None

    def push(
        self, now_ns: int, guard: PushGuard, holding: bool
    ) -> tuple[schemas.ActionEstimate, str] | None:
        """The kept window and what bears a hold after it out, once; else None.
        ``holding``: the robot holds and no act is being decided."""
        strong = guard.strong_at
        if strong is not None and (not self._strong or strong != self._strong[-1]):
            self._strong.append(strong)
        while self._strong and self._strong[0] < now_ns - WITHIN_NS:
            self._strong.popleft()
        window = self.window
        if window is None or not holding:
            return None
        if now_ns - window.onset_ns > WITHIN_NS:
            self.window = None
            return None
        since = [stamp for stamp in self._strong if stamp >= window.onset_ns]
        if not since:
            return None  # no strong force since the window's onset: no bump
        if since[-1] - since[0] > BUMP_FOR_NS:
            self.window = None  # held too long for a bump: a push, whose let-go reads as a hold
            return None
        if now_ns - since[-1] < RUNG_NS:
            self._held_since = None
            return None
        bearing = guard.held(now_ns, window.onset_ns)
        if bearing is None:
            self._held_since = None
            return None
        if self._held_since is None:
            self._held_since = now_ns
        if now_ns - self._held_since < self.held_ns:
            return None
        self.window = None
        return window, bearing
