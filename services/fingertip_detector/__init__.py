"""fingertip_detector: the receiver's fingertips around the object, and the grasp verdict.

Subscribes ``camera/color``, ``camera/depth``, ``camera/info`` (and ``gripper/state``, for
which grasp holds the object); pairs colour and depth by stamp, always works on the newest
pair, and publishes ``fingertips`` (``FingertipDetections``) per processed frame: boxes
from an SSD, their 3D points from the registered depth, and ``grasped``, the vision grasp
rule of LAB.md §6.

Modules: :mod:`.ssd` (default boxes, matching, multibox loss, NMS), :mod:`.model` (the
light and VGG-16 backbones), :mod:`.detector` (a trained model as a function of a frame),
:mod:`.grasp_rule` (3D fingertips, the object's planes, the rule), :mod:`.data` and
:mod:`.voc` (Pascal VOC folders as labelImg writes them, augmentation), :mod:`.train` and
:mod:`.evaluate` (``handover train fingertips``, VOC AP), :mod:`.service` (the Zenoh edge).
The committed model lies in ``models/`` with its card.
"""
