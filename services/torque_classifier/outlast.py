"""An act that begins inside another's window and outlasts it. Pure logic, no I/O.

The stream (stream.py) opens a window at an onset and fires none while it collects, so an
act that begins inside a window has no onset of its own: a pull that starts while a bump
still rings, a hold that begins late in a bump's window (issue 18's ``bump-ringing-pull``:
8 of 40 released in development; ``bump-hold``'s misses). Once the window ends, the act is
steady or near it, and no slope flags it either. Its window comes from the force at the
object (the wrench features' first three channels), over the finished window and the
``WAIT`` samples after it:

- a force of ``HELD_N`` or more is held over the last ``HELD`` samples (every one at
  least half of their mean, along it), within 60° of toward the receiver or of up (the
  handover frame's x and z: a pull is within 30° of x, a hold mostly up). A push found so
  would be kept anyway, and its let-go, cut as an act of its own, read as a pull (a false
  release in development, ``push-again``);
- it began (the last sample under ``NEAR`` of it, along it) ``LATE`` samples or more into
  the window, so it is not the window's own act rising;
- before it, the window's own act came and went: a force of ``ACT_N`` or more, at its
  peak within ``PEAK`` samples of the onset, that fell back by half (a bump sprung back).
  A window cut at a push's let-go has a change held at its end too, toward the receiver;
  that is no act. So the window must have started at rest (within ``ACT_N`` of the force
  before the acts it follows), and the force held must be a receiving one from there too.
  An act that rises slowly or wanders from the window's start is its own, and gets no
  second window.

The follow-on window starts where that force began, as if an onset had fired there. It
needs fewer than a window's samples so far; one found later is left to the onset rule. For
the stream's same-act rule its act's baseline is the rest before the first act, not where
the window starts: an act that began inside a bump's window and rose slowly is cut partway
up, and its let-go, going back past that point to the rest, would read as a pull after it
(a false release in development, before pushes were left out: ``bump-push``, a hold read
after the push let go). A new
handover ends the search (:meth:`clear`): what came before it is the last object's.
"""

from dataclasses import dataclass

import numpy as np

ACT_N = 3.0  # the act before it: a bump or a push (the force policy's threshold)
HELD_N = 0.5  # the act held at the end: LAB.md §5's gentlest hold
HELD = 10  # 250 ms at 40 Hz
NEAR = 0.2  # "not yet begun": under this share of the held force, along it
LATE = 6  # 150 ms, LAB.md's longest bump: a window's own act rises sooner
WAIT = 20  # samples after the window in which it is looked for (0.5 s: a hold's rise)
PEAK = 8  # the window's own act peaks this soon: a knock at its onset (200 ms)
RECEIVING = 0.5  # cos 60°: toward the receiver (a pull, ±30°) or up (a hold), LAB.md §5
FORCE = 3  # the force's channels lead the wrench features (wrench.py's CHANNELS)


def _receiving(held: np.ndarray) -> bool:
    size = float(np.linalg.norm(held))
    return size >= HELD_N and max(held[0], held[2]) >= RECEIVING * size


def outlasting_onset(
    force: np.ndarray, earliest: int, rest: np.ndarray | None = None
) -> int | None:
    """Where an act began that is held at the end of ``force`` (n × 3, N, from the last
    window's start), if at ``earliest`` or later; None if no such act. ``rest``: the force
    before the acts that window belongs to (its start, if None)."""
    if rest is not None and float(np.linalg.norm(force[0] - rest)) > ACT_N:
        return None  # the window was cut in mid-act (at a let-go): its start is no rest
    held_from_rest = force[-HELD:].mean(axis=0) - (force[0] if rest is None else rest)
    force = force - force[0]
    held = force[-HELD:].mean(axis=0)
    if not (_receiving(held) and _receiving(held_from_rest)):
        # Too little, or it pushes back or down: no receiving act, and its let-go would
        # read as one. Against the rest too: a window cut at a let-go sees the let-go held.
        return None
    size = float(np.linalg.norm(held))
    direction = held / size
    along = force @ direction
    if np.any(along[-HELD:] < size / 2):
        return None  # not held: it rings, rises or lets go
    near = np.flatnonzero(along < NEAR * size)
    if len(near) == 0 or near[-1] < max(LATE, earliest):
        return None  # the window's own act, rising from its start; or found too late
    begun = int(near[-1])
    before = np.linalg.norm(force[: begun + 1], axis=1)
    peak = int(np.argmax(before))
    if before[peak] < ACT_N or peak > PEAK or float(np.min(before[peak:])) > before[peak] / 2:
        # No act of the window's own came and went before it: the same act, slow or
        # wandering; or a window cut in mid-act (at a let-go, whose change is held).
        return None
    return begun


@dataclass
class FollowOn:
    """An act found to outlast the last window."""

    onset_ns: int  # its first sample
    channels: list[np.ndarray]  # its samples so far, the model's channels
    torques: list[np.ndarray]  # likewise, the joint torques
    rest_channels: np.ndarray  # the rest before the last window's acts and this one
    rest_torques: np.ndarray


class Outlasting:
    """The last window's samples and those after it, until a follow-on or ``WAIT``."""

    def __init__(self, window: int, period_ns: int) -> None:
        self.window = window
        self.period_ns = period_ns
        self.clear()

    def clear(self) -> None:
        self.start_ns: int | None = None
        self.channels: list[np.ndarray] = []
        self.torques: list[np.ndarray] = []
        self.rest: tuple[np.ndarray, np.ndarray] | None = None
        self.after = 0

    def finished(
        self,
        start_ns: int,
        channels: list[np.ndarray],
        torques: list[np.ndarray],
        rest: tuple[np.ndarray, np.ndarray] | None,
    ) -> None:
        """A window ended: its samples, from ``start_ns`` (the model's channels, their
        first three the force, and the joint torques); ``rest``: the channels and torques
        before the acts it belongs to."""
        self.start_ns = start_ns
        self.channels, self.torques = channels, list(torques)  # channels: the caller's copy
        self.rest = rest
        self.after = 0

    def push(self, channels: np.ndarray, torques: np.ndarray) -> FollowOn | None:
        """One grid sample after the window; the act that outlasts it, if found now."""
        if self.start_ns is None or self.rest is None:
            return None
        self.channels.append(channels)
        self.torques.append(torques)
        self.after += 1
        earliest = len(self.channels) - self.window + 1
        rest_channels, rest_torques = self.rest
        forces = np.asarray(self.channels)[:, :FORCE]
        begun = outlasting_onset(forces, earliest, rest_channels[:FORCE])
        if begun is not None:
            found = FollowOn(
                self.start_ns + begun * self.period_ns,
                self.channels[begun:],
                self.torques[begun:],
                rest_channels,
                rest_torques,
            )
            self.clear()
            return found
        if self.after >= WAIT:
            self.clear()
        return None
