"""torque_classifier: the receiver's action from the arm's joint torques (the thesis's FCN).

``handover torque_classifier --robot ID[,ID…] --connect ENDPOINT [--model PATH]``

Subscribes ``joint_states`` (any rate from 40 Hz to 1 kHz, resampled to the model's 40 Hz),
finds onsets on the live stream (the first sample where the torque's slope over 75 ms or
over 400 ms exceeds that joint's threshold: the rule inside the model's checkpoint, see
``onset.py``), and for each onset publishes the 1 s window on ``torque/window``
and the classification on ``action``. Duplicated, reordered and non-finite samples are
rejected and counted; a gap over 250 ms or a restarted stream starts afresh. It also
subscribes ``gripper/state``: a grasp that begins to hold is a new handover, and the stream
forgets the last act (``stream.py``); without a gripper it goes on as before. One instance
serves several robots. The default models classify the wrench at the object
(``models/wrench.pt`` and ``wrench-early.pt``, see ``models/WRENCH_MODEL_CARD.md`` and
docs/actions.md); the thesis's raw-torque network (``models/fcn.pt``) stays selectable.

Offline: ``handover dataset torque`` builds the windows, ``handover train torque`` trains.
"""
