"""fusion: the release controller. It decides when the robot lets go of the object.

``handover fusion --policy P --robot ID[,ID…] --connect ENDPOINT [--config FILE.json]``

Policies (``--policy``):

- ``torque``: release iff the receiver's action (``action``, from torque_classifier) is hold,
  pull or pull-up;
- ``vision``: release iff the fingertips (``fingertips``, from fingertip_detector) show the
  object grasped in ``vision_frames`` consecutive frames;
- ``fusion`` (the thesis, the default): both, the action paired with the fingertips frame
  nearest its window's end (approximate-time synchronisation on ``stamp_ns``, slop 50 ms);
- ``force``: the baseline: the force at the object estimated from the joint torques through
  the arm's Jacobian (pinocchio), toward the receiver above a threshold for a minimum time;
- ``force+vision``: the force trigger paired with a grasped fingertips frame.

Whether the robot holds the object comes from ``gripper/state``. Each decision is published
on ``decision`` (a ``ReleaseDecision`` whose ``reason`` explains it in full) and a release
also as a ``release`` on ``gripper/command`` naming the decision's seq, which the gripper
requires. A release needs fresh evidence (``max_age_ms`` on the robot's clock), a live
gripper, arm and every service the policy uses (liveliness); anything stale, missing,
malformed or contradictory keeps the object held, and the decision names the reason.
One release per handover. Each policy is one row of :mod:`services.fusion.policies` (what
triggers it, what it pairs with, what must be alive); each modality's evidence is weighed
by one function of :mod:`services.fusion.evidence`; the state machine
(:mod:`services.fusion.machine`) only sequences inputs and combines the evidence. The
settings are :mod:`services.fusion.config` (every field is also a flag), the force estimate
:mod:`services.fusion.force`; all are pure and tested directly.

The action policies' push guard (:mod:`services.fusion.push_guard`) refuses a release on an
action estimate while the force at the object says the receiver pushes, or does not bear a
pull or a hold out. It reads that force from the joint torques, or, with
``--push-guard-source wrench``, from a wrist F/T sensor's ``wrench`` (``Wrench/1``, as
robot_bridge publishes it); then a silent sensor keeps the object held.
"""
