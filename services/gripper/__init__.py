"""gripper: the Schunk SDH's grasp and release.

``handover gripper --hand sim|sdh --robot ID --connect ENDPOINT [--sdh-port /dev/ttyUSB0]``

Runs the power and pinch grasp controllers (proportional control on tactile pressure with
LAB.md §2's gains and halt thresholds) and the release (opening at a constant speed),
publishes ``tactile`` and ``gripper/state`` at 50 Hz, and carries out ``gripper/command``
only when it is fresh; a ``release`` (or an ``open`` while holding) only when it names a
``ReleaseDecision`` with ``release = true`` that the gripper has received. Refused commands
are counted as rejected with the reason. It drives a ``Hand`` (:mod:`.hands`), picked by
name with ``--hand``: ``sim`` (the simulated lab's SDH) or ``sdh`` (the real hand's RS232
line protocol through pyserial); both are the SDH client (:mod:`.sdh`) on another
transport. ``--backend`` (deprecated) is the same as ``--hand``.
"""
