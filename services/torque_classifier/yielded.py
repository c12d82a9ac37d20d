"""A receiving act that began while the arm had yielded to a push. Pure logic, no I/O.

A push mostly down, of 7 N or more at LAB.md's pose, needs more of joint 6 than its 9 N·m:
the servo saturates and the wrist gives way (tenths of a radian), then swings back when the
push lets go. While it moves, no onset is taken and no receive estimate is published
(stream.py, pipeline.py: the arm's own motion reads as a pull in the torques), so a pull that
starts within the swing (issue 18's ``push-pull``: 0–0.3 s after the let-go) had no window at
all, and by the time the arm is still again the pull is steady, which no slope flags: 28 of
40 missed in development once the scenario player sent the arm's own pose.

Once the arm is settled again, the force at the object says what the receiver does. This
watch starts when the arm stops being still while an act is under way (after a window that
began at rest), and looks at the first ``HELD`` settled samples:

- the arm is back at the pose it left (every joint within ``RETURN_RAD`` of where it was at
  the act's rest), so the model's gravity error cancels against that rest as it does for a
  window; after a commanded move to another pose nothing is found;
- a force of ``PULL_N`` or more against that rest is held over them (every sample at least
  half of their mean, along it), within 60° of toward the receiver: LAB.md §5's pull is at
  least 4.3 N of it, while a push let go comes back to its rest, and a push still on pushes
  back or down.

What it finds is a ``pull`` (``pull-up`` if more up than toward), decided by this rule and not
by the network (its estimate's ``model`` is :data:`RULE`), with the held samples as its
window; fusion checks it as any other: the grasp seen, the force borne out, inputs fresh. If
the first settled samples show nothing, the watch ends: a pull that starts later, from rest,
has an onset of its own.
"""

from dataclasses import dataclass

import numpy as np

RULE = "held-after-yield"
HELD = 10  # 250 ms at 40 Hz, as outlast.py's held force
PULL_N = 3.0  # the force policy's threshold; §5's pull is at least 4.3 N toward the receiver
TOWARD = 0.5  # cos 60°: a pull is within 30° of toward the receiver (x), a pull-up up to 60°
RETURN_RAD = 0.02  # a receiver's pull deflects a held arm by milliradians
FORCE = 3  # the force's channels lead the wrench features (wrench.py's CHANNELS)


@dataclass(frozen=True)
class HeldAfterYield:
    """A receiving force held once the arm was still again."""

    onset_ns: int  # the first settled sample of the held span
    label: str  # "pull" or "pull-up"
    force_n: np.ndarray  # its mean against the rest (handover frame: x toward the receiver)
    channels: np.ndarray  # the held samples less the rest, the model's channels × HELD
    torques: np.ndarray  # likewise, the joint torques, 7 × HELD
    rest_force: np.ndarray  # the rest it is held from: the force at the object
    rest_torques: np.ndarray  # and the joint torques


def held_pull(force: np.ndarray) -> str | None:
    """``force`` (n × 3, N, against the rest): ``pull``/``pull-up`` if a receiving force is
    held over every sample, else None."""
    held = force.mean(axis=0)
    size = float(np.linalg.norm(held))
    if size < PULL_N or held[0] < TOWARD * size:
        return None
    if np.any(force @ (held / size) < size / 2):
        return None  # not held: it rings, rises or lets go
    return "pull-up" if held[2] > held[0] else "pull"


class YieldWatch:
    """Opened as the arm stops being still during an act; fed the settled samples after."""

    def __init__(
        self, rest_channels: np.ndarray, rest_torques: np.ndarray, rest_position: np.ndarray
    ) -> None:
        self.rest_channels = np.asarray(rest_channels, dtype=float)
        self.rest_torques = np.asarray(rest_torques, dtype=float)
        self.rest_position = np.asarray(rest_position, dtype=float)
        self.first_ns: int | None = None  # the first settled sample
        self.channels: list[np.ndarray] = []
        self.torques: list[np.ndarray] = []
        self.done = False

    def push(
        self, stamp_ns: int, channels: np.ndarray, torques: np.ndarray, position: np.ndarray
    ) -> HeldAfterYield | None:
        """One settled grid sample; what is found once ``HELD`` of them are in."""
        if self.done:
            return None
        if np.max(np.abs(np.asarray(position, dtype=float) - self.rest_position)) > RETURN_RAD:
            self.done = True  # another pose: its load is not the rest's
            return None
        if self.first_ns is None:
            self.first_ns = stamp_ns
        self.channels.append(np.asarray(channels, dtype=float))
        self.torques.append(np.asarray(torques, dtype=float))
        if len(self.channels) < HELD:
            return None
        self.done = True
        relative = np.asarray(self.channels) - self.rest_channels
        label = held_pull(relative[:, :FORCE])
        if label is None:
            return None
        return HeldAfterYield(
            stamp_ns if self.first_ns is None else self.first_ns,
            label,
            relative[:, :FORCE].mean(axis=0),
            relative.T.copy(),
            (np.asarray(self.torques) - self.rest_torques).T.copy(),
            self.rest_channels[:FORCE],
            self.rest_torques,
        )


class YieldWatcher:
    """The stream's side of it: a watch opened as the arm stops being still during an act
    (from the rest before that act, where the stream knows it), fed the settled samples
    after, ended by an onset of the stream's own."""

    def __init__(self) -> None:
        self.watch: YieldWatch | None = None

    def clear(self) -> None:
        self.watch = None

    def unstill(
        self,
        under_way: bool,
        rest: tuple[np.ndarray, np.ndarray] | None,
        rest_position: np.ndarray | None,
    ) -> None:
        """A sample while the arm is not still; ``rest``: the model's channels and the
        torques before the act under way, if ``under_way``."""
        if self.watch is None and under_way and rest is not None and rest_position is not None:
            self.watch = YieldWatch(rest[0], rest[1], rest_position)

    def settled(
        self,
        stamp_ns: int,
        channels: np.ndarray,
        torques: np.ndarray,
        position: np.ndarray,
        collecting: bool,
    ) -> HeldAfterYield | None:
        """A settled sample; ``collecting``: the stream has a window open (an onset after the
        arm settled), which has the act."""
        watch = self.watch
        if watch is None:
            return None
        if collecting:
            self.watch = None
            return None
        found = watch.push(stamp_ns, channels, torques, position)
        if watch.done:
            self.watch = None
        return found
