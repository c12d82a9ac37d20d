"""torque_classifier: the receiver's action from the arm's joint torques (the thesis's FCN).

``handover torque_classifier --robot ID[,ID…] --connect ENDPOINT [--model PATH]``

Subscribes ``joint_states`` (any rate from 40 Hz to 1 kHz, resampled to the model's 40 Hz),
finds onsets on the live stream (the first sample where the torque's slope over 75 ms or
over 400 ms exceeds that joint's threshold: the rule inside the model's checkpoint, see
``onset.py``), and for each onset publishes the 1 s window on ``torque/window``
and the classification on ``action``. Duplicated, reordered and non-finite samples are
rejected and counted; a gap over 250 ms or a restarted stream starts afresh. One instance
serves several robots. The committed model (``models/fcn.pt``, see ``models/MODEL_CARD.md``)
is the default.

Offline: ``handover dataset torque`` builds the windows, ``handover train torque`` trains.
"""
